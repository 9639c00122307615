"""Progress of a long master run on stderr: a bar redrawn in place, or one line every few
seconds per run when several runs share the terminal."""
from __future__ import annotations

import sys
import time


class Progress:
    """Progress on stderr for runs longer than a second: a bar redrawn in place, or, when
    several runs share the terminal (`lines`), a line every few seconds per run. `counter`
    (slave, output): an Integer output shown beside the time (e.g. the controller's hop)."""

    def __init__(self, label: str, t_end: float, stream=None, lines: bool = False,
                 counter: tuple[str, str] | None = None):
        self.label, self.t_end, self.lines, self.counter = label, t_end, lines, counter
        self.stream = stream if stream is not None else sys.stderr   # the one of now (tests replace it)
        self.t_start = time.perf_counter()
        self.last = self.t_start
        self.shown = False

    def after_step(self, master):
        count = None
        if self.counter:
            slave, var = self.counter
            count = int(master.values.get(slave, {}).get(var, 0))
        self.update(master.t, count)

    def update(self, t: float, count: int | None = None):
        """Simulated time t (s) reached, and the counter's value: shown at most every 0.5 s
        (every 5 s as lines), from the first second of wall time on."""
        now = time.perf_counter()
        if now - self.last >= (5.0 if self.lines else 0.5) and now - self.t_start >= 1.0:
            self.last = now
            self.shown = True
            frac = min(1.0, t / self.t_end)
            shown = "  %s %3d" % (self.counter[1], count) if self.counter and count is not None else ""
            text = "%-8s [%-30s] t = %6.2f s  %3.0f%%%s  rtf %.2f" % (
                self.label, "#" * int(30 * frac), t, 100 * frac, shown, t / (now - self.t_start))
            self.stream.write(text + "\n" if self.lines else "\r" + text)
            self.stream.flush()

    def finish(self, master=None, outcome=None):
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
