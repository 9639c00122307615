"""The summary table `hopper run` prints: one line per run, then the reason of each failure."""
from __future__ import annotations

import math

from ..runs.hops import add_residuals


def summary_table(results) -> str:
    lines = ["%-10s %-34s %5s %9s %9s %9s %7s %14s" % ("run", "outcome", "hops", "apex [m]", "vx [m/s]",
                                                       "t_sim [s]", "rtf", "max resid. [J]")]
    for res in results:
        last = res.hops[-1] if res.hops else None
        # simulated over wall time of this session: a resumed run counts from where it resumed
        ran = res.outcome.t - getattr(res.outcome, "t_start", 0.0)
        rtf = ran / res.outcome.wall if res.outcome.wall > 0 else math.nan
        add_residuals(res.hops)
        resid = max((abs(r["E_residual"]) for r in res.hops), default=math.nan)
        lines.append("%-10s %-34s %5d %9.4f %9.4f %9.3f %7.2f %14.2e" % (
            res.name, (res.outcome.reason + (" (%s)" % res.outcome.who if res.outcome.who else ""))[:34],
            last["hop"] if last else 0, last["apex_height"] if last else math.nan,
            last["apex_vx"] if last else math.nan, res.outcome.t, rtf, resid))
    for res in results:
        if not res.outcome.ok:
            lines.append("%s: %s" % (res.name, res.outcome.describe()))
    return "\n".join(lines)
