"""Rate-limited fault logging shared by every wire endpoint, the bus and the emulator."""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable


class RateLimitedLog:
    """One log line per fault *kind* per ``interval_s``, with the count since the last line.

    The first occurrence of a kind is logged at once; later ones are summarised
    (``"<kind>: 37 more in the last 10.0 s (last: ...)"``) at most once per interval.
    """

    def __init__(
        self,
        logger: logging.Logger,
        interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
        level: int = logging.WARNING,
    ) -> None:
        self._logger = logger
        self._interval_s = interval_s
        self._clock = clock
        self._level = level
        self._last_logged: dict[str, float] = {}
        self._pending: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()

    def fault(self, kind: str, detail: str = "") -> None:
        """Record one fault of ``kind``; log it if this kind has not been logged recently."""
        self.counts[kind] += 1
        now = self._clock()
        last = self._last_logged.get(kind)
        if last is None:
            self._last_logged[kind] = now
            self._logger.log(self._level, "%s%s", kind, f": {detail}" if detail else "")
        elif now - last >= self._interval_s:
            n = self._pending.pop(kind, 0) + 1
            self._last_logged[kind] = now
            self._logger.log(
                self._level, "%s: %d more in the last %.1f s (last: %s)", kind, n, now - last, detail
            )
        else:
            self._pending[kind] += 1
