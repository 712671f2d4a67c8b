"""JSON-lines files (step logs, recordings, truth): one reader, errors that say which line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def read_jsonl(path: Path, error: type[Exception] = ValueError, *,
               truncated_tail_ok: bool = False) -> list[dict[str, Any]]:
    """Every non-blank line of ``path`` as a dict; ``error(f"{path}:{line}: ...")`` on a bad line.

    ``truncated_tail_ok``: a last line cut short (no closing ``}``) is dropped instead — what a writer
    killed mid-line leaves behind (the judge's recorder on a stopped test).
    """
    rows: list[dict[str, Any]] = []
    lines = Path(path).read_text().splitlines()
    last = max((k for k, line in enumerate(lines, 1) if line.strip()), default=0)
    for k, line in enumerate(lines, 1):
        line = line.strip()
        if not line:
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if truncated_tail_ok and k == last and k > 1 and not line.endswith("}"):
                continue
            raise error(f"{path}:{k}: not valid JSON ({exc.msg})") from None
    return rows
