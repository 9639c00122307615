"""Progress of a long master run on stderr: a bar redrawn in place, or one line every few
seconds per run when several runs share the terminal."""
from __future__ import annotations

import sys
import time


class Progress:
    """Progress on stderr for runs longer than a second: a bar redrawn in place, or, when
    several runs share the terminal (`lines`), a line every few seconds per run. `counter`
    (slave, output): an Integer output shown beside the time (e.g. the controller's hop)."""

    def __init__(self, label: str, t_end: float, stream=sys.stderr, lines: bool = False,
                 counter: tuple[str, str] | None = None):
        self.label, self.t_end, self.stream, self.lines, self.counter = label, t_end, stream, lines, counter
        self.t_start = time.perf_counter()
        self.last = self.t_start
        self.shown = False

    def after_step(self, master):
        now = time.perf_counter()
        if now - self.last >= (5.0 if self.lines else 0.5) and now - self.t_start >= 1.0:
            self.last = now
            self.shown = True
            frac = min(1.0, master.t / self.t_end)
            count = ""
            if self.counter:
                slave, var = self.counter
                count = "  %s %3d" % (var, int(master.values.get(slave, {}).get(var, 0)))
            text = "%-8s [%-30s] t = %6.2f s  %3.0f%%%s  rtf %.2f" % (
                self.label, "#" * int(30 * frac), master.t, 100 * frac, count, master.t / (now - self.t_start))
            self.stream.write(text + "\n" if self.lines else "\r" + text)
            self.stream.flush()

    def finish(self, master, outcome):
        if self.shown and not self.lines:
            self.stream.write("\n")


class ProgressObserver:
    """A Progress line as a master observer (looked at every 50 steps)."""

    def __init__(self, label, t_end, lines=False, counter=None):
        self.p = Progress(label, t_end, lines=lines, counter=counter)

    def start(self, master):
        pass

    def after_step(self, master):
        if master.step_index % 50 == 0:
            self.p.after_step(master)

    def finish(self, master, outcome):
        self.p.finish(master, outcome)
