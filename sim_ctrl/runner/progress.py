"""The run-sim-jobs progress line: done / failed / remaining and an ETA, on stderr.

On a terminal the line is redrawn in place (carriage return); otherwise (a
log file, a Kubernetes pod log) one line is written per finished game, so
the log reads as a history. `ProgressLine` is the `on_progress` callback of
`sim_ctrl.runner.controller.run_sim_jobs`; the CLI creates it.
"""

from __future__ import annotations

import sys
import threading
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from sim_ctrl.runner.controller import ProgressUpdate


def format_duration(seconds: float | None) -> str:
    """`1:02:03`, `4:05`; "?" when unknown."""
    if seconds is None:
        return "?"
    total = max(0, round(seconds))
    hours, rest = divmod(total, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


def format_update(update: ProgressUpdate) -> str:
    """One line: counts, ETA, and what just happened."""
    line = (
        f"{update.done} done, {update.failed} failed, {update.remaining} remaining"
        f" ({update.running} running) | {format_duration(update.elapsed)} elapsed,"
        f" ETA {format_duration(update.eta_seconds)}"
    )
    last = update.last
    if last is not None:
        line += f" | {last.job_name} try {last.attempt}: {last.result}"
        if last.result == "completed":
            line += f" in {last.timings.game:.1f} s"
        elif last.reason:
            line += f": {last.reason}"
    return line


class ProgressLine:
    """Writes progress updates to `stream` (default stderr).

    Args:
        stream: where to write.
        in_place: redraw one line with "\\r"; default: when `stream` is a TTY.
        width: in place, lines are cut to this many characters.
    """

    def __init__(
        self, stream: TextIO | None = None, *, in_place: bool | None = None, width: int = 160
    ):
        self.stream = stream or sys.stderr
        self.in_place = self.stream.isatty() if in_place is None else in_place
        self.width = width
        self._lock = threading.RLock()  # a signal handler may write while the main thread does
        self._drawn = 0

    def __call__(self, update: ProgressUpdate) -> None:
        line = format_update(update)
        with self._lock:
            if self.in_place:
                line = line[: self.width]
                self.stream.write("\r" + line.ljust(self._drawn))
                self._drawn = len(line)
            else:
                self.stream.write(line + "\n")
            self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (a signal notice), without breaking the progress line."""
        with self._lock:
            if self.in_place and self._drawn:
                self.stream.write("\n")
                self._drawn = 0
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the in-place line."""
        with self._lock:
            if self.in_place and self._drawn:
                self.stream.write("\n")
                self.stream.flush()
            self._drawn = 0
