"""A dependency-free progress bar on stderr for long bags.

It draws only when its stream is a terminal and ``quiet`` is false, so that logs, pipes and CI
output stay clean; it redraws at most every ``min_interval_s`` so that it costs nothing next to
the work it reports on.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType
from typing import Self, TextIO

__all__ = ["ProgressBar"]


class ProgressBar:
    """A one-line progress bar: ``label [#####.....]  50%  500/1000  812.3/s``.

    Use it as a context manager and call :meth:`update` once per item::

        with ProgressBar(bag.frame_count, label="replay") as bar:
            for frame in bag.frames():
                ...
                bar.update()

    Args:
        total: the number of items expected, or ``None`` when unknown (then no bar, only a count).
        label: text in front of the bar.
        stream: where to draw; ``sys.stderr`` by default.
        quiet: never draw.
        min_interval_s: the least time between two redraws.
        width: the number of cells of the bar.
    """

    __slots__ = (
        "_count",
        "_enabled",
        "_last_draw",
        "_min_interval_s",
        "_start",
        "_stream",
        "_width",
        "label",
        "total",
    )

    def __init__(
        self,
        total: int | None,
        *,
        label: str = "",
        stream: TextIO | None = None,
        quiet: bool = False,
        min_interval_s: float = 0.1,
        width: int = 30,
    ) -> None:
        if total is not None and total < 0:
            raise ValueError(f"progress total must be >= 0, got {total}")
        if width < 1:
            raise ValueError(f"progress width must be >= 1, got {width}")
        self.total = total
        self.label = label
        self._stream = sys.stderr if stream is None else stream
        self._enabled = not quiet and _is_tty(self._stream)
        self._min_interval_s = min_interval_s
        self._width = width
        self._count = 0
        self._start = time.monotonic()
        self._last_draw = -float("inf")

    @property
    def enabled(self) -> bool:
        """Whether this bar draws anything (a terminal, and not quiet)."""
        return self._enabled

    @property
    def count(self) -> int:
        """Items reported so far."""
        return self._count

    def update(self, n: int = 1) -> None:
        """Report ``n`` more items done; redraws when the last redraw is old enough."""
        self._count += n
        if not self._enabled:
            return
        now = time.monotonic()
        if now - self._last_draw >= self._min_interval_s:
            self._draw(now)

    def close(self) -> None:
        """Draw the final state and end the line (nothing when disabled or never drawn to)."""
        if not self._enabled:
            return
        self._draw(time.monotonic())
        self._stream.write("\n")
        self._stream.flush()
        self._enabled = False

    def render(self, now: float | None = None) -> str:
        """The bar's text at time ``now`` (default ``time.monotonic()``), without ``\\r``."""
        elapsed = (time.monotonic() if now is None else now) - self._start
        rate = self._count / elapsed if elapsed > 0 else 0.0
        head = f"{self.label} " if self.label else ""
        if self.total is None or self.total == 0:
            return f"{head}{self._count}  {rate:.1f}/s"
        frac = min(self._count / self.total, 1.0)
        filled = int(frac * self._width)
        bar = "#" * filled + "." * (self._width - filled)
        return f"{head}[{bar}] {frac * 100:3.0f}%  {self._count}/{self.total}  {rate:.1f}/s"

    def _draw(self, now: float) -> None:
        self._stream.write("\r" + self.render(now))
        self._stream.flush()
        self._last_draw = now

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _is_tty(stream: TextIO) -> bool:
    isatty = getattr(stream, "isatty", None)
    if isatty is None:
        return False
    try:
        return bool(isatty())
    except ValueError:  # a closed stream
        return False
