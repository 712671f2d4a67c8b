"""Error hierarchy of swarm-ctl.

::

    SwarmCtlError
    ├── ConfigError            a config file or field is invalid (names the field and the rule)
    ├── GeometryError          a physical precondition of a pure function fails
    │   └── DegenerateGeometry target behind the camera, Z -> 0, rank loss (carries ``reason``)
    ├── EstimatorError         bad estimator input (shape, NaN) that is a caller bug
    └── LinkError              MAVLink link / vehicle problems
        ├── CommandError       a COMMAND_ACK refused or never came (carries ``command``, ``result``)
        └── LinkTimeout        a deadline passed (carries ``what``)

Shape / NaN errors in public pure functions raise ``ValueError`` subclasses so callers may also
catch them as ``ValueError``.
"""

from __future__ import annotations


class SwarmCtlError(Exception):
    """Base of every error raised on purpose by swarm-ctl."""


class ConfigError(SwarmCtlError, ValueError):
    """Invalid configuration; ``field`` is the dotted path of the offending field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class GeometryError(SwarmCtlError, ValueError):
    """A physical precondition of a geometry/control function does not hold."""


class DegenerateGeometry(GeometryError):
    """The geometry is degenerate (``reason`` is a short machine-readable tag)."""

    def __init__(self, reason: str, message: str = "") -> None:
        super().__init__(f"{reason}: {message}" if message else reason)
        self.reason = reason


class EstimatorError(SwarmCtlError, ValueError):
    """Bad input to the target estimator that is a caller bug (shapes, NaN covariance...)."""


class LinkError(SwarmCtlError):
    """MAVLink link or vehicle failure."""


class CommandError(LinkError):
    """A command was refused (``result`` is the MAV_RESULT) or never acknowledged."""

    def __init__(self, command: int, result: int | None, message: str = "") -> None:
        super().__init__(message or f"command {command} failed with result {result}")
        self.command = command
        self.result = result


class LinkTimeout(LinkError, TimeoutError):
    """A deadline passed while waiting for ``what``."""

    def __init__(self, what: str, timeout_s: float) -> None:
        super().__init__(f"timed out after {timeout_s:.1f} s waiting for {what}")
        self.what = what
        self.timeout_s = timeout_s
