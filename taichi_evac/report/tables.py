"""The report's tables of rates: one row per cell, the boxplot grid, the heatmaps, the groups
compared."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import pandas as pd

from .study_data import Study, column_of, groups_of, primary_values, rows_where, with_primary

def cell_summary(study: Study) -> pd.DataFrame:
    """One row per planned cell: axis values, runs, failures and the rate's statistics."""
    runs = study.runs
    rows = []
    axis_cols = [column_of(k) for k in study.axis_keys]
    for _, cell in study.cells.iterrows():
        r = runs[runs["cell_id"] == cell["cell_id"]] if len(runs) else runs
        rate = r["evacuation_rate"].to_numpy(float) if len(r) else np.array([])
        ok = rate[np.isfinite(rate)]
        q1, med, q3 = (np.quantile(ok, [0.25, 0.5, 0.75]) if len(ok) else (np.nan,) * 3)
        steps = r["steps"].to_numpy(float) if len(r) else np.array([])
        rows.append({
            "cell_id": cell["cell_id"], "label": cell["label"],
            **{c: cell[c] for c in axis_cols},
            "runs": int(len(r)), "expected": study.seeds,
            "failures": int(r["failed"].sum()) if len(r) else 0,
            "mean": float(ok.mean()) if len(ok) else np.nan,
            "median": float(med), "q1": float(q1), "q3": float(q3), "iqr": float(q3 - q1),
            "min": float(ok.min()) if len(ok) else np.nan,
            "max": float(ok.max()) if len(ok) else np.nan,
            "l2_final_median": float(np.median(r["l2_error_final"])) if len(r) else np.nan,
            "ms_per_run_iteration": float(np.median(r["wall_seconds"].to_numpy() / steps * 1e3))
            if len(r) else np.nan,
            "safeguard_mean": float(r["safeguard_events"].mean()) if len(r) else np.nan,
            "violations": _count_sum(r, "violations"),
            "eta_max_raw": float(r["eta_max_raw"].max()) if len(r) else np.nan,
        })
    return pd.DataFrame(rows)


def _count_sum(r: pd.DataFrame, col: str) -> float:
    """Sum of a count column over the runs that record it; NaN when none does."""
    if col not in r.columns or not len(r):
        return np.nan
    v = pd.to_numeric(r[col], errors="coerce").dropna()
    return float(v.sum()) if len(v) else np.nan


@dataclass
class BoxGrid:
    """Rates for the paper's boxplot figure: rows = humans, columns = setup, x = robots."""

    humans: list
    setups: list
    robots: list
    groups: list  # labels
    data: dict  # (humans, setup) -> [group][robot index] -> 1-d array of rates


def box_grid(study: Study) -> BoxGrid:
    pv = primary_values(study)
    runs = study.runs
    groups = groups_of(study)
    data = {}
    for h in pv["humans"]:
        for s in pv["setup"]:
            panel = []
            for _, where in groups:
                sub = rows_where(runs, {"humans": h, "setup": s, **where})
                panel.append([sub.loc[sub["robots"] == n, "evacuation_rate"].to_numpy(float)
                              for n in pv["robots"]])
            data[(h, s)] = panel
    return BoxGrid(pv["humans"], pv["setup"], pv["robots"], [g for g, _ in groups], data)


@dataclass
class Heatmap:
    setup: str
    group: str
    humans: list
    robots: list
    median: np.ndarray  # (len(humans), len(robots)), NaN where no run


def heatmaps(study: Study, summary: pd.DataFrame) -> list:
    """Median rate over (humans, robots), one per (group, setup)."""
    s = with_primary(study, summary)
    pv = primary_values(study)
    out = []
    for label, where in groups_of(study):
        for setup in pv["setup"]:
            m = np.full((len(pv["humans"]), len(pv["robots"])), np.nan)
            sub = rows_where(s, {"setup": setup, **where})
            for _, row in sub.iterrows():
                m[pv["humans"].index(row["humans"]), pv["robots"].index(row["robots"])] = row["median"]
            out.append(Heatmap(setup, label, pv["humans"], pv["robots"], m))
    return out


@dataclass
class GroupComparison:
    """Median rate (and IQR) of each group, pooled over the other axes, per setup."""

    groups: list
    setups: list
    median: np.ndarray  # (len(setups), len(groups))
    q1: np.ndarray
    q3: np.ndarray


def group_comparison(study: Study) -> Optional[GroupComparison]:
    groups = groups_of(study)
    if len(groups) < 2 or not len(study.runs):
        return None
    setups = primary_values(study)["setup"]
    med = np.full((len(setups), len(groups)), np.nan)
    q1, q3 = med.copy(), med.copy()
    for i, s in enumerate(setups):
        for j, (_, where) in enumerate(groups):
            r = rows_where(study.runs, {"setup": s, **where})["evacuation_rate"].to_numpy(float)
            if len(r):
                q1[i, j], med[i, j], q3[i, j] = np.quantile(r, [0.25, 0.5, 0.75])
    return GroupComparison([g for g, _ in groups], setups, med, q1, q3)
