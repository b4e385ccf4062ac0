"""The controllers of a sweep compared slice by slice, where the ``controller`` axis varies (a
slice: one value of every other axis): medians with bootstrap intervals, ranks, the best per setup
and the paper's claims per controller."""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from typing import Any, Optional

import numpy as np
import pandas as pd

from ..controllers import available
from .claims import paper_claims
from .stats import (BOOTSTRAP_LEVEL, BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, RANK_TIE,
                    bootstrap_median_ci, rank_desc)
from .study_data import Study, column_of, fmt_value, setup_order, with_primary
from .tables import cell_summary

CONTROLLER = "controller"
#: The order controllers are listed in; names not here follow, sorted.
CONTROLLER_ORDER = available()  # the registry's (controllers.register(order=...))


def controllers_vary(study: Study) -> bool:
    """Whether the sweep's ``[axes]`` has ``controller`` with two values or more."""
    return len(study.config.get("axes", {}).get(CONTROLLER, [])) >= 2


def controller_order(names) -> list:
    """``names`` (unique) in :data:`CONTROLLER_ORDER`, unknown names after them, sorted."""
    names = list(dict.fromkeys(names))
    known = [c for c in CONTROLLER_ORDER if c in names]
    return known + sorted((c for c in names if c not in CONTROLLER_ORDER), key=str)


def _slice_value(v: Any) -> Any:
    """A cell's axis value as a slice key: None where the cell lacks the axis, lists as JSON."""
    if isinstance(v, (list, tuple, dict, np.ndarray)):
        return json.dumps(v.tolist() if isinstance(v, np.ndarray) else v)
    return None if pd.isna(v) else v


_SHORT = {"humans": "N", "robots": "n"}


def slice_label(keys: list, values: tuple, drop: tuple = (), short: bool = False) -> str:
    """``humans=250, robots=16`` (``short``: ``N=250, n=16``): the slice's axis values, leaving out
    ``drop`` and missing ones."""
    parts = [f"{_SHORT.get(k, k) if short else k}={fmt_value(v)}" for k, v in zip(keys, values)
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
    setups = setup_order(cells["setup"].tolist())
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
