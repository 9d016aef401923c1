"""A progress line on stderr for long commands: what stage, how far.

::

    progress = Progress(quiet=args.quiet)
    with progress.stage("reducing the record", total=n_blocks) as step:
        for block in blocks:
            ...
            step()                       # or step(k) to advance by k
    progress.done()

The line is rewritten in place (carriage return) at most every ``interval`` seconds and cleared
when a stage ends.  Nothing is written when ``quiet`` or when the stream is not a terminal (a
log file or a pipe gets no progress noise); ``enabled`` says which.  Layer L0: no lpvff imports.
"""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager


REDRAW_INTERVAL = 0.2
"""[s] The progress line is rewritten at most this often: it moves for the eye, and costs nothing."""


class Progress:
    """Progress reporter: ``stage(name, total)`` yields a function that advances it."""

    def __init__(self, quiet: bool = False, stream=None, interval: float = REDRAW_INTERVAL, clock=time.monotonic):
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = (not quiet) and bool(isatty and isatty())
        self.interval = float(interval)
        self._clock = clock
        self._last = None
        self._width = 0

    def _write(self, text: str) -> None:
        pad = max(0, self._width - len(text))
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        self._width = len(text)

    def _clear(self) -> None:
        if self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0

    @staticmethod
    def line(name: str, done: int, total: int | None, elapsed: float) -> str:
        """The text shown: ``name: 40 % (4/10), 1.2 s`` or ``name: 4, 1.2 s`` without a total."""
        if total:
            frac = min(max(done / total, 0.0), 1.0)
            return f"{name}: {100 * frac:3.0f} % ({done}/{total}), {elapsed:.1f} s"
        return f"{name}: {done}, {elapsed:.1f} s"

    @contextmanager
    def stage(self, name: str, total: int | None = None):
        start = self._clock()
        count = [0]

        def advance(k: int = 1) -> None:
            count[0] += k
            if not self.enabled:
                return
            now = self._clock()
            if self._last is None or now - self._last >= self.interval or (total and count[0] >= total):
                self._last = now
                self._write(self.line(name, count[0], total, now - start))

        if self.enabled:
            self._last = self._clock()
            self._write(self.line(name, 0, total, 0.0))
        try:
            yield advance
        finally:
            if self.enabled:
                self._clear()
            self._last = None

    def done(self) -> None:
        """Clear the line (call once at the end of the command)."""
        if self.enabled:
            self._clear()
