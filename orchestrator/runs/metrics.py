"""Settling metrics of a hops table, per terrain region: final apex-height and speed errors
(mean of the last LAST hops of the region), hops to settle (within SETTLE_H and SETTLE_V of
the set points from then to the end of the region), the stance-torque range. Used by the
report and by the sweeps' outcome classes."""
from __future__ import annotations

import itertools
import math

SETTLE_H = 5e-3
SETTLE_V = 0.02
LAST = 5


def regions(rows):
    """Consecutive hops of one run on the same ground (k_g, a at the last touchdown)."""
    out = []
    for run, run_rows in itertools.groupby(rows, key=lambda r: r["run"]):
        run_rows = [r for r in run_rows if r["hop"] > 0]
        for k, (key, grp) in enumerate(itertools.groupby(run_rows, key=lambda r: (r["k_g"], r["a"]))):
            out.append((run, k, key, list(grp)))
    return out


def region_stats(group):
    # at a boundary the last touchdown can be on the old ground while the liftoff that planned
    # the apex already had the next region's set point: judge a region by its own set point
    sp = max(((r["h_des"], r["vx_des"]) for r in group), key=[(r["h_des"], r["vx_des"]) for r in group].count)
    group = [r for r in group if (r["h_des"], r["vx_des"]) == sp]
    last = group[-LAST:]
    dh = sum(r["apex_height"] - r["h_des"] for r in last) / len(last)
    dv = sum(r["apex_vx"] - r["vx_des"] for r in last) / len(last)
    settled = None
    for i in range(len(group)):
        if all(abs(r["apex_height"] - r["h_des"]) <= SETTLE_H and abs(r["apex_vx"] - r["vx_des"]) <= SETTLE_V
               for r in group[i:]):
            settled = i
            break
    taus = [r["tau_s"] for r in group if math.isfinite(r["tau_s"])]
    return {"n": len(group), "dh": dh, "dv": dv, "settle": settled,
            "tau_min": min(taus) if taus else math.nan, "tau_max": max(taus) if taus else math.nan}
