"""Validation and YAML loading: errors are :class:`~swarm_ctl.errors.ConfigError` naming the dotted field."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from swarm_ctl.config.core import CoreConfig
from swarm_ctl.errors import ConfigError


def _field_path(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def validate(model: type[BaseModel], data: Any, source: str = "") -> BaseModel:
    """Validate ``data`` against ``model``; the first error becomes a ConfigError naming its field."""
    try:
        return model.model_validate(data if data is not None else {})
    except ValidationError as exc:
        err = exc.errors()[0]
        where = f"{source}: " if source else ""
        raise ConfigError(where + _field_path(tuple(err["loc"])), err["msg"]) from None


def load_yaml(path: str | Path, model: type[BaseModel] = CoreConfig) -> BaseModel:
    """Read a YAML file and validate it against ``model`` (errors name file and field)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(str(p), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), f"not valid YAML: {exc}") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(str(p), "top level must be a mapping")
    return validate(model, data, source=str(p))
