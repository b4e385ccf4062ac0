"""``taichi-evac tune CONFIG --out DIR``: CMA-ES search of controller parameters.

A tune file names the values to search, their bounds and the training scenarios; every
candidate is simulated with the batched simulator (:func:`taichi_evac.simulation.simulate_runs`):
each generation runs, per training cell, ONE batch of λ candidates × ``seeds`` runs. The
optimiser is the maintained ``cmaes`` package (:class:`cmaes.CMA`, with bounds)::

    name = "tune-paper"
    description = "..."
    seeds = 8             # training seeds per candidate and cell: run indices 0 .. seeds-1
    holdout_seeds = 32    # seeds of the final comparison: run indices 10_000 .. 10_000+holdout_seeds-1
    budget = 20           # generations; or budget = {generations = 20}; or {candidates = 320}
                          # (candidates: ceil(candidates / population) generations)
    population = 16       # λ, optional (cmaes's default 4 + floor(3 ln d) for d searched values)
    seed = 0              # base seed of the simulations and the optimiser's random stream
    sigma = 0.3           # optional: initial step, a fraction of each value's normalised range
    objective = "mean"    # or "quantile:0.1"
    [base]                # scenario values shared by every cell and candidate (keys of `run`)
    controller = "paper"
    humans = 250
    [search]              # key = [lower, upper, "log" | "linear"]  ("linear" when left out)
    "gains.k_u" = [0.01, 1.0, "log"]
    "gains.k_eta" = [0.01, 1.0, "log"]
    [cells]               # training scenarios: the cartesian product of these lists (a sweep's axes)
    setup = ["none", "static"]

Rules (each broken one is a one-line :class:`~taichi_evac.config.ConfigError` naming the key):
searched keys are :data:`~taichi_evac.params.PER_RUN_KEYS` (``gains.k_u``, ``herd.delta``,
``human.friction`` or its flat spelling ``friction``, ...), the values that may differ between the
runs of one batch; structural keys (humans, robots, grid, setup, controller, precision, ...) are
refused (``search.humans: ...``). ``lower < upper``; a "log" scale needs ``lower > 0``; each bound
must be a valid value of the key (checked with :func:`~taichi_evac.config.scenario_from_dict`).
A key is in at most one of ``[base]`` (its default then), ``[search]`` and ``[cells]``, except that
a searched key may be given in ``[base]``: that value is the default the search starts from.

Search space. Each value is mapped to [0, 1]: ``(log10 v - log10 lower) / (log10 upper - log10
lower)`` on a "log" scale, ``(v - lower) / (upper - lower)`` on a "linear" one. CMA-ES starts at the
default values (the base's, else the scenario defaults), clipped into the bounds, with step
``sigma`` (0.3 of the range unless given); candidates outside the box are resampled by cmaes.

Objective (maximised; CMA-ES is told its negative). Per training cell, a statistic of the
evacuation rates of the candidate's ``seeds`` runs: their mean ("mean") or their q-quantile
("quantile:q", numpy's linear interpolation, e.g. 0.1 = the 10th percentile); the objective is
the mean of the statistic over the cells. Every candidate of every generation uses the same run
indices (common random numbers: the same initial crowds and obstacles), so candidates differ only
by their values. A run that saw NaN/inf counts with the evacuation rate the simulator reports for it
(its non-finite humans are not within the evacuation radius).

``DIR`` after each finished generation (each file written to a temporary name, then renamed):

* ``trials.parquet``: one row per generation × candidate × cell × seed (generation, candidate,
  cell, the cell's values, every searched value, seed index, run index, evacuation_rate,
  peak_speed, kinetic_energy, l2_final, nonfinite, the candidate's cell statistic and objective);
* ``generations.parquet``: per generation the population's objective quantiles, the best so far,
  the CMA mean the generation was drawn from and the generation's best candidate (own units),
  sigma and the wall time;
* ``state.pkl``: the generation count, the pickled :class:`cmaes.CMA` and the state of its numpy
  RandomState (cmaes leaves the RandomState out of its pickle), and the best so far.

Killed at any point (SIGKILL included), the same command resumes after the last finished
generation and yields the same trace as an uninterrupted search: rows of an unfinished generation
are dropped, and the simulations are deterministic for a given (scenario, seed, run index).
``budget`` is not part of the identity of a search: a larger budget continues a finished one. A
``DIR`` that holds another config's search (another hash of what decides the trace) is refused.

At the end, the best candidate (highest training objective over all generations, the first one on a
tie) and the defaults are simulated on ``holdout_seeds`` seeds not used in training, per cell
(``holdout.parquet``): the headline of ``report.html``. ``best.toml`` is the base plus the best
values, a scenario file for ``taichi-evac run --config best.toml`` (and a sweep's ``[base]``).
"""
from __future__ import annotations

import copy
import itertools
import json
import math
import os
import pickle
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np
import pandas as pd

from ..config import FLAT_ALIASES, SCENARIO_KEYS, ConfigError, load_toml, scenario_from_dict, scenario_to_dict
from ..params import PER_RUN_KEYS, TABLES, Scenario
from .grid import (check_axis, flatten_table, fmt_value, int_key, json_default, merge_values,
                   parse_base, parse_header, short_hash)
from .store import atomic_write_bytes, atomic_write_json, atomic_write_parquet, lock_directory

#: Top-level keys of a tune file.
TUNE_KEYS = ("name", "description", "seeds", "holdout_seeds", "budget", "population", "seed",
             "sigma", "objective", "base", "search", "cells")
#: Part of the config hash: bumped when the meaning of a stored trace changes.
TUNE_FORMAT = "taichi-evac-tune-1"
#: Held-out run indices start here (training ones are 0 .. seeds-1).
HOLDOUT_OFFSET = 10_000
DEFAULT_SIGMA = 0.3
SCALES = ("log", "linear")
CONFIDENCE = 0.95
#: Seconds to sleep after simulating a generation and before saving it (tests kill a search there).
_SLEEP_ENV = "TAICHI_EVAC_TUNE_SLEEP"


# -- configuration ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Param:
    """One searched value: ``key`` (dotted), bounds, scale, and the default the search starts at."""

    key: str
    lower: float
    upper: float
    scale: str  # "log" | "linear"
    default: float  # the base's value (may lie outside the bounds)

    @property
    def start(self) -> float:
        """The default clipped into the bounds."""
        return min(max(self.default, self.lower), self.upper)

    def to_unit(self, v: float) -> float:
        if self.scale == "log":
            lo, hi = math.log10(self.lower), math.log10(self.upper)
            return (math.log10(v) - lo) / (hi - lo)
        return (v - self.lower) / (self.upper - self.lower)

    def from_unit(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if self.scale == "log":
            lo, hi = math.log10(self.lower), math.log10(self.upper)
            return float(min(max(10.0 ** (lo + u * (hi - lo)), self.lower), self.upper))
        return float(self.lower + u * (self.upper - self.lower))


@dataclass(frozen=True)
class TuneCell:
    """One training scenario: the base plus the cell's values (``values``: ((key, value), ...))."""

    index: int
    values: tuple
    scenario_dict: dict = field(compare=False, hash=False)  # base + cell values (TOML keys)

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={fmt_value(v)}" for k, v in self.values) or "base"


@dataclass(frozen=True)
class TuneConfig:
    name: str
    description: str
    seeds: int
    holdout_seeds: int
    generations: int
    budget: Any  # as written
    population: int
    seed: int
    sigma: float
    objective: str  # "mean" | "quantile:q"
    quantile: Optional[float]
    base: dict
    params: tuple  # (Param, ...)
    cells: tuple  # (TuneCell, ...)
    source_text: Optional[str] = None
    raw: dict = field(default_factory=dict, compare=False)  # the dict as given (parse_tune's input)

    @property
    def keys(self) -> tuple:
        return tuple(p.key for p in self.params)

    @property
    def cell_keys(self) -> tuple:
        return tuple(k for k, _ in self.cells[0].values) if self.cells else ()

    @property
    def defaults(self) -> dict:
        return {p.key: p.default for p in self.params}

    def scenario_dict(self, cell: TuneCell, values: Optional[Mapping] = None) -> dict:
        """The TOML-style dict of ``cell`` with ``values`` (searched key -> value) set."""
        return merge_values(cell.scenario_dict, (values or {}).items())

    def scenario(self, cell: TuneCell, values: Optional[Mapping] = None) -> Scenario:
        return scenario_from_dict(self.scenario_dict(cell, values))

    def statistic(self, rates: np.ndarray) -> float:
        """The per-cell statistic of a candidate's evacuation rates over seeds."""
        rates = np.asarray(rates, float)
        if self.quantile is None:
            return float(rates.mean())
        return float(np.quantile(rates, self.quantile))

    def hashed(self) -> dict:
        """What decides the trace (not the name, description, budget or holdout seeds)."""
        return {
            "format": TUNE_FORMAT,
            "seeds": self.seeds, "seed": self.seed, "population": self.population,
            "sigma": self.sigma, "objective": self.objective,
            "params": [[p.key, p.lower, p.upper, p.scale, p.default] for p in self.params],
            "cells": [{"values": [[k, v] for k, v in c.values],
                       "scenario": scenario_to_dict(scenario_from_dict(c.scenario_dict))}
                      for c in self.cells],
        }

    @property
    def config_hash(self) -> str:
        return short_hash(self.hashed())

    def resolved(self) -> dict:
        return {
            "name": self.name, "description": self.description, "seeds": self.seeds,
            "holdout_seeds": self.holdout_seeds, "generations": self.generations,
            "budget": self.budget, "population": self.population, "seed": self.seed,
            "sigma": self.sigma, "objective": self.objective, "base": self.base,
            "search": {p.key: [p.lower, p.upper, p.scale] for p in self.params},
            "defaults": self.defaults,
            "cells": [{"index": c.index, "label": c.label, "values": dict(c.values)}
                      for c in self.cells],
            "config_hash": self.config_hash,
        }


def _canonical_key(key: str) -> str:
    """``friction`` -> ``human.friction`` (the flat aliases); other keys unchanged."""
    if key in FLAT_ALIASES:
        t, f = FLAT_ALIASES[key]
        return f"{t}.{f}"
    return key


def _is_scenario_key(key: str) -> bool:
    if "." in key:
        t, f = key.split(".", 1)
        return t in TABLES and f in {x.name for x in fields(TABLES[t])}
    return key in SCENARIO_KEYS and key not in TABLES


def _resolved_value(s: Scenario, key: str) -> Any:
    if "." in key:
        t, f = key.split(".", 1)
        return getattr(getattr(s, t), f)
    v = scenario_to_dict(s).get(key)
    return getattr(s, key) if v is None else v


def _parse_objective(v: Any) -> tuple:
    if not isinstance(v, str):
        raise ConfigError(f"objective: expected \"mean\" or \"quantile:q\", got {v!r}")
    if v == "mean":
        return "mean", None
    if v.startswith("quantile:"):
        try:
            q = float(v.split(":", 1)[1])
        except ValueError:
            q = float("nan")
        if not (0.0 <= q <= 1.0):
            raise ConfigError(f"objective: the quantile must be a number in [0, 1], got {v!r}")
        return f"quantile:{q:g}", q
    raise ConfigError(f"objective: expected \"mean\" or \"quantile:q\" (e.g. \"quantile:0.1\"), got {v!r}")


def _parse_budget(v: Any, population: int) -> int:
    if isinstance(v, Mapping):
        if len(v) != 1 or next(iter(v)) not in ("generations", "candidates"):
            raise ConfigError(f"budget: expected {{generations = G}} or {{candidates = C}}, got {v!r}")
        (k, n), = v.items()
        n = int_key({f"budget.{k}": n}, f"budget.{k}", None, 1)
        return n if k == "generations" else -(-n // population)
    return int_key({"budget": v}, "budget", None, 1)


def _parse_search(search: Any, base: dict, base_scenario: Scenario) -> tuple:
    entries = flatten_table(search, "search", tables=TABLES)
    if not entries:
        raise ConfigError("search: give at least one value to search (key = [lower, upper, \"log\"])")
    params, seen = [], set()
    per_run = set(PER_RUN_KEYS)
    for raw_key, spec in entries:
        where = f"search.{raw_key}"
        key = _canonical_key(raw_key)
        if not _is_scenario_key(key):
            raise ConfigError(f"{where}: unknown key; searchable keys: {', '.join(PER_RUN_KEYS)}")
        if key not in per_run:
            raise ConfigError(f"{where}: not a per-run value (it defines the batch), cannot be "
                              f"searched; searchable keys: {', '.join(PER_RUN_KEYS)}")
        if key in seen:
            raise ConfigError(f"{where}: given twice")
        seen.add(key)
        if (not isinstance(spec, list) or len(spec) not in (2, 3)
                or not all(isinstance(b, (int, float)) and not isinstance(b, bool) for b in spec[:2])):
            raise ConfigError(f"{where}: expected [lower, upper, \"log\" | \"linear\"], got {spec!r}")
        lower, upper = float(spec[0]), float(spec[1])
        scale = spec[2] if len(spec) == 3 else "linear"
        if scale not in SCALES:
            raise ConfigError(f"{where}: unknown scale {scale!r}; allowed: log, linear")
        if not (math.isfinite(lower) and math.isfinite(upper)):
            raise ConfigError(f"{where}: bounds must be finite numbers, got {spec!r}")
        if not lower < upper:
            raise ConfigError(f"{where}: lower bound {spec[0]!r} must be < upper bound {spec[1]!r}")
        if scale == "log" and lower <= 0:
            raise ConfigError(f"{where}: a log scale needs bounds > 0, got lower bound {spec[0]!r}")
        default = _resolved_value(base_scenario, key)
        if isinstance(default, bool) or not isinstance(default, float):
            raise ConfigError(f"{where}: not a real-valued key (default {default!r}), cannot be searched")
        for name, b in (("lower", lower), ("upper", upper)):
            try:
                scenario_from_dict(merge_values(base, [(key, b)]))
            except ConfigError as e:
                raise ConfigError(f"{where}: {name} bound {b!r} is not a valid value: {e}") from None
        params.append(Param(key=key, lower=lower, upper=upper, scale=scale, default=float(default)))
    return tuple(params)


def _parse_cells(cells: Any, base: dict, searched: set) -> tuple:
    axes = flatten_table(cells if cells is not None else {}, "cells", tables=TABLES)
    keys = []
    for raw_key, values in axes:
        where = f"cells.{raw_key}"
        key = _canonical_key(raw_key)
        if key == "geometry.moving":
            raise ConfigError(f"{where}: the moving obstacles are not a cell key; give them in "
                              "[base.geometry] ([[base.geometry.moving]] tables)")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}: expected a non-empty list of values, got {values!r}")
        if key in searched:
            raise ConfigError(f"{where}: also searched in [search]; give it in one place")
        if key in keys:
            raise ConfigError(f"{where}: given twice")
        keys.append(key)
        check_axis(base, key, values, where, lambda s, k, _: _resolved_value(s, k))
    out = []
    for i, combo in enumerate(itertools.product(*[v for _, v in axes]) if axes else [()]):
        assignment = list(zip(keys, combo))
        d = merge_values(base, assignment)
        try:
            s = scenario_from_dict(d)
        except ConfigError as e:
            label = ", ".join(f"{k}={fmt_value(v)}" for k, v in assignment)
            raise ConfigError(f"cells ({label}): {e}") from None
        values = tuple((k, _jsonable(_resolved_value(s, k))) for k in keys)
        out.append(TuneCell(index=i, values=values, scenario_dict=d))
    return tuple(out)


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    return v


def parse_tune(d: Mapping[str, Any], source_text: Optional[str] = None) -> TuneConfig:
    """Validate a tune dict (a parsed TOML file)."""
    from cmaes import CMA

    name, description = parse_header(d, TUNE_KEYS, "tune", "a search")
    seeds = int_key(d, "seeds", None, 1, HOLDOUT_OFFSET, required=True)
    holdout = int_key(d, "holdout_seeds", None, 2, required=True)
    seed = int_key(d, "seed", 0, 0)
    sigma = d.get("sigma", DEFAULT_SIGMA)
    if isinstance(sigma, bool) or not isinstance(sigma, (int, float)) or not (0 < sigma <= 1):
        raise ConfigError(f"sigma: expected a number in (0, 1] (a fraction of each range), got {sigma!r}")
    objective, q = _parse_objective(d.get("objective", "mean"))

    base, base_scenario = parse_base(d)
    if "search" not in d:
        raise ConfigError("search: required: the values to search, key = [lower, upper, \"log\"]")
    params = _parse_search(d["search"], base, base_scenario)
    cells = _parse_cells(d.get("cells"), base, {p.key for p in params})

    dim = len(params)
    if "population" in d:
        population = int_key(d, "population", None, 2, required=True)
    else:
        population = CMA(mean=np.full(dim, 0.5), sigma=0.3).population_size
    if "budget" not in d:
        raise ConfigError("budget: required: generations (an integer), {generations = G} or "
                          "{candidates = C}")
    generations = _parse_budget(d["budget"], population)
    return TuneConfig(
        name=name.strip(), description=description, seeds=seeds, holdout_seeds=holdout,
        generations=generations, budget=copy.deepcopy(d["budget"]), population=population,
        seed=seed, sigma=float(sigma), objective=objective, quantile=q, base=base,
        params=params, cells=cells, source_text=source_text, raw=copy.deepcopy(dict(d)))


def load_tune(config) -> TuneConfig:
    """A tune config from a TOML path, a dict, or a :class:`TuneConfig`."""
    if isinstance(config, TuneConfig):
        return config
    if isinstance(config, Mapping):
        return parse_tune(config)
    p = Path(config)
    return parse_tune(load_toml(p), source_text=p.read_text(encoding="utf-8"))


# -- TOML output ------------------------------------------------------------------------------------
def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) and k.isascii() else json.dumps(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):  # an inline table (a [[geometry.moving]] table in a list)
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (np.floating, np.integer)):
        return _toml_value(v.item())
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(d: Mapping, header: str = "") -> str:
    """Flat keys first, then one ``[table]`` per nested table (the scenario files' layout)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    if lines:
        lines.append("")
    tables = [(k, v) for k, v in d.items() if isinstance(v, Mapping)]
    for k, v in d.items():
        if not isinstance(v, Mapping):
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in tables:
        lines.append("")
        lines.append(f"[{_toml_key(k)}]")
        for sk, sv in v.items():
            lines.append(f"{_toml_key(sk)} = {_toml_value(sv)}")
    return "\n".join(lines) + "\n"


# -- files -----------------------------------------------------------------------------------------
def _write_json(path: Path, obj) -> None:
    atomic_write_json(path, obj, default=json_default)  # NumPy scalars as numbers, never as text


class TuneDir:
    """The result directory of one search (locked while it runs)."""

    META, STATE, TRIALS, GENS = "tune.json", "state.pkl", "trials.parquet", "generations.parquet"
    HOLDOUT, HOLDOUT_META, BEST, REPORT = "holdout.parquet", "holdout.json", "best.toml", "report.html"

    def __init__(self, root: Path):
        self.root = Path(root)
        self._lock = None

    @classmethod
    def open(cls, root, cfg: TuneConfig) -> "TuneDir":
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise ConfigError(f"--out {root}: exists and is not a directory")
        try:
            root.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OSError(f"--out {root}: cannot create it ({e.strerror or e})") from None
        meta_path = root / cls.META
        if meta_path.is_file():
            try:
                meta = json.loads(meta_path.read_text())
            except (OSError, ValueError):
                raise ConfigError(f"--out {root}: {cls.META} is unreadable; use another directory") from None
            if meta.get("format") != TUNE_FORMAT or meta.get("config_hash") != cfg.config_hash:
                raise ConfigError(
                    f"--out {root}: holds the search of another config ({meta.get('name')!r}, hash "
                    f"{meta.get('config_hash')}; this config's hash is {cfg.config_hash}); use "
                    "another directory")
        elif any(p.name != ".lock" for p in root.iterdir()):
            raise ConfigError(f"--out {root}: not empty and not a tune directory; use another directory")
        d = cls(root)
        d._lock = lock_directory(root, f"--out {root}: another taichi-evac tune is running there")
        first = meta_path.is_file() and json.loads(meta_path.read_text())
        meta = {"format": TUNE_FORMAT, "name": cfg.name, "config_hash": cfg.config_hash,
                "config": cfg.resolved(), "hashed": cfg.hashed(), "raw": cfg.raw,
                "source_text": cfg.source_text, "created": (first or {}).get("created", time.time()),
                "updated": time.time()}
        _write_json(meta_path, meta)
        return d

    def close(self) -> None:
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None

    def path(self, name: str) -> Path:
        return self.root / name

    def read_state(self) -> Optional[dict]:
        p = self.path(self.STATE)
        if not p.is_file():
            return None
        with open(p, "rb") as fh:
            return pickle.load(fh)

    def read_table(self, name: str, generations: int) -> Optional[pd.DataFrame]:
        """The rows of the first ``generations`` generations (later ones are an unfinished save)."""
        p = self.path(name)
        if not p.is_file():
            return None
        df = pd.read_parquet(p)
        return df[df["generation"] < generations].reset_index(drop=True)


# -- the search -------------------------------------------------------------------------------------
#: evaluate(scenarios, seed, run_indices) -> dict of (B,) arrays: evacuation_rate, peak_speed,
#: kinetic_energy, l2_final, nonfinite (the default runs simulate_runs).
Evaluate = Callable[[Sequence[Scenario], int, Sequence[int]], Mapping[str, np.ndarray]]
METRICS = ("evacuation_rate", "peak_speed", "kinetic_energy", "l2_final", "nonfinite")


def simulate_batch(scenarios: Sequence[Scenario], seed: int, run_indices: Sequence[int]) -> dict:
    """One batch of :func:`simulate_runs`; the trial metrics as arrays."""
    from ..simulation import simulate_runs

    res = simulate_runs(list(scenarios), seed=seed, run_indices=list(run_indices))
    return {"evacuation_rate": res.evacuation_rate, "peak_speed": res.peak_speed,
            "kinetic_energy": res.kinetic_energy, "l2_final": res.l2_error[:, -1],
            "nonfinite": res.nonfinite}


@dataclass
class TuneOutcome:
    out_dir: Path
    config: TuneConfig
    generations_done: int
    generations_computed: int
    best: dict  # {"generation", "candidate", "objective", "values"}
    holdout: Optional[dict]  # holdout_summary(...)
    best_toml: Optional[Path]
    report_path: Optional[Path]
    wall_seconds: float  # this session
    search_seconds: float  # every session's generations together


def _new_cma(cfg: TuneConfig):
    from cmaes import CMA

    mean = np.array([p.to_unit(p.start) for p in cfg.params], float)
    bounds = np.tile([0.0, 1.0], (len(cfg.params), 1))
    return CMA(mean=mean, sigma=cfg.sigma, bounds=bounds, seed=cfg.seed,
               population_size=cfg.population)


def _save_cma(cma) -> dict:
    # cmaes's pickle leaves out its numpy RandomState (a fresh, unseeded one comes back): keep it
    rng = getattr(cma, "_rng", None)
    return {"cma": pickle.dumps(cma), "rng_state": None if rng is None else rng.get_state()}


def _load_cma(state: dict):
    cma = pickle.loads(state["cma"])
    if state.get("rng_state") is not None:
        cma._rng.set_state(state["rng_state"])
    return cma


def _evaluate_generation(cfg: TuneConfig, values: list, evaluate: Evaluate) -> tuple:
    """Rows of every candidate × cell × seed, and each candidate's (per-cell stats, objective)."""
    lam, S = len(values), cfg.seeds
    stats = np.zeros((lam, len(cfg.cells)))
    per_cell = []
    for j, cell in enumerate(cfg.cells):
        scenarios = [cfg.scenario(cell, v) for v in values for _ in range(S)]
        idx = [k for _ in values for k in range(S)]
        m = evaluate(scenarios, cfg.seed, idx)
        m = {k: np.asarray(m[k]) for k in METRICS}
        rates = m["evacuation_rate"].reshape(lam, S)
        stats[:, j] = [cfg.statistic(r) for r in rates]
        per_cell.append(m)
    objective = stats.mean(axis=1)
    return per_cell, stats, objective


def _trial_rows(cfg: TuneConfig, gen: int, values: list, per_cell: list, stats, objective) -> pd.DataFrame:
    S = cfg.seeds
    cols: dict = {k: [] for k in ("generation", "candidate", "cell", "cell_label")}
    for k in cfg.cell_keys:
        cols[k] = []
    for p in cfg.params:
        cols[p.key] = []
    for k in ("seed", "run_index", *METRICS, "cell_objective", "objective"):
        cols[k] = []
    for j, cell in enumerate(cfg.cells):
        m = per_cell[j]
        for c, v in enumerate(values):
            for s in range(S):
                b = c * S + s
                cols["generation"].append(gen)
                cols["candidate"].append(c)
                cols["cell"].append(cell.index)
                cols["cell_label"].append(cell.label)
                for k, cv in cell.values:
                    cols[k].append(cv)
                for p in cfg.params:
                    cols[p.key].append(v[p.key])
                cols["seed"].append(s)
                cols["run_index"].append(s)
                for k in METRICS:
                    cols[k].append(m[k][b].item())
                cols["cell_objective"].append(float(stats[c, j]))
                cols["objective"].append(float(objective[c]))
    df = pd.DataFrame(cols)
    df["nonfinite"] = df["nonfinite"].astype(bool)
    return df


def _generation_row(cfg: TuneConfig, gen: int, mean_unit, sigma: float, values: list, objective,
                    best: dict, seconds: float) -> dict:
    q = np.quantile(objective, [0.0, 0.25, 0.5, 0.75, 1.0])
    c = int(np.argmax(objective))
    row = {"generation": gen, "seconds": seconds, "sigma": sigma,
           "best_so_far": best["objective"], "best_of_generation": float(objective[c]),
           "best_candidate": c, "q0": q[0], "q25": q[1], "q50": q[2], "q75": q[3], "q100": q[4],
           "mean_objective": float(np.mean(objective))}
    for p, u in zip(cfg.params, mean_unit):
        row[f"mean:{p.key}"] = p.from_unit(u)
    for p in cfg.params:
        row[f"best:{p.key}"] = values[c][p.key]
        row[f"best_so_far:{p.key}"] = best["values"][p.key]
    return row


def run_search(cfg: TuneConfig, tdir: TuneDir, progress: bool = True,
               evaluate: Optional[Evaluate] = None) -> dict:
    """Run (or resume) the generations; return the final state dict."""
    evaluate = evaluate or simulate_batch
    state = tdir.read_state()
    if state is not None and state.get("config_hash") != cfg.config_hash:
        raise ConfigError(f"--out {tdir.root}: {TuneDir.STATE} belongs to another config; use "
                          "another directory")
    if state is None:
        cma = _new_cma(cfg)
        state = {"format": TUNE_FORMAT, "config_hash": cfg.config_hash, "generation": 0,
                 "best": None, "search_seconds": 0.0, **_save_cma(cma)}
    else:
        cma = _load_cma(state)
    done0 = state["generation"]
    trials = tdir.read_table(TuneDir.TRIALS, done0)
    gens = tdir.read_table(TuneDir.GENS, done0)
    trials_parts = [] if trials is None else [trials]
    gen_rows = [] if gens is None else gens.to_dict("records")
    sleep = float(os.environ.get(_SLEEP_ENV, "0") or 0)

    from tqdm import tqdm

    bar = tqdm(total=max(cfg.generations, done0), initial=done0, desc=f"tune {cfg.name}",
               unit="gen", disable=not progress, dynamic_ncols=True, file=sys.stderr)
    if state["best"] is not None:
        bar.set_postfix_str(f"best {state['best']['objective']:.4f}")
    try:
        for gen in range(done0, cfg.generations):
            t0 = time.perf_counter()
            mean_unit = np.array(cma.mean, float)
            xs = [cma.ask() for _ in range(cfg.population)]
            values = [{p.key: p.from_unit(u) for p, u in zip(cfg.params, x)} for x in xs]
            per_cell, stats, objective = _evaluate_generation(cfg, values, evaluate)
            sigma = float(getattr(cma, "_sigma", float("nan")))  # cmaes has no public sigma
            cma.tell([(x, -float(o)) for x, o in zip(xs, objective)])
            c = int(np.argmax(objective))
            best = state["best"]
            if best is None or objective[c] > best["objective"]:
                best = {"generation": gen, "candidate": c, "objective": float(objective[c]),
                        "cell_objectives": [float(x) for x in stats[c]], "values": dict(values[c])}
            trials_parts.append(_trial_rows(cfg, gen, values, per_cell, stats, objective))
            if sleep > 0:
                time.sleep(sleep)
            seconds = time.perf_counter() - t0
            gen_rows.append(_generation_row(cfg, gen, mean_unit, sigma, values, objective, best,
                                            seconds))
            # the trace first, the state last: a save cut short leaves rows that resume drops
            all_trials = pd.concat(trials_parts, ignore_index=True)
            trials_parts = [all_trials]
            atomic_write_parquet(tdir.path(TuneDir.TRIALS), all_trials)
            atomic_write_parquet(tdir.path(TuneDir.GENS), pd.DataFrame(gen_rows))
            state = {**state, "generation": gen + 1, "best": best,
                     "search_seconds": state["search_seconds"] + seconds,
                     "mean": [p.from_unit(u) for p, u in zip(cfg.params, cma.mean)],
                     **_save_cma(cma)}
            atomic_write_bytes(tdir.path(TuneDir.STATE), pickle.dumps(state))
            bar.update(1)
            bar.set_postfix_str(f"gen {gen + 1}, best {best['objective']:.4f}")
    finally:
        bar.close()
    state["computed_now"] = state["generation"] - done0
    return state


# -- held-out comparison -----------------------------------------------------------------------------
def holdout_indices(cfg: TuneConfig) -> list:
    return [HOLDOUT_OFFSET + k for k in range(cfg.holdout_seeds)]


def run_holdout(cfg: TuneConfig, tdir: TuneDir, best: dict, evaluate: Optional[Evaluate] = None,
                progress: bool = False) -> pd.DataFrame:
    """The best candidate and the defaults on the held-out seeds, per training cell, with the same
    run indices for both (``arm`` "best", "default"); plus the defaults on the training seeds (arm
    "default-training", the reference line of the trace). One batch per cell; cached in DIR."""
    evaluate = evaluate or simulate_batch
    key = short_hash({"config": cfg.config_hash, "best": best["values"],
                      "holdout": holdout_indices(cfg)})
    meta_p, df_p = tdir.path(TuneDir.HOLDOUT_META), tdir.path(TuneDir.HOLDOUT)
    if meta_p.is_file() and df_p.is_file():
        try:
            if json.loads(meta_p.read_text()).get("key") == key:
                return pd.read_parquet(df_p)
        except ValueError:
            pass
    from tqdm import tqdm

    t0 = time.perf_counter()
    hold, train = holdout_indices(cfg), list(range(cfg.seeds))
    arms = (("default", None, hold), ("best", best["values"], hold),
            ("default-training", None, train))
    parts = []
    for cell in tqdm(cfg.cells, desc="held-out", unit="cell", disable=not progress,
                     file=sys.stderr, dynamic_ncols=True):
        scenarios = [cfg.scenario(cell, v) for _, v, idx in arms for _ in idx]
        m = evaluate(scenarios, cfg.seed, [k for _, _, idx in arms for k in idx])
        start = 0
        for name, v, idx in arms:
            n = len(idx)
            sl = slice(start, start + n)
            start += n
            d = {"cell": cell.index, "cell_label": cell.label}
            d.update({k: cv for k, cv in cell.values})
            d["arm"] = name
            d.update({p.key: (v or cfg.defaults)[p.key] for p in cfg.params})
            parts.append(pd.DataFrame({**{k: [val] * n for k, val in d.items()},
                                       "seed": list(range(n)), "run_index": idx,
                                       **{k: np.asarray(m[k])[sl] for k in METRICS}}))
    df = pd.concat(parts, ignore_index=True)
    df["nonfinite"] = df["nonfinite"].astype(bool)
    atomic_write_parquet(df_p, df)
    _write_json(meta_p, {"key": key, "seconds": time.perf_counter() - t0, "best": best,
                         "run_indices": hold})
    return df


def default_training_objective(cfg: TuneConfig, df: pd.DataFrame) -> float:
    """The defaults' objective on the training seeds (arm "default-training" of the holdout table)."""
    sub = df[df["arm"] == "default-training"]
    return float(np.mean([cfg.statistic(sub[sub["cell"] == c.index]["evacuation_rate"])
                          for c in cfg.cells]))


def t_interval(x, level: float = CONFIDENCE, clip: Optional[tuple] = None) -> tuple:
    """(mean, low, high): Student t interval of the mean of ``x`` (``clip``: limits of the
    quantity, e.g. (0, 1) for a rate, that the interval is cut to)."""
    from scipy import stats

    x = np.asarray(x, float)
    m = float(x.mean())
    if len(x) < 2:
        return m, float("nan"), float("nan")
    se = float(x.std(ddof=1)) / math.sqrt(len(x))
    h = float(stats.t.ppf(0.5 + level / 2, len(x) - 1)) * se
    lo, hi = m - h, m + h
    if clip is not None:
        lo, hi = max(lo, clip[0]), min(hi, clip[1])
    return m, lo, hi


def holdout_summary(cfg: TuneConfig, df: pd.DataFrame) -> dict:
    """Per cell: mean evacuation rate of the defaults and the best with 95% t intervals over the
    held-out seeds, the paired difference (same run indices) with its t interval, and the
    objective's statistic; ``overall``: the same averaged over cells (the difference per seed
    averaged over cells, then a t interval over seeds)."""
    rows, diffs, stat = [], [], {"default": [], "best": []}
    for cell in cfg.cells:
        sub = df[df["cell"] == cell.index]
        a = sub[sub["arm"] == "default"].sort_values("seed")["evacuation_rate"].to_numpy(float)
        b = sub[sub["arm"] == "best"].sort_values("seed")["evacuation_rate"].to_numpy(float)
        d = b - a
        diffs.append(d)
        sd, sb = cfg.statistic(a), cfg.statistic(b)
        stat["default"].append(sd)
        stat["best"].append(sb)
        rows.append({"cell": cell.index, "label": cell.label,
                     "default": t_interval(a, clip=(0, 1)), "best": t_interval(b, clip=(0, 1)),
                     "difference": t_interval(d, clip=(-1, 1)),
                     "stat_default": sd, "stat_best": sb,
                     "better_seeds": int((d > 0).sum()), "worse_seeds": int((d < 0).sum()),
                     "seeds": len(d)})
    per_seed = np.mean(diffs, axis=0)
    a_all = np.mean([df[(df["cell"] == c.index) & (df["arm"] == "default")].sort_values("seed")
                     ["evacuation_rate"].to_numpy(float) for c in cfg.cells], axis=0)
    b_all = np.mean([df[(df["cell"] == c.index) & (df["arm"] == "best")].sort_values("seed")
                     ["evacuation_rate"].to_numpy(float) for c in cfg.cells], axis=0)
    return {
        "cells": rows,
        "overall": {"default": t_interval(a_all, clip=(0, 1)), "best": t_interval(b_all, clip=(0, 1)),
                    "difference": t_interval(per_seed, clip=(-1, 1)),
                    "objective_default": float(np.mean(stat["default"])),
                    "objective_best": float(np.mean(stat["best"])),
                    "objective_default_training": default_training_objective(cfg, df)},
        "seeds": cfg.holdout_seeds, "run_indices": [HOLDOUT_OFFSET, HOLDOUT_OFFSET + cfg.holdout_seeds - 1],
        "level": CONFIDENCE,
        "interval": "Student t interval of the mean over the held-out seeds (cut to the range of "
                    "the quantity); the difference is paired: best minus defaults on the same run "
                    "index (the same initial crowd)",
        "objective": cfg.objective,
    }


# -- best.toml ----------------------------------------------------------------------------------------
def best_scenario_dict(cfg: TuneConfig, best: dict) -> dict:
    """The base plus the best values (the keys as the base writes them, searched ones nested)."""
    return merge_values(cfg.base, [(p.key, best["values"][p.key]) for p in cfg.params])


def write_best(cfg: TuneConfig, tdir: TuneDir, best: dict, summary: Optional[dict]) -> Path:
    d = best_scenario_dict(cfg, best)
    scenario_from_dict(d)  # it must be a valid scenario as written
    header = [
        f"best.toml: written by `taichi-evac tune` (search {cfg.name!r}, config hash {cfg.config_hash})",
        "The search's [base] plus the best candidate's values; run it with",
        "  taichi-evac run --config best.toml",
        f"Best training objective ({cfg.objective} evacuation rate over {cfg.seeds} training seeds, "
        f"averaged over {len(cfg.cells)} cell(s)): {best['objective']:.4f}",
        f"(generation {best['generation']}, candidate {best['candidate']}).",
        "Training cells: " + "; ".join(c.label for c in cfg.cells),
        "Defaults: " + ", ".join(f"{p.key} = {p.default:g}" for p in cfg.params),
    ]
    if summary is not None:
        o = summary["overall"]
        header.append(f"Held out ({cfg.holdout_seeds} seeds): mean evacuation rate "
                      f"{o['default'][0]:.4f} (defaults) -> {o['best'][0]:.4f} (best)")
    path = tdir.path(TuneDir.BEST)
    atomic_write_bytes(path, to_toml(d, "\n".join(header)).encode("utf-8"))
    return path


# -- driver ---------------------------------------------------------------------------------------------
def _record_session(cfg: TuneConfig, tdir: TuneDir, started: float, computed: int) -> None:
    """Append this session's machine record to DIR/sessions.json (the report's provenance)."""
    from .. import runtime
    from ..bench import machine_record

    p = tdir.path("sessions.json")
    try:
        sessions = json.loads(p.read_text()) if p.is_file() else []
    except ValueError:
        sessions = []
    rt = runtime.describe()
    arch = rt["arch"] or (cfg.cells[0].scenario_dict.get("arch", "cpu") if cfg.cells else "cpu")
    rec = machine_record(arch, rt["threads"])
    rec.update({"started": started, "finished": time.time(), "generations_computed": computed,
                "precision": rt["precision"]})
    sessions.append(rec)
    _write_json(p, sessions)


def run_tune(config, out_dir, progress: bool = True,
             render: Optional[Callable[[Path], Path]] = None,
             evaluate: Optional[Evaluate] = None) -> TuneOutcome:
    """Run or resume the search of ``config`` in ``out_dir``, then the held-out comparison, then
    ``best.toml``; then ``render(out_dir)`` when given (the CLI passes
    :func:`taichi_evac.report.tune.render_tune_report`, which writes ``report.html``)."""
    t0 = time.perf_counter()
    started = time.time()
    cfg = load_tune(config)
    tdir = TuneDir.open(out_dir, cfg)
    try:
        state = run_search(cfg, tdir, progress=progress, evaluate=evaluate)
        _record_session(cfg, tdir, started, state["computed_now"])
        best = state["best"]
        df = run_holdout(cfg, tdir, best, evaluate=evaluate, progress=progress)
        summary = holdout_summary(cfg, df)
        best_path = write_best(cfg, tdir, best, summary)
        report_path = render(tdir.root) if render is not None else None
    finally:
        tdir.close()
    return TuneOutcome(out_dir=tdir.root, config=cfg, generations_done=state["generation"],
                       generations_computed=state["computed_now"], best=best, holdout=summary,
                       best_toml=best_path, report_path=report_path,
                       wall_seconds=time.perf_counter() - t0,
                       search_seconds=state["search_seconds"])


def format_outcome(out: TuneOutcome) -> str:
    """What ``taichi-evac tune`` prints at the end."""
    cfg, best, h = out.config, out.best, out.holdout
    lines = [
        f"{cfg.name}: {out.generations_done} generation(s) × {cfg.population} candidates × "
        f"{len(cfg.cells)} cell(s) × {cfg.seeds} seeds in {out.out_dir} ({out.generations_computed} "
        f"computed now, {out.wall_seconds:.1f} s); best training objective {best['objective']:.4f} "
        f"({cfg.objective}; generation {best['generation']}, candidate {best['candidate']})",
        "best values: " + ", ".join(f"{p.key} = {best['values'][p.key]:.4g} (default {p.default:g})"
                                    for p in cfg.params),
    ]
    if h is not None:
        lo, hi = h["run_indices"]
        lines.append(f"held out ({h['seeds']} seeds, run indices {lo}..{hi}, not used in training): "
                     f"mean evacuation rate, {100 * h['level']:.0f}% t interval")
        for r in h["cells"] + [{"label": "all cells", **h["overall"]}]:
            (dm, dl, dh), (bm, bl, bh), (xm, xl, xh) = r["default"], r["best"], r["difference"]
            lines.append(f"  {r['label']}: defaults {dm:.3f} [{dl:.3f}, {dh:.3f}] -> best {bm:.3f} "
                         f"[{bl:.3f}, {bh:.3f}]; difference {xm:+.3f} [{xl:+.3f}, {xh:+.3f}]")
        if cfg.quantile is not None:
            o = h["overall"]
            lines.append(f"  objective ({cfg.objective}, averaged over cells): defaults "
                         f"{o['objective_default']:.3f} -> best {o['objective_best']:.3f}")
    lines.append(f"best: {out.best_toml}")
    if out.report_path is not None:
        lines.append(f"report: {out.report_path}")
    return "\n".join(lines)


__all__ = ["Param", "TuneCell", "TuneConfig", "TuneDir", "TuneOutcome", "parse_tune", "load_tune",
           "run_tune", "run_search", "run_holdout", "holdout_summary", "t_interval", "to_toml",
           "merge_values", "best_scenario_dict", "format_outcome", "TUNE_KEYS", "HOLDOUT_OFFSET"]
