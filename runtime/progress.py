"""Progress of a run on the terminal, with the estimated time left."""

from __future__ import annotations

import sys
import time


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s" if seconds >= 10 else f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class Progress:
    """Report progress of a stepping loop on stderr.

    The time left is estimated from the steps after a warm-up (the first steps of a
    run compile kernels, touch memory and wait for partners still setting up, so
    they say nothing about the later steps): from ``warmup`` steps after the first
    step counted (for a restarted run, the first step it computes), ``max(1,
    min(10, steps // 20))`` by default.  Until then the line says ``estimating``.

    On a terminal the line is redrawn at most every 0.2 s; otherwise (a log file,
    CI) a line is printed when the first estimate is known and then every 10 % of
    the run.  :meth:`phase` prints what the run does outside the steps (start-up,
    spin-up, final writing); :meth:`close` prints the wall time, the part of it before the
    first step was done and the time per step after the warm-up.

    Parameters
    ----------
    total : int
        Number of steps of the run.
    label : str
        Text in front of the counter.
    stream : file, optional
        Where to write (default ``sys.stderr``).
    enabled : bool
        False silences it.
    warmup : int, optional
        Steps left out of the estimate.
    start : int
        Steps done before this run (the checkpoint's step for a restarted run).
    """

    def __init__(self, total: int, label: str = "run", stream=None, enabled: bool = True,
                 warmup: int | None = None, start: int = 0):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.warmup = warmup
        self.start = int(start)
        self.first: tuple[float, int] | None = None  # (time, done) of the first update
        self.ref: tuple[float, int] | None = None  # (time, done) at the end of the warm-up
        self.done = 0
        self._last_draw = 0.0
        self._last_decile = -1
        self._estimated = False
        self._open_line = False
        self.extra = ""

    def _warm_steps(self) -> int:
        if self.warmup is not None:
            return max(int(self.warmup), 0)
        return max(1, min(10, (self.total - self.start) // 20))

    def eta(self, done: int) -> float | None:
        """Seconds left, from the steps after the warm-up; None until they exist."""
        if self.ref is None or done <= self.ref[1]:
            return None
        t, d = self.ref
        return (time.perf_counter() - t) / (done - d) * (self.total - done)

    def _write(self, text: str, newline: bool) -> None:
        if self.tty:
            self.stream.write("\r" + text.ljust(79) + ("\n" if newline else ""))
            self._open_line = not newline
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def phase(self, text: str) -> None:
        """Print one line saying what the run does now (start-up, spin-up, writing)."""
        if not self.enabled:
            return
        if self._open_line:
            self.stream.write("\n")
            self._open_line = False
        self.stream.write(f"{self.label}: {text}\n")
        self.stream.flush()

    def update(self, done: int, extra: str = "") -> None:
        """Record that ``done`` steps are finished (``extra``: a short status text)."""
        now = time.perf_counter()
        if self.first is None:
            self.first = (now, done)
        self.done = done
        if self.ref is None and done - self.start >= self._warm_steps():
            self.ref = (now, done)
        if not self.enabled:
            return
        self.extra = extra or self.extra
        frac = min(done / self.total, 1.0)
        left = self.eta(done)
        est = "estimating the time left" if left is None else f"{_duration(left)} left"
        line = (f"{self.label}: {done}/{self.total} ({100 * frac:5.1f} %), "
                f"{_duration(now - self.t0)} so far, {est} {self.extra}").rstrip()
        if self.tty:
            if now - self._last_draw > 0.2 or done >= self.total:
                self._write(line, False)
                self._last_draw = now
            return
        decile = int(10 * frac)
        if left is not None and (not self._estimated or decile > self._last_decile) \
                or done >= self.total:
            self._estimated = self._estimated or left is not None
            self._last_decile = decile
            self._write(line, False)

    def close(self, status: str = "done") -> None:
        """End the progress line: the steps run, the wall time since the start, the part
        before the first step was done (start-up, spin-up, compilation) and the time per
        step after the warm-up."""
        if not self.enabled:
            return
        now = time.perf_counter()
        run = self.done - self.start
        text = f"{self.label}: {status}, {run} steps in {_duration(now - self.t0)}"
        parts = []
        if self.first is not None:
            parts.append(f"until the first step {_duration(self.first[0] - self.t0)}")
        if self.ref is not None and self.done > self.ref[1]:
            per = (now - self.ref[0]) / (self.done - self.ref[1])
            parts.append(f"then {1e3 * per:.3g} ms per step")
        if parts:
            text += f" ({', '.join(parts)})"
        self._write(text, True)
