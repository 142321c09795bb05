"""A small progress bar on stderr for long stages (shown only on a terminal or when forced)."""

from __future__ import annotations

import sys
import time


class Progress:
    """Progress of one stage, drawn on stderr.

    Parameters
    ----------
    label : str
        Stage name.
    total : int
        Units of work.
    enabled : bool
        Draw at all (the CLI disables it with ``--quiet`` or for small inputs).
    stream : file, optional
        Default ``sys.stderr``.
    """

    def __init__(self, label, total, enabled=True, stream=None, min_interval=0.1):
        self.label = label
        self.total = max(int(total), 1)
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.min_interval = min_interval
        self.done = 0
        self._last = 0.0
        self._start = time.perf_counter()

    def update(self, done):
        self.done = min(int(done), self.total)
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < self.min_interval and self.done < self.total:
            return
        self._last = now
        frac = self.done / self.total
        width = 30
        bar = "#" * int(frac * width)
        self.stream.write(
            f"\r{self.label:<14} [{bar:<{width}}] {frac * 100:5.1f}% {now - self._start:6.1f} s"
        )
        self.stream.flush()

    def close(self):
        if self.enabled:
            self.update(self.total)
            self.stream.write("\n")
            self.stream.flush()


class NullProgress(Progress):
    def __init__(self, *args, **kwargs):
        super().__init__("", 1, enabled=False)
