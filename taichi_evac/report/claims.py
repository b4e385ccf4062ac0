"""SPEC §11's claims about the paper's study, each measured on a sweep (per group)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .study_data import Study, fmt_value, groups_of, primary_values, rows_where, with_primary

#: Trend claims hold when the mean change exceeds this and it has the right sign in 2/3 of slices.
TREND_MIN = 0.02
TREND_FRACTION = 2 / 3
#: "Obstacles matter little": every gap of the medians within this.
LITTLE = 0.05
#: "Over 90% evacuated": every cell's median above this.
HIGH = 0.90


@dataclass
class Claim:
    claim: str
    scope: str  # the group it was measured in, or "—"
    measured: str
    verdict: str  # "holds" | "does not hold" | "not covered"
    rule: str


def _trend(s: pd.DataFrame, axis: str, others: list) -> tuple:
    """Per slice of ``others``: Δ = median at the largest ``axis`` value − at the smallest."""
    deltas = []
    for _, sl in s.groupby(others, dropna=False) if others else [(None, s)]:
        sl = sl.dropna(subset=["median"])
        if sl[axis].nunique() < 2:
            continue
        lo, hi = sl[axis].min(), sl[axis].max()
        deltas.append(float(sl.loc[sl[axis] == hi, "median"].mean() - sl.loc[sl[axis] == lo, "median"].mean()))
    return np.asarray(deltas)


def _by_value(s: pd.DataFrame, axis: str) -> str:
    parts = [f"{fmt_value(v)}: {g['median'].mean():.2f}" for v, g in s.groupby(axis)]
    return "mean of cell medians by " + axis + " — " + ", ".join(parts)


def paper_claims(study: Study, summary: pd.DataFrame) -> list:
    """SPEC §11's claims, each measured on this sweep (per group), or "not covered"."""
    s_all = with_primary(study, summary)
    s_all = s_all[s_all["runs"] > 0]
    pv = primary_values(study)
    groups = groups_of(study)
    multi = len(groups) > 1
    out: list = []

    def scoped(label):
        return label if multi else "—"

    # 1, 2: trends
    for axis, other, text in (("humans", ["robots", "setup"], "Evacuation rate rises with the number of humans N"),
                              ("robots", ["humans", "setup"], "Evacuation rate rises with the number of robots n")):
        rule = (f"Δ = median at the largest {axis} − at the smallest, per slice of "
                f"({', '.join(other)}); holds if mean Δ > {TREND_MIN:g} and Δ > 0 in ≥ 2/3 of slices")
        if len(pv[axis]) < 2:
            out.append(Claim(text, "—", f"the sweep has one {axis} value ({fmt_value(pv[axis][0])})",
                             "not covered", rule))
            continue
        for label, where in groups:
            s = rows_where(s_all, where)
            d = _trend(s, axis, other)
            if not len(d):
                out.append(Claim(text, scoped(label), "no slice with two values", "not covered", rule))
                continue
            ok = d.mean() > TREND_MIN and (d > 0).mean() >= TREND_FRACTION
            out.append(Claim(text, scoped(label),
                             f"{_by_value(s, axis)}; mean Δ = {d.mean():+.3f}, rises in "
                             f"{int((d > 0).sum())}/{len(d)} slices",
                             "holds" if ok else "does not hold", rule))

    # 3: obstacles lower it
    text = "Obstacles lower the evacuation rate"
    rule = (f"Δ = median(none) − median(static/dynamic) per (humans, robots); holds if mean Δ > "
            f"{TREND_MIN:g} and Δ > 0 in ≥ 2/3 of comparisons")
    obstacle_setups = [x for x in pv["setup"] if x != "none"]
    if "none" not in pv["setup"] or not obstacle_setups:
        out.append(Claim(text, "—", f"the sweep has setup {', '.join(pv['setup'])} only",
                         "not covered", rule))
    else:
        for label, where in groups:
            s = rows_where(s_all, where)
            d, per = _obstacle_gaps(s, obstacle_setups)
            if not len(d):
                out.append(Claim(text, scoped(label), "no (humans, robots) with both", "not covered", rule))
                continue
            ok = d.mean() > TREND_MIN and (d > 0).mean() >= TREND_FRACTION
            out.append(Claim(text, scoped(label),
                             f"{per}; mean Δ = {d.mean():+.3f}, lower in {int((d > 0).sum())}/{len(d)}",
                             "holds" if ok else "does not hold", rule))

    # 4: N >= 200, n >= 10 -> over 90 %
    text = "For N ≥ 200 and n ≥ 10, over 90% are evacuated"
    rule = f"every such cell's median rate > {HIGH:.0%}"
    for label, where in groups:
        s = rows_where(s_all, where)
        sub = s[(s["humans"] >= 200) & (s["robots"] >= 10)]
        if not len(sub):
            out.append(Claim(text, "—", "no cell with N ≥ 200 and n ≥ 10", "not covered", rule))
            break
        worst = sub.loc[sub["median"].idxmin()]
        above = int((sub["median"] > HIGH).sum())
        out.append(Claim(text, scoped(label),
                         f"{above}/{len(sub)} cells above 90%; cell medians {sub['median'].min():.2f}"
                         f"–{sub['median'].max():.2f} (lowest: {worst['label']})",
                         "holds" if above == len(sub) else "does not hold", rule))

    # 5: N >= 200, n >= 12 -> obstacles matter little
    text = "For N ≥ 200 and n ≥ 12, obstacles matter little"
    rule = f"|median(none) − median(static/dynamic)| ≤ {LITTLE:g} for every such (humans, robots)"
    big = [h for h in pv["humans"] if h >= 200]
    many = [n for n in pv["robots"] if n >= 12]
    if "none" not in pv["setup"] or not obstacle_setups or not big or not many:
        why = ("no cell with N ≥ 200 and n ≥ 12" if not big or not many
               else f"the sweep has setup {', '.join(pv['setup'])} only")
        out.append(Claim(text, "—", why, "not covered", rule))
    else:
        for label, where in groups:
            s = rows_where(s_all, where)
            s = s[(s["humans"] >= 200) & (s["robots"] >= 12)]
            d, per = _obstacle_gaps(s, obstacle_setups)
            if not len(d):
                out.append(Claim(text, scoped(label), "no (humans, robots) with both", "not covered", rule))
                continue
            ok = bool(np.all(np.abs(d) <= LITTLE))
            out.append(Claim(text, scoped(label),
                             f"{per}; largest gap {np.abs(d).max():.3f} over {len(d)} comparisons",
                             "holds" if ok else "does not hold", rule))
    return out


def _obstacle_gaps(s: pd.DataFrame, obstacle_setups: list) -> tuple:
    d = []
    for _, sl in s.groupby(["humans", "robots"]):
        base = sl.loc[sl["setup"] == "none", "median"]
        if not len(base):
            continue
        for o in obstacle_setups:
            v = sl.loc[sl["setup"] == o, "median"]
            if len(v):
                d.append(float(base.mean() - v.mean()))
    parts = [f"{x}: {s.loc[s['setup'] == x, 'median'].mean():.2f}" for x in ["none", *obstacle_setups]
             if (s["setup"] == x).any()]
    return np.asarray(d), "mean of cell medians by setup — " + ", ".join(parts)
