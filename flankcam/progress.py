"""A small progress bar on stderr for long stages, drawn only on a terminal.

Redirected to a file or a pipe (a batch job, CI, a log) a bar writes nothing: carriage returns
redrawing one line belong on a screen, and stderr then holds only warnings and errors.
"""

from __future__ import annotations

import contextlib
import sys
import time


def is_terminal(stream):
    """True when ``stream`` is an open terminal."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # no isatty, or a closed stream
        return False


class Progress:
    """Progress of one stage, drawn on stderr.

    Parameters
    ----------
    label : str
        Stage name.
    total : int
        Units of work.
    enabled : bool
        Draw at all (the CLI disables it with ``--quiet`` or for small inputs). Even enabled,
        nothing is drawn unless ``stream`` is a terminal.
    stream : file, optional
        Default ``sys.stderr``.
    """

    def __init__(self, label, total, enabled=True, stream=None, min_interval=0.1):
        self.label = label
        self.total = max(int(total), 1)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(enabled) and is_terminal(self.stream)
        self.min_interval = min_interval
        self.done = 0
        self._drawn = None  # the `done` last drawn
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
        self._drawn = self.done
        frac = self.done / self.total
        width = 30
        bar = "#" * int(frac * width)
        self.stream.write(
            f"\r{self.label:<14} [{bar:<{width}}] {frac * 100:5.1f}% {now - self._start:6.1f} s"
        )
        self.stream.flush()

    def close(self):
        if self.enabled:
            if self._drawn != self.total:  # the full bar once, not again
                self.update(self.total)
            self.stream.write("\n")
            self.stream.flush()


class NullProgress(Progress):
    def __init__(self, *args, **kwargs):
        super().__init__("", 1, enabled=False)


@contextlib.contextmanager
def stage(label, enabled):
    """A one-step bar around a stage that reports no progress of its own: drawn at the start,
    full when the stage ends."""
    bar = Progress(label, 1, enabled=enabled)
    bar.update(0)
    try:
        yield bar
    finally:
        bar.close()
