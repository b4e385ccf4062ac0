"""``DIR/report.html`` of a CMA-ES search (``taichi-evac tune``): one self-contained file.

The numbers come from the search's files in DIR (:mod:`taichi_evac.study.tune`) and are computed
here by :func:`build_context`; the plot functions ``plot_*(ax, ...)`` draw precomputed data and
compute nothing (as in :mod:`.figures`); the figures are embedded as base64 PNG, and the template
``templates/tune.html.j2`` is rendered once with autoescape on (the sweep report's environment and
filters, :func:`taichi_evac.report.render._env`).
"""
from __future__ import annotations

import json
import math
import pickle
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from .figures import to_png_base64
from .provenance import when

TEMPLATE = "tune.html.j2"
BEST_COLOR = "#d1495b"
MEAN_COLOR = "#1f3b73"
DEFAULT_COLOR = "#7f7f7f"


# -- plots -------------------------------------------------------------------------------------------
def plot_trace(ax: Axes, generation: np.ndarray, best_so_far: np.ndarray, quantiles: np.ndarray,
               default: Optional[float] = None, label: str = "objective") -> Axes:
    """The optimisation trace: best so far, and the population's objective per generation
    (``quantiles``: (G, 5) min, q25, median, q75, max); ``default``: the defaults' objective on
    the same training seeds (dashed)."""
    g = np.asarray(generation)
    q = np.asarray(quantiles, float)
    ax.fill_between(g, q[:, 0], q[:, 4], color=MEAN_COLOR, alpha=0.10, linewidth=0,
                    label="population min–max")
    ax.fill_between(g, q[:, 1], q[:, 3], color=MEAN_COLOR, alpha=0.25, linewidth=0,
                    label="population q25–q75")
    ax.plot(g, q[:, 2], color=MEAN_COLOR, linewidth=1.2, marker=".", label="population median")
    ax.step(g, best_so_far, where="post", color=BEST_COLOR, linewidth=1.8, marker="o", markersize=3.5,
            label="best so far")
    if default is not None and math.isfinite(default):
        ax.axhline(default, color=DEFAULT_COLOR, linestyle="--", linewidth=1.0,
                   label="defaults (same training seeds)")
    ax.set_xlabel("generation", fontsize=8)
    ax.set_ylabel(f"{label}\n(training seeds)", fontsize=8)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=7, frameon=True, framealpha=0.85, loc="best")
    return ax


def trace_figure(trace: dict) -> Figure:
    fig = Figure(figsize=(7.5, 3.4), layout="constrained")
    plot_trace(fig.subplots(), trace["generation"], trace["best_so_far"], trace["quantiles"],
               trace["default"], trace["label"])
    return fig


def plot_param_path(ax: Axes, generation: np.ndarray, mean: np.ndarray, best: np.ndarray,
                    best_so_far: np.ndarray, lower: float, upper: float, default: float, log: bool,
                    title: str) -> Axes:
    """A searched value per generation in its own units: the CMA mean the generation was drawn
    from, the generation's best candidate, the best so far; bounds and default as lines."""
    g = np.asarray(generation)
    ax.axhspan(lower, upper, color="#eef1f6", zorder=0)
    for b in (lower, upper):
        ax.axhline(b, color="#999999", linewidth=0.7, linestyle=":")
    ax.axhline(default, color=DEFAULT_COLOR, linewidth=1.0, linestyle="--", label="default")
    ax.plot(g, mean, color=MEAN_COLOR, marker="o", markersize=3, linewidth=1.3, label="CMA mean")
    ax.plot(g, best, color=BEST_COLOR, marker="x", markersize=4, linewidth=0, label="generation's best")
    ax.step(g, best_so_far, where="post", color=BEST_COLOR, linewidth=1.0, alpha=0.6, marker=".",
            label="best so far")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if log:
        ax.set_yscale("log")
    lo = min(lower, default) if not log or default > 0 else lower
    hi = max(upper, default)
    pad = (hi / lo) ** 0.05 if log else 0.05 * (hi - lo)
    ax.set_ylim(lo / pad, hi * pad) if log else ax.set_ylim(lo - pad, hi + pad)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("generation", fontsize=8)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)
    return ax


def params_figure(paths: Sequence[dict], per_row: int = 3) -> Figure:
    n = len(paths)
    cols = min(per_row, n)
    rows = -(-n // cols)
    fig = Figure(figsize=(3.3 * cols, 2.6 * rows + 0.5), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for i, p in enumerate(paths):
        plot_param_path(axes[i // cols][i % cols], p["generation"], p["mean"], p["best"],
                        p["best_so_far"], p["lower"], p["upper"], p["default"], p["log"],
                        f"{p['key']} ({p['scale']})")
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncols=4, fontsize=8, frameon=False)
    return fig


def plot_holdout(ax: Axes, labels: Sequence[str], default: np.ndarray, best: np.ndarray,
                 level: float = 0.95) -> Axes:
    """Held-out mean evacuation rate per cell with intervals: ``default``/``best`` (C, 3) rows of
    (mean, low, high)."""
    d, b = np.asarray(default, float), np.asarray(best, float)
    x = np.arange(len(labels))
    for arr, off, color, name in ((d, -0.12, DEFAULT_COLOR, "defaults"), (b, 0.12, BEST_COLOR, "best")):
        ax.errorbar(x + off, arr[:, 0], yerr=[arr[:, 0] - arr[:, 1], arr[:, 2] - arr[:, 0]], fmt="o",
                    color=color, capsize=4, markersize=5, linewidth=1.4,
                    label=f"{name} (mean, {100 * level:.0f}% interval)")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=8, rotation=0 if len(labels) < 5 else 30, ha="center" if len(labels) < 5 else "right")
    ax.set_xlim(-0.6, len(labels) - 0.4)
    ax.set_ylabel("evacuation rate\n(held-out seeds)", fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.tick_params(axis="y", labelsize=8)
    ax.legend(fontsize=7, frameon=False)
    return ax


def holdout_figure(h: dict) -> Figure:
    fig = Figure(figsize=(max(4.5, 1.6 * len(h["labels"]) + 2), 3.2), layout="constrained")
    plot_holdout(fig.subplots(), h["labels"], h["default"], h["best"], h["level"])
    return fig


# -- numbers ---------------------------------------------------------------------------------------
def _ratio(best: float, default: float) -> Optional[float]:
    return best / default if default != 0 else None


def load_search(root: str | Path) -> dict:
    """The search's files in ``root``: config, state, trials, generations, held-out table."""
    from ..study.tune import TuneDir, parse_tune

    root = Path(root)
    meta = json.loads((root / TuneDir.META).read_text())
    with open(root / TuneDir.STATE, "rb") as fh:
        state = pickle.load(fh)
    done = state["generation"]
    read = lambda name: pd.read_parquet(root / name) if (root / name).is_file() else None  # noqa: E731
    trials, gens = read(TuneDir.TRIALS), read(TuneDir.GENS)
    trials = trials[trials["generation"] < done].reset_index(drop=True)
    gens = gens[gens["generation"] < done].reset_index(drop=True)
    hold = read(TuneDir.HOLDOUT)
    hold_meta = json.loads((root / TuneDir.HOLDOUT_META).read_text()) if (root / TuneDir.HOLDOUT_META).is_file() else {}
    sessions = json.loads((root / "sessions.json").read_text()) if (root / "sessions.json").is_file() else []
    cfg = parse_tune(meta["raw"], source_text=meta.get("source_text"))
    best_text = (root / TuneDir.BEST).read_text() if (root / TuneDir.BEST).is_file() else None
    return {"root": root, "meta": meta, "state": state, "cfg": cfg, "trials": trials,
            "generations": gens, "holdout": hold, "holdout_meta": hold_meta,
            "sessions": sessions, "best_text": best_text}


def build_context(search: dict) -> dict:
    from ..study.tune import holdout_summary

    cfg, st, gens, trials = search["cfg"], search["state"], search["generations"], search["trials"]
    best = st["best"]
    figs = {}
    summary = holdout_summary(cfg, search["holdout"]) if search["holdout"] is not None else None
    default_train = summary["overall"]["objective_default_training"] if summary else None
    obj_label = ("mean evacuation rate" if cfg.quantile is None
                 else f"{cfg.quantile:g}-quantile of the evacuation rate")
    g = gens["generation"].to_numpy()
    if len(gens):
        figs["trace"] = to_png_base64(trace_figure({
            "generation": g, "best_so_far": gens["best_so_far"].to_numpy(float),
            "quantiles": gens[["q0", "q25", "q50", "q75", "q100"]].to_numpy(float),
            "default": default_train, "label": obj_label}))
        figs["params"] = to_png_base64(params_figure([
            {"key": p.key, "scale": p.scale, "log": p.scale == "log", "generation": g,
             "mean": gens[f"mean:{p.key}"].to_numpy(float), "best": gens[f"best:{p.key}"].to_numpy(float),
             "best_so_far": gens[f"best_so_far:{p.key}"].to_numpy(float),
             "lower": p.lower, "upper": p.upper, "default": p.default} for p in cfg.params]))
    rows = []
    if summary is not None:
        rows = summary["cells"] + [{"label": "all cells (averaged)", **summary["overall"],
                                    "overall": True}]
        figs["holdout"] = to_png_base64(holdout_figure({
            "labels": [r["label"] for r in rows],
            "default": [r["default"] for r in rows], "best": [r["best"] for r in rows],
            "level": summary["level"]}))
    final_mean = st.get("mean") or [float("nan")] * len(cfg.params)
    params = [{"key": p.key, "scale": p.scale, "lower": p.lower, "upper": p.upper,
               "default": p.default, "best": best["values"][p.key],
               "ratio": _ratio(best["values"][p.key], p.default), "mean": m}
              for p, m in zip(cfg.params, final_mean)]
    sessions = search["sessions"]
    search_s = float(st.get("search_seconds", float("nan")))
    hold_s = float(search["holdout_meta"].get("seconds", 0.0))
    per_gen = gens["seconds"].to_numpy(float) if len(gens) else np.array([])
    machines = []
    for s in sessions:
        machines.append({k: s.get(k) for k in ("cpu", "cores", "threads", "arch", "precision",
                                               "platform", "python", "numpy", "taichi",
                                               "taichi_evac", "git_commit", "git_dirty",
                                               "generations_computed")}
                        | {"loadavg": [round(x, 2) for x in s.get("loadavg") or []]}
                        | {"started": when(s.get("started")), "finished": when(s.get("finished"))})
    return {
        "title": f"{cfg.name} — taichi-evac tune",
        "name": cfg.name, "description": cfg.description,
        "config_hash": cfg.config_hash,
        "cfg": {"seeds": cfg.seeds, "holdout_seeds": cfg.holdout_seeds, "population": cfg.population,
                "generations": cfg.generations, "objective": cfg.objective, "sigma": cfg.sigma,
                "seed": cfg.seed, "cells": [c.label for c in cfg.cells], "cell_count": len(cfg.cells)},
        "objective_label": obj_label,
        "done": st["generation"], "runs_per_generation": cfg.population * cfg.seeds * len(cfg.cells),
        "best": best, "params": params, "summary": summary, "holdout_rows": rows,
        "default_train": default_train,
        # every candidate of every generation scored the same: the values did not matter here
        "flat": bool(len(gens) and (gens["q100"] - gens["q0"]).abs().max() == 0),
        "figs": figs,
        "timing": {"search": search_s, "holdout": hold_s, "total": search_s + hold_s,
                   # the first generation of a process compiles the kernels (or loads them)
                   "per_generation_median": float(np.median(per_gen[1:] if len(per_gen) > 1 else per_gen))
                   if len(per_gen) else float("nan"),
                   "first_generation": float(per_gen[0]) if len(per_gen) else float("nan"),
                   "sessions": len(sessions)},
        "machines": machines,
        "config_text": cfg.source_text or json.dumps(cfg.resolved(), indent=2),
        "best_text": search["best_text"],
        "trials": int(len(trials)),
        "root": str(Path(search["root"]).resolve()),
        "generated": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def render_html(context: dict) -> str:
    from .render import _env

    return _env().get_template(TEMPLATE).render(**context)


def render_tune_report(root: str | Path) -> Path:
    """Write ``root/report.html`` for the search in ``root``; return its path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from ..study.store import atomic_write_bytes

    html = render_html(build_context(load_search(root)))
    out = Path(root) / "report.html"
    atomic_write_bytes(out, html.encode("utf-8"))
    return out


__all__ = ["plot_trace", "plot_param_path", "plot_holdout", "trace_figure", "params_figure",
           "holdout_figure", "load_search", "build_context", "render_tune_report"]
