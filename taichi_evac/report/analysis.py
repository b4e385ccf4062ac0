"""The numbers a report shows, computed from a result directory (figures only draw them).

Everything here is plain data: pandas tables, NumPy arrays, small dataclasses. The three axes of the
paper's study (``humans``, ``robots``, ``setup``) are *primary*; every other axis of a sweep
(``controller``, ``friction``, ...) makes *groups* that the report shows side by side. Where the
``controller`` axis varies, :func:`controller_comparison` also compares the controllers slice by slice
(a slice: one value of every other axis).
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Any, Optional

import numpy as np
import pandas as pd

from ..params import FLAT_ALIASES, SETUPS
from ..study.store import CONFIG_TOML, Store, StoreError

PRIMARY = ("humans", "robots", "setup")
_ALIAS_OF = {f"{t}.{f}": a for a, (t, f) in FLAT_ALIASES.items()}
#: Trend claims hold when the mean change exceeds this and it has the right sign in 2/3 of slices.
TREND_MIN = 0.02
TREND_FRACTION = 2 / 3
#: "Obstacles matter little": every gap of the medians within this.
LITTLE = 0.05
#: "Over 90% evacuated": every cell's median above this.
HIGH = 0.90
PAPER_MS_PER_ITERATION = 40.0  # SPEC §11: MATLAB, N=250, n=16, 30×30, a 6-core 2018 laptop
CONTROLLER = "controller"
#: The order controllers are listed in; names not here follow, sorted.
CONTROLLER_ORDER = ("none", "naive", "paper", "paper-nonadaptive", "herd", "paper-herd")
#: The bootstrap interval of a median: resamples, confidence level, the Generator's seed.
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_LEVEL = 0.95
BOOTSTRAP_SEED = 2000
#: Two medians closer than this are tied (rates are fractions k/N: ties are exact, this absorbs round-off).
RANK_TIE = 1e-9


def column_of(axis_key: str) -> str:
    """The runs-table column of an axis key (``human.friction`` is stored as ``friction``)."""
    return _ALIAS_OF.get(axis_key, axis_key)


def _setup_order(values) -> list:
    vals = list(dict.fromkeys(values))
    return sorted(vals, key=lambda v: (SETUPS.index(v) if v in SETUPS else len(SETUPS), str(v)))


def _sorted_unique(series: pd.Series) -> list:
    vals = list(dict.fromkeys(series.tolist()))
    try:
        return sorted(vals)
    except TypeError:
        return vals


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):g}"
    return str(v)


# -- loading -------------------------------------------------------------------------------------
@dataclass
class Study:
    root: Path
    config: dict  # config.json: the resolved sweep
    runs: pd.DataFrame
    curves: pd.DataFrame
    snapshots: dict  # cell_id -> arrays
    sessions: list
    config_text: Optional[str]  # the TOML as written, when the sweep came from a file
    cells: pd.DataFrame = field(default=None)  # one row per planned cell: cell_id, label, axis values

    @property
    def axis_keys(self) -> list:
        return list(self.config.get("axes", {}))

    @property
    def group_keys(self) -> list:
        """Axis columns other than the primary ones."""
        return [column_of(k) for k in self.axis_keys if column_of(k) not in PRIMARY]

    @property
    def seeds(self) -> int:
        return int(self.config["seeds"])

    @property
    def runs_expected(self) -> int:
        return len(self.config["cells"]) * self.seeds


def load_study(root: str | Path) -> Study:
    store = Store.read(root)
    try:
        runs, curves = store.consolidate(write=True)
    except StoreError:  # a read-only directory still gets a report on stdout's behalf
        runs, curves = store.consolidate(write=False)
    text_path = Path(root) / CONFIG_TOML
    cells = pd.DataFrame([{"cell_id": c["cell_id"], "cell_index": c["index"], "label": c["label"],
                           **{column_of(k): v for k, v in c["values"].items()}}
                          for c in store.config["cells"]])
    return Study(root=Path(root), config=store.config, runs=runs, curves=curves,
                 snapshots=store.load_snapshots(), sessions=store.sessions(),
                 config_text=text_path.read_text() if text_path.exists() else None, cells=cells)


# -- groups --------------------------------------------------------------------------------------
def group_label(keys: list, values: tuple) -> str:
    return ", ".join(f"{k}={_fmt(v)}" for k, v in zip(keys, values)) if keys else "all runs"


def groups_of(study: Study) -> list:
    """[(label, {column: value})] in the order of the sweep's cells."""
    keys = study.group_keys
    if not keys:
        return [("all runs", {})]
    seen = {}
    for _, row in study.cells.iterrows():
        vals = tuple(row[k] for k in keys)
        seen.setdefault(vals, None)
    return [(group_label(keys, v), dict(zip(keys, v))) for v in seen]


def _select(df: pd.DataFrame, where: dict) -> pd.DataFrame:
    m = np.ones(len(df), bool)
    for k, v in where.items():
        m &= (df[k] == v).to_numpy()
    return df[m]


# -- tables --------------------------------------------------------------------------------------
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


def primary_values(study: Study) -> dict:
    """The values of humans, robots and setup present in the planned cells."""
    cells = study.cells
    out = {}
    base = study.runs if len(study.runs) else None
    for key in PRIMARY:
        if key in cells.columns:
            vals = cells[key].tolist()
        elif base is not None:
            vals = base[key].tolist()
        else:
            vals = [study.config["hashed"]["cells"][0]["scenario"][key]]
        out[key] = _setup_order(vals) if key == "setup" else sorted(set(vals))
    return out


def with_primary(study: Study, summary: pd.DataFrame) -> pd.DataFrame:
    """Summary rows with humans/robots/setup filled in also where they are not axes."""
    s = summary.copy()
    first = study.config["hashed"]["cells"]
    for key in PRIMARY:
        if key not in s.columns:
            s[key] = [c["scenario"][key] for c in first]
    return s


# -- figures' data -------------------------------------------------------------------------------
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
    runs = _runs_with_primary(study)
    groups = groups_of(study)
    data = {}
    for h in pv["humans"]:
        for s in pv["setup"]:
            panel = []
            for _, where in groups:
                sub = _select(runs, {"humans": h, "setup": s, **where})
                panel.append([sub.loc[sub["robots"] == n, "evacuation_rate"].to_numpy(float)
                              for n in pv["robots"]])
            data[(h, s)] = panel
    return BoxGrid(pv["humans"], pv["setup"], pv["robots"], [g for g, _ in groups], data)


def _runs_with_primary(study: Study) -> pd.DataFrame:
    return study.runs  # scenario columns are always present in the runs table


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
            sub = _select(s, {"setup": setup, **where})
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
            r = _select(study.runs, {"setup": s, **where})["evacuation_rate"].to_numpy(float)
            if len(r):
                q1[i, j], med[i, j], q3[i, j] = np.quantile(r, [0.25, 0.5, 0.75])
    return GroupComparison([g for g, _ in groups], setups, med, q1, q3)


@dataclass
class Band:
    label: str
    robots: Any
    group: str
    t: np.ndarray
    median: np.ndarray
    q1: np.ndarray
    q3: np.ndarray
    runs: int


def l2_bands(study: Study) -> dict:
    """(humans, setup) -> [Band per (robots, group)]: median and IQR of ‖ρ − ρ*‖ over the seeds."""
    pv = primary_values(study)
    curves = study.curves
    out: dict = {(h, s): [] for h in pv["humans"] for s in pv["setup"]}
    if not len(curves):
        return out
    cell_rows = with_primary(study, study.cells.rename(columns={}))
    groups = groups_of(study)
    for _, cell in cell_rows.iterrows():
        c = curves[curves["cell_id"] == cell["cell_id"]]
        if not len(c):
            continue
        wide = c.pivot_table(index="seed_index", columns="t", values="l2_error")
        arr = wide.to_numpy(float)
        q1, med, q3 = np.nanquantile(arr, [0.25, 0.5, 0.75], axis=0)
        g = next(label for label, where in groups if all(cell[k] == v for k, v in where.items()))
        out[(cell["humans"], cell["setup"])].append(Band(
            label=f"n={cell['robots']}" + ("" if len(groups) == 1 else f", {g}"),
            robots=cell["robots"], group=g, t=wide.columns.to_numpy(float),
            median=med, q1=q1, q3=q3, runs=arr.shape[0]))
    return out


@dataclass
class PlanView:
    """A scenario's plan as drawn, plan units (the unit square, model units, without a plan)."""

    is_plan: bool
    rings: list  # [(K, 2)] the walkable area's rings: the exterior first, then the holes
    bounds: tuple  # (xmin, ymin, xmax, ymax) of the walkable area: the axes' limits
    extent: tuple  # (left, right, bottom, top) of the model's unit square (the grid): origin + unit·[0,1]²
    unit: float  # plan length of one model unit
    origin: np.ndarray  # (2,) the plan point of the model's (0, 0)
    mask: np.ndarray  # (G, G) bool, the walkable cells
    cells: tuple  # (X, Y), each (G, G): the cells' centres, [i, k] with the first index x

    def to_plan(self, p) -> np.ndarray:
        return self.origin + self.unit * np.asarray(p, float)


def plan_view(arrays: dict) -> PlanView:
    """The :class:`PlanView` of a stored snapshot (``plan_*`` arrays, see
    :func:`taichi_evac.study.results.plan_arrays`; a snapshot without them is on the unit square)."""
    G = int(np.asarray(arrays["rho"]).shape[-1])
    if "plan_rings" in arrays:
        xy = np.asarray(arrays["plan_rings"], float)
        cuts = np.cumsum(np.asarray(arrays["plan_ring_sizes"], int))[:-1]
        rings = np.split(xy, cuts)
        unit = float(arrays["plan_unit"])
        origin = np.asarray(arrays["plan_origin"], float)
        mask = np.asarray(arrays["plan_mask"]) > 0
        is_plan = bool(arrays["plan_is_plan"])
    else:
        rings = [np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])]
        unit, origin, mask, is_plan = 1.0, np.zeros(2), np.ones((G, G), bool), False
    lo, hi = rings[0].min(axis=0), rings[0].max(axis=0)
    c = (np.arange(G) + 0.5) / G
    X, Y = np.meshgrid(origin[0] + unit * c, origin[1] + unit * c, indexing="ij")
    return PlanView(is_plan=is_plan, rings=rings, bounds=(lo[0], lo[1], hi[0], hi[1]),
                    extent=(origin[0], origin[0] + unit, origin[1], origin[1] + unit),
                    unit=unit, origin=origin, mask=mask, cells=(X, Y))


@dataclass
class SnapshotView:
    cell_id: str
    label: str
    setup: str
    arrays: dict  # the stored snapshot, model units
    evac_radius: float  # plan units
    safe_locations: list  # plan units
    rate: Optional[float]  # the representative run's final evacuation rate
    plan: Optional[PlanView] = None
    drawn: dict = field(default_factory=dict)  # what the figure draws, plan units (snapshot_drawing)
    scales: dict = field(default_factory=dict)  # its colour and arrow scales


def obstacle_shapes(arrays: dict, L: int, unit: float) -> list:
    """The L moving obstacles' shapes [(K_l, 2)] of a stored snapshot, plan units, about their
    reference points: ``plan_obstacle_shapes`` (see
    :func:`taichi_evac.study.results.plan_arrays`); a snapshot stored before them holds squares of
    ``obstacle_side`` (model units) about their centres."""
    if "plan_obstacle_shapes" in arrays:
        padded = np.asarray(arrays["plan_obstacle_shapes"], float)
        sizes = np.asarray(arrays["plan_obstacle_sizes"], int)
        return [padded[l, :sizes[l]] for l in range(L)]
    h = 0.5 * float(arrays["obstacle_side"]) * unit
    return [np.array([[-h, -h], [h, -h], [h, h], [-h, h]])] * L


def snapshot_drawing(arrays: dict, plan: PlanView) -> tuple:
    """(drawn, scales) of a stored snapshot: positions, velocities and the moving obstacles'
    polygons (``obstacles``: per instant, per obstacle, (K_l, 2)) in plan units,
    ρ, ρ* and u NaN off the walkable cells; the arrow scales (plan units of arrow per unit of the
    quantity: the largest arrow of a figure is 6% of a model unit, F's 5%) and ρ's colour scale."""
    u_len = plan.unit
    t = np.asarray(arrays["t"], float)
    S = len(t)
    off = ~plan.mask
    vel = np.asarray(arrays["human_vel"], float) * u_len
    u = np.asarray(arrays["u"], float) * u_len
    u[:, off] = np.nan
    rho = np.asarray(arrays["rho"], float).copy()
    rho[:, off] = np.nan
    rho_star = np.asarray(arrays["rho_star"], float).copy()
    rho_star[off] = np.nan
    nav = np.asarray(arrays["nav_force"], float)
    L = int(arrays["n_obstacles"])
    centers = plan.to_plan(np.asarray(arrays["obs_center"], float)[:, :L])  # (S, L, 2)
    shapes = obstacle_shapes(arrays, L, u_len)
    drawn = {
        "t": t, "human_pos": plan.to_plan(arrays["human_pos"]), "human_vel": vel,
        "robot_pos": plan.to_plan(arrays["robot_pos"]),
        "robot_theta": np.asarray(arrays["robot_theta"], float),
        "nav_force": nav, "u": u, "rho": rho, "rho_star": rho_star,
        "obs_center": centers, "n_obstacles": L,
        "obstacles": [[centers[j, l] + shapes[l] for l in range(L)] for j in range(S)],
    }
    speed = np.hypot(vel[..., 0], vel[..., 1])
    vmax_speed = float(speed.max()) if speed.size and speed.max() > 0 else 1.0
    force = np.hypot(nav[..., 0], nav[..., 1])
    fmax = float(force.max()) if force.size and force.max() > 0 else 1.0
    umax = np.nan_to_num(np.hypot(u[..., 0], u[..., 1])).reshape(S, -1).max(axis=1)  # (S,)
    scales = {
        "velocity": 0.06 * u_len / vmax_speed, "force": 0.05 * u_len / fmax,
        "u": [0.06 * u_len / (m or 1.0) for m in umax], "umax": umax / u_len,
        "robot_arrow": 0.06 * u_len,
        "rho_max": float(np.nanmax(rho)) if np.isfinite(rho).any() and np.nanmax(rho) > 0 else 1.0,
    }
    return drawn, scales


def snapshot_views(study: Study, limit: int = 4) -> list:
    """The representative runs to draw: per group (the paper's controller first) and setup, the cell
    with most humans and robots; at most ``limit``."""
    if not study.snapshots:
        return []
    s = with_primary(study, study.cells)
    groups = groups_of(study)
    order = sorted(range(len(groups)),
                   key=lambda i: 0 if groups[i][1].get("controller", "paper") == "paper" else 1)
    views = []
    for where, setup in [(groups[i][1], st) for i in order for st in primary_values(study)["setup"]]:
        if len(views) >= limit:
            break
        sub = _select(s, {"setup": setup, **where})
        sub = sub[sub["cell_id"].isin(list(study.snapshots))]
        if not len(sub):
            continue
        row = sub.sort_values(["humans", "robots"]).iloc[-1]
        arrays = study.snapshots[row["cell_id"]]
        sc = arrays["meta"].get("scenario", {})
        r = study.runs
        rate = None
        if len(r):
            m = r[(r["cell_id"] == row["cell_id"]) & (r["seed_index"] == 0)]
            rate = float(m["evacuation_rate"].iloc[0]) if len(m) else None
        plan = plan_view(arrays)
        if "plan_safe" in arrays:
            safe = [tuple(p) for p in np.asarray(arrays["plan_safe"], float)]
        else:
            safe = [tuple(p) for p in sc.get("safe_locations", [[13 / 16, 0.5]])]
        drawn, scales = snapshot_drawing(arrays, plan)
        views.append(SnapshotView(row["cell_id"], row["label"], setup, arrays,
                                  float(sc.get("evac_radius", 0.15)) * plan.unit, safe, rate,
                                  plan=plan, drawn=drawn, scales=scales))
    return views


def chance_level(study: Study, n: int = 1000) -> float:
    """The rate of a crowd spread uniformly over the walkable area: the share of it within
    ``evac_radius`` of a safe location (of the first cell). A cell near it has not been guided at
    all. Without a plan the area is Ω = [0,1]²; on a plan, its walkable polygon."""
    sc = study.config["hashed"]["cells"][0]["scenario"]
    if sc.get("geometry", {}).get("walkable"):
        return _plan_chance(sc)
    c = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(c, c, indexing="ij")
    inside = np.zeros_like(X, dtype=bool)
    for mx, my in sc["safe_locations"]:
        inside |= (X - mx) ** 2 + (Y - my) ** 2 < sc["evac_radius"] ** 2
    return float(inside.mean())


def _plan_chance(sc: dict) -> float:
    """:func:`chance_level` on a plan: area(walkable ∩ the safe discs) / area(walkable), exact up to
    the discs' polygons (256 sides)."""
    import shapely

    from .. import geometry
    from ..config import scenario_from_dict

    lay = geometry.layout(scenario_from_dict(sc))
    r = float(sc["evac_radius"])
    discs = shapely.union_all([shapely.Point(*p).buffer(r, quad_segs=64) for p in lay.safe])
    return float(lay.polygon.intersection(discs).area / lay.polygon.area)


def violations(study: Study) -> dict:
    """The runs' wall/obstacle violations (agent, step pairs the simulator found outside the
    walkable area or in a moving obstacle; expected 0): the total, the runs and cells with any, and how many
    runs did not record the count (results from before the count existed)."""
    runs = study.runs
    col = (pd.to_numeric(runs["violations"], errors="coerce") if "violations" in runs.columns
           else pd.Series(np.nan, index=runs.index, dtype=float))
    counted = col.notna()
    bad = counted & (col > 0)
    per_cell = (col[bad].groupby(runs.loc[bad, "cell_id"]).sum() if bad.any()
                else pd.Series(dtype=float))
    labels = dict(zip(study.cells["cell_id"], study.cells["label"])) if len(study.cells) else {}
    return {
        "total": int(col[counted].sum()) if counted.any() else 0,
        "runs": int(len(runs)),
        "runs_counted": int(counted.sum()),
        "runs_uncounted": int((~counted).sum()),
        "runs_with": int(bad.sum()),
        "cells_with": [{"cell_id": c, "label": labels.get(c, c), "violations": int(v)}
                       for c, v in per_cell.items()],
    }


# -- paper claims --------------------------------------------------------------------------------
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
    parts = [f"{_fmt(v)}: {g['median'].mean():.2f}" for v, g in s.groupby(axis)]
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
            out.append(Claim(text, "—", f"the sweep has one {axis} value ({_fmt(pv[axis][0])})",
                             "not covered", rule))
            continue
        for label, where in groups:
            s = _select(s_all, where)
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
            s = _select(s_all, where)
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
        s = _select(s_all, where)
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
            s = _select(s_all, where)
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


# -- controllers compared -------------------------------------------------------------------------
def controllers_vary(study: Study) -> bool:
    """Whether the sweep's ``[axes]`` has ``controller`` with two values or more."""
    return len(study.config.get("axes", {}).get(CONTROLLER, [])) >= 2


def controller_order(names) -> list:
    """``names`` (unique) in :data:`CONTROLLER_ORDER`, unknown names after them, sorted."""
    names = list(dict.fromkeys(names))
    known = [c for c in CONTROLLER_ORDER if c in names]
    return known + sorted((c for c in names if c not in CONTROLLER_ORDER), key=str)


def bootstrap_median_ci(samples, resamples: int = BOOTSTRAP_RESAMPLES, level: float = BOOTSTRAP_LEVEL,
                        seed: int = BOOTSTRAP_SEED) -> tuple:
    """Median and percentile-bootstrap interval of the median of each sample.

    ``samples``: a sequence of 1-d arrays (non-finite values are dropped). Returns three arrays
    ``(median, lo, hi)``, NaN where a sample has no finite value. Deterministic: the resampling of a
    sample of size n uses ``numpy.random.default_rng([seed, n])``, so a sample's interval depends on
    its values alone, not on the other samples. Vectorised over the samples of each size: with the
    sample sorted and each resample's indices sorted, a resample is sorted too, and its median is
    read off its middle index (or two), with no per-resample sort.
    """
    data = [np.asarray(x, float).ravel() for x in samples]
    data = [x[np.isfinite(x)] for x in data]
    med, lo, hi = (np.full(len(data), np.nan) for _ in range(3))
    alpha = (1.0 - level) / 2
    by_size: dict = {}
    for i, x in enumerate(data):
        if len(x):
            by_size.setdefault(len(x), []).append(i)
    for n, idx in by_size.items():
        X = np.sort(np.stack([data[i] for i in idx]), axis=1)  # (C, n)
        draws = np.sort(np.random.default_rng([seed, n]).integers(0, n, size=(resamples, n)), axis=1)
        if n % 2:
            boot = X[:, draws[:, n // 2]]  # (C, resamples)
            m = X[:, n // 2]
        else:
            boot = 0.5 * (X[:, draws[:, n // 2 - 1]] + X[:, draws[:, n // 2]])
            m = 0.5 * (X[:, n // 2 - 1] + X[:, n // 2])
        q = np.quantile(boot, [alpha, 1.0 - alpha], axis=1)
        med[idx], lo[idx], hi[idx] = m, q[0], q[1]
    return med, lo, hi


def rank_desc(values) -> np.ndarray:
    """Ranks of ``values``, 1 = largest; ties (within :data:`RANK_TIE`) share the best of their
    ranks and the next rank is skipped (1, 1, 3); NaN gets no rank (NaN)."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    out = np.full(len(v), np.nan)
    out[ok] = [1 + int(np.sum(v[ok] > x + RANK_TIE)) for x in v[ok]]
    return out


def _slice_value(v: Any) -> Any:
    """A cell's axis value as a slice key: None where the cell lacks the axis, lists as JSON."""
    if isinstance(v, (list, tuple, dict, np.ndarray)):
        return json.dumps(v.tolist() if isinstance(v, np.ndarray) else v)
    return None if pd.isna(v) else v


_SHORT = {"humans": "N", "robots": "n"}


def slice_label(keys: list, values: tuple, drop: tuple = (), short: bool = False) -> str:
    """``humans=250, robots=16`` (``short``: ``N=250, n=16``): the slice's axis values, leaving out
    ``drop`` and missing ones."""
    parts = [f"{_SHORT.get(k, k) if short else k}={_fmt(v)}" for k, v in zip(keys, values)
             if k not in drop and v is not None]
    return ", ".join(parts) or "all runs"


@dataclass
class ControllerPanel:
    """One setup's slices for the figure: ``[slice, controller]`` arrays."""

    setup: str
    slices: list  # labels, the setup left out
    controllers: list
    median: np.ndarray  # (len(slices), len(controllers)), NaN where no run
    lo: np.ndarray
    hi: np.ndarray
    rank: np.ndarray


@dataclass
class ControllerClaim:
    """One paper claim measured on one controller's runs (over the other groups, if any)."""

    controller: str
    claim: str
    verdict: str  # "holds" | "fails" | "partly" (holds in some groups) | "not testable"
    held: int  # groups where it holds
    tested: int  # groups where it was measured
    detail: str  # "scope: verdict — measured" per group


@dataclass
class ControllerComparison:
    """The controllers of a sweep compared slice by slice (a slice: one value of every other axis)."""

    controllers: list  # display order
    slice_keys: list  # the axis columns that make a slice
    setups: list
    table: pd.DataFrame  # one row per (slice, controller): slice, setup, slice keys, controller,
    #                      cells, runs, median, lo, hi, rank
    overall: pd.DataFrame  # one row per (setup, controller): slices, mean_rank, wins, mean_median, place
    best: dict  # setup -> [controller, ...] (several when tied; empty when no complete slice)
    panels: list  # ControllerPanel per setup
    claims: list  # ControllerClaim per (controller, claim)
    claim_texts: list  # the claims, in paper_claims' order
    resamples: int = BOOTSTRAP_RESAMPLES
    level: float = BOOTSTRAP_LEVEL
    seed: int = BOOTSTRAP_SEED

    def slice_rows(self) -> list:
        """One dict per slice: label, setup, the slice's values and one entry per controller."""
        rows: dict = {}
        for r in self.table.to_dict("records"):
            row = rows.setdefault(r["slice"], {"slice": r["slice"], "setup": r["setup"],
                                               "values": {k: r[k] for k in self.slice_keys},
                                               "by": {}})
            row["by"][r["controller"]] = {k: r[k] for k in ("runs", "median", "lo", "hi", "rank")}
        return list(rows.values())

    def claim_matrix(self) -> list:
        """One dict per claim: its text and {controller: ControllerClaim}."""
        by = {(c.claim, c.controller): c for c in self.claims}
        return [{"claim": t, "by": {c: by.get((t, c)) for c in self.controllers}}
                for t in self.claim_texts]


def controller_subset(study: Study, controller: str) -> Study:
    """The study restricted to one controller's cells, without the controller axis."""
    keep = [i for i, c in enumerate(study.config["cells"]) if c["values"].get(CONTROLLER) == controller]
    ids = [study.config["cells"][i]["cell_id"] for i in keep]
    config = dict(study.config)
    config["axes"] = {k: v for k, v in study.config.get("axes", {}).items() if k != CONTROLLER}
    config["cells"] = [study.config["cells"][i] for i in keep]
    config["hashed"] = dict(study.config["hashed"],
                            cells=[study.config["hashed"]["cells"][i] for i in keep])
    runs = study.runs[study.runs["cell_id"].isin(ids)] if len(study.runs) else study.runs
    curves = study.curves[study.curves["cell_id"].isin(ids)] if len(study.curves) else study.curves
    cells = study.cells[study.cells["cell_id"].isin(ids)].reset_index(drop=True)
    return replace(study, config=config, runs=runs.reset_index(drop=True),
                   curves=curves.reset_index(drop=True),
                   snapshots={k: v for k, v in study.snapshots.items() if k in ids}, cells=cells)


_CLAIM_VERDICT = {"holds": "holds", "does not hold": "fails", "not covered": "not testable"}


def controller_claims(study: Study, summary: pd.DataFrame, controllers: list) -> tuple:
    """``paper_claims`` on each controller's runs: ([ControllerClaim], [claim text]). Where other
    axes make groups (friction, ...), a claim "holds" for a controller if it holds in every group
    where it was measured, "fails" if in none, "partly" otherwise."""
    texts: list = []
    out = []
    for ctl in controllers:
        sub = controller_subset(study, ctl)
        claims = paper_claims(sub, summary[summary["cell_id"].isin(sub.cells["cell_id"])]
                              .reset_index(drop=True))
        by: dict = {}
        for c in claims:
            by.setdefault(c.claim, []).append(c)
            if c.claim not in texts:
                texts.append(c.claim)
        for text, cs in by.items():
            tested = [c for c in cs if c.verdict != "not covered"]
            held = sum(c.verdict == "holds" for c in tested)
            verdict = ("not testable" if not tested else "holds" if held == len(tested)
                       else "fails" if held == 0 else "partly")
            detail = "; ".join((f"{c.scope}: " if c.scope != "—" else "") +
                               f"{_CLAIM_VERDICT[c.verdict]} — {c.measured}" for c in cs)
            out.append(ControllerClaim(ctl, text, verdict, held, len(tested), detail))
    return out, texts


def controller_comparison(study: Study, summary: Optional[pd.DataFrame] = None,
                          resamples: int = BOOTSTRAP_RESAMPLES, level: float = BOOTSTRAP_LEVEL,
                          seed: int = BOOTSTRAP_SEED, claims: bool = True) -> Optional[ControllerComparison]:
    """Each controller's median rate per slice, with its bootstrap interval and rank; the ranking
    per setup over the complete slices; the paper's claims per controller. None unless the
    controller axis varies.

    A slice is one combination of every axis value but the controller's (an axis missing from a
    cell counts as its own value). Within a slice the controllers are ranked by median (1 = best;
    ties share the best rank, :func:`rank_desc`). Per setup, a controller's mean rank and wins
    (slices where it ranks 1, ties included) are taken over the *complete* slices, where every
    controller has a run, so that all mean ranks are over the same slices; the best controller of a
    setup has the lowest mean rank, then the most wins, then the highest mean median; those still
    equal are all named.
    """
    if not controllers_vary(study):
        return None
    keys = [column_of(k) for k in study.axis_keys if column_of(k) != CONTROLLER]
    cells = with_primary(study, study.cells)
    controllers = controller_order(cells[CONTROLLER].tolist())
    setups = _setup_order(cells["setup"].tolist())
    rates: dict = {}
    if len(study.runs):
        codes, ids = pd.factorize(study.runs["cell_id"])
        order = np.argsort(codes, kind="stable")
        parts = np.split(study.runs["evacuation_rate"].to_numpy(float)[order],
                         np.cumsum(np.bincount(codes, minlength=len(ids)))[:-1])
        rates = dict(zip(ids, parts))

    # (slice values, controller) -> cell ids, in the order of the planned cells
    members: dict = {}
    setup_of: dict = {}
    for rec in cells.to_dict("records"):
        vals = tuple(_slice_value(rec.get(k)) for k in keys)
        members.setdefault((vals, rec[CONTROLLER]), []).append(rec["cell_id"])
        setup_of.setdefault(vals, rec["setup"])
    slices = list(setup_of)

    pairs = [(v, c) for v in slices for c in controllers]
    samples = [np.concatenate([rates.get(cid, np.array([])) for cid in members.get(p, [])] or [np.array([])])
               for p in pairs]
    med, lo, hi = bootstrap_median_ci(samples, resamples=resamples, level=level, seed=seed)
    C = len(controllers)
    rank = np.concatenate([rank_desc(med[i:i + C]) for i in range(0, len(pairs), C)]) if pairs else med
    table = pd.DataFrame([{
        "slice": slice_label(keys, v), "setup": setup_of[v], **dict(zip(keys, v)), CONTROLLER: c,
        "cells": len(members.get((v, c), [])),
        "runs": int(np.isfinite(samples[i]).sum()),
        "median": med[i], "lo": lo[i], "hi": hi[i], "rank": rank[i]}
        for i, (v, c) in enumerate(pairs)])

    overall_rows, best, panels = [], {}, []
    for s in setups:
        sl = [v for v in slices if setup_of[v] == s]
        at = [slices.index(v) for v in sl]
        M = med.reshape(len(slices), C)[at]
        R = rank.reshape(len(slices), C)[at]
        panels.append(ControllerPanel(s, [slice_label(keys, v, drop=("setup",), short=True) for v in sl],
                                      controllers, M, lo.reshape(len(slices), C)[at],
                                      hi.reshape(len(slices), C)[at], R))
        complete = np.all(np.isfinite(R), axis=1)
        Rc, Mc = R[complete], M[complete]
        n = int(complete.sum())
        mean_rank = Rc.mean(axis=0) if n else np.full(C, np.nan)
        wins = (Rc == 1).sum(axis=0) if n else np.zeros(C, int)
        mean_median = Mc.mean(axis=0) if n else np.full(C, np.nan)
        key = [(mean_rank[j], -wins[j], -mean_median[j]) for j in range(C)]
        place = [1 + sum(_before(key[k], key[j]) for k in range(C)) if n else np.nan for j in range(C)]
        best[s] = [controllers[j] for j in range(C) if n and place[j] == 1]
        for j, c in enumerate(controllers):
            overall_rows.append({"setup": s, CONTROLLER: c, "slices": n, "slices_total": len(sl),
                                 "mean_rank": float(mean_rank[j]), "wins": int(wins[j]),
                                 "mean_median": float(mean_median[j]), "place": place[j]})
    order = {"setup": setups.index, CONTROLLER: controllers.index}
    overall = pd.DataFrame(overall_rows).sort_values(
        ["setup", "place", CONTROLLER], kind="stable", na_position="last",
        key=lambda col: col.map(order[col.name]) if col.name in order else col)
    if claims:
        if summary is None:
            summary = cell_summary(study)
        ctl_claims, texts = controller_claims(study, summary, controllers)
    else:
        ctl_claims, texts = [], []
    return ControllerComparison(controllers, keys, setups, table, overall.reset_index(drop=True), best,
                                panels, ctl_claims, texts, resamples, level, seed)


def _before(a: tuple, b: tuple) -> bool:
    """Whether key ``a`` ranks strictly before ``b`` (lexicographic, ties within RANK_TIE)."""
    for x, y in zip(a, b):
        if x < y - RANK_TIE:
            return True
        if x > y + RANK_TIE:
            return False
    return False


# -- timings and provenance ----------------------------------------------------------------------
def timings(study: Study, summary: pd.DataFrame) -> dict:
    runs = study.runs
    sessions = []
    total_wall = 0.0
    for s in study.sessions:
        end = s.get("finished") or s.get("last_chunk_at") or s.get("started")
        wall = max(0.0, float(end) - float(s["started"]))
        total_wall += wall
        sessions.append({
            "id": s.get("id"), "status": s.get("status") if s.get("finished") else "killed / still running",
            "started": _when(s.get("started")), "ended": _when(end), "wall": wall,
            "runs_computed": s.get("runs_computed", 0), "runs_before": s.get("runs_before", 0),
            "workers": s.get("workers"), "threads": s.get("threads_per_worker"),
            "executor": s.get("executor"), "chunk_size": s.get("chunk_size"),
            "host": s.get("host"), "errors": s.get("errors", []),
        })
    computed = sum(s["runs_computed"] for s in sessions)
    run_iterations = float((runs["steps"]).sum()) if len(runs) else 0.0
    chunk_seconds = float(runs["wall_seconds"].sum()) if len(runs) else 0.0
    out = {
        "sessions": sessions,
        "total_wall": total_wall,
        "runs_done": int(len(runs)),
        "runs_computed": computed,
        "runs_per_second": computed / total_wall if total_wall > 0 else float("nan"),
        "run_iterations": run_iterations,
        "wall_ms_per_run_iteration": total_wall / run_iterations * 1e3 if run_iterations else float("nan"),
        "worker_ms_per_run_iteration": chunk_seconds / run_iterations * 1e3 if run_iterations else float("nan"),
        "worker_seconds": chunk_seconds,
        "paper_ms_per_iteration": PAPER_MS_PER_ITERATION,
    }
    s = with_primary(study, summary)
    s = s[s["runs"] > 0]
    out["cost"] = {"humans": s["humans"].to_numpy(float), "robots": s["robots"].to_numpy(float),
                   "ms": s["ms_per_run_iteration"].to_numpy(float)}
    ref = s[(s["humans"] == 250) & (s["robots"] == 16)]
    out["ms_at_paper_case"] = float(ref["ms_per_run_iteration"].median()) if len(ref) else None
    return out


def _when(t) -> str:
    if t is None:
        return "—"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(t)))


def _git(*args: str) -> Optional[str]:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def provenance(study: Study) -> dict:
    commit = _git("rev-parse", "HEAD")
    # uncommitted or untracked files of the package itself: the commit alone does not say what ran
    dirty = _git("status", "--porcelain", "--", str(Path(__file__).resolve().parents[1])) if commit else None
    versions = {}
    for pkg in ("taichi-evac", "taichi", "numpy", "scipy", "pandas", "pyarrow", "matplotlib",
                "jinja2", "tqdm"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = "not installed"
    if versions["taichi-evac"] == "not installed":
        from .._version import __version__

        versions["taichi-evac"] = f"{__version__} (source tree)"
    versions["python"] = platform.python_version()
    sessions = study.sessions
    runs = study.runs
    first = study.config["hashed"]["cells"][0]["scenario"] if study.config["hashed"]["cells"] else {}
    taichi = [s.get("taichi") for s in sessions if s.get("taichi")]
    hosts = sorted({s.get("host") for s in sessions if s.get("host")})
    cpus = sorted({s.get("cpu") for s in sessions if s.get("cpu")})
    threads = sorted({int(t) for t in runs["threads"].unique()}) if len(runs) else []
    return {
        "name": study.config.get("name"),
        "description": study.config.get("description", ""),
        "config_hash": study.config.get("config_hash"),
        "config_text": study.config_text,
        "config_json": json.dumps({k: study.config[k] for k in ("name", "seeds", "seed", "chunk",
                                                                "snapshots", "base", "axes")
                                   if k in study.config}, indent=2),
        "seeds": study.seeds,
        "seed": study.config.get("seed", 0),
        "commit": commit or "not available (not a git checkout, or no commit yet)",
        "dirty": bool(dirty),
        "versions": versions,
        "arch": sorted({t.get("arch") for t in taichi if t.get("arch")}) or [first.get("arch")],
        "precision": sorted({t.get("precision") for t in taichi if t.get("precision")}) or [first.get("precision")],
        "threads": threads,
        "hosts": hosts or [platform.node()],
        "cpus": cpus,
        "cores": sorted({s.get("cores") for s in sessions if s.get("cores")}),
        "platform": sorted({s.get("platform") for s in sessions if s.get("platform")}),
        "started": _when(min((s["started"] for s in sessions), default=None)),
        "ended": _when(max(((s.get("finished") or s.get("last_chunk_at") or s["started"])
                            for s in sessions), default=None)),
        "generated": _when(time.time()),
        "root": str(study.root.resolve()),
        "user": os.environ.get("USER", ""),
    }


def headline(study: Study, summary: pd.DataFrame, claims: list,
             comparison: Optional[ControllerComparison] = None) -> dict:
    """The overview's numbers. Where the controller axis varies, ``controllers`` names the best
    controller of each setup (``comparison``, computed here when not given); else it is None."""
    runs = study.runs
    rate = runs["evacuation_rate"].to_numpy(float) if len(runs) else np.array([])
    done = summary[summary["runs"] > 0]
    best = done.loc[done["median"].idxmax()] if len(done) else None
    worst = done.loc[done["median"].idxmin()] if len(done) else None
    covered = [c for c in claims if c.verdict != "not covered"]
    return {
        "cells": int(len(summary)),
        "cells_done": int((summary["runs"] >= summary["expected"]).sum()),
        "runs": int(len(runs)),
        "runs_expected": study.runs_expected,
        "complete": len(runs) >= study.runs_expected,
        "failures": int(runs["failed"].sum()) if len(runs) else 0,
        "median_rate": float(np.median(rate)) if len(rate) else float("nan"),
        "mean_rate": float(rate.mean()) if len(rate) else float("nan"),
        "best": None if best is None else {"label": best["label"], "median": float(best["median"])},
        "worst": None if worst is None else {"label": worst["label"], "median": float(worst["median"])},
        "claims_held": sum(c.verdict == "holds" for c in covered),
        "claims_covered": len(covered),
        "claims_total": len(claims),
        "chance": chance_level(study),
        "controllers": _best_controllers(study, summary, comparison),
        "violations": violations(study),
    }


def _best_controllers(study: Study, summary: pd.DataFrame,
                      comparison: Optional[ControllerComparison]) -> Optional[list]:
    if not controllers_vary(study):
        return None
    cmp = comparison or controller_comparison(study, summary, claims=False)
    out = []
    for s in cmp.setups:
        names = cmp.best.get(s, [])
        o = cmp.overall[(cmp.overall["setup"] == s) & cmp.overall[CONTROLLER].isin(names)]
        first = o.iloc[0] if len(o) else None
        out.append({"setup": s, "best": names,
                    "mean_rank": float(first["mean_rank"]) if first is not None else float("nan"),
                    "wins": int(first["wins"]) if first is not None else 0,
                    "slices": int(first["slices"]) if first is not None else 0,
                    "controllers": len(cmp.controllers)})
    return out
