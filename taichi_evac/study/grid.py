"""Sweep configuration: a TOML file -> validated cells crossed with seeds.

A sweep file has a ``name``, the number of ``seeds`` per cell, an optional base ``seed``, a ``[base]``
table of scenario values and an ``[axes]`` table of lists; the keys are those of ``taichi-evac run``
(:data:`taichi_evac.config.SCENARIO_KEYS`, nested tables spelt ``gains.k_eta``)::

    name = "tiny"
    seeds = 4
    [base]
    controller = "paper"
    [axes]
    humans = [50, 100]
    robots = [4, 8]
    setup = ["none", "static"]

Every combination of the axes is a :class:`Cell`: the cartesian product in the order the axes are
written, the last axis varying fastest (like nested ``for`` loops). Each cell runs ``seeds`` runs;
run ``k`` of every cell is run index ``k`` of ``simulate(scenario, seed=seed)``, so cells share their
random draws (common random numbers: seed ``k`` has the same obstacle layout in "static" and
"dynamic", the same initial crowd for every robot count).

A plan goes in ``[base.geometry]`` (the ``[geometry]`` table of a scenario file:
``file = "plans/building.wkt"``, relative to the sweep file, or ``walkable = "POLYGON (...)"``); its
keys can be axes too (``[axes.geometry]``, ``wall_force = [false, true]``), all but ``moving``:
the moving obstacles (``[[base.geometry.moving]]`` tables) go in [base] only.

``exclude`` drops the combinations that match every key of one of its tables, e.g.
``exclude = [{setup = "none", contact = "stable"}]`` (the contact mode matters only with obstacles).

An axis may also list *variants*: named sets of scenario values that change together (a plan with
its grid, evacuation radius and safe locations). The axis's key is a name of the sweep's own (not
a scenario key), its values name the tables of ``[variants.<key>]``, each a table of scenario
values like ``[base]`` (an empty one is ``[base]`` as it is)::

    [axes]
    plan = ["room", "building"]
    [variants.plan.room]
    [variants.plan.building]
    grid = 40
    safe_locations = [[1.5, 7.0], [38.5, 7.0]]
    [variants.plan.building.geometry]
    file = "plans/building.wkt"

A cell's value of such an axis is the variant's name; a key a variant sets may not be in
``[base]`` or another axis. The report reads an axis named ``plan`` (:data:`PLAN_AXIS`) as the
plans of the study: one route graph per plan.

Validation is strict and happens before anything runs: unknown keys, empty or non-list axes, repeated
axis values and every value the simulator rejects raise :class:`ConfigError` with one line; scenario
values are checked by :func:`taichi_evac.config.scenario_from_dict` (the same checks as ``run``).
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from ..config import NESTED_TABLES, ConfigError, load_toml, scenario_from_dict, scenario_to_dict
from ..params import FLAT_ALIASES, Scenario

#: Top-level keys of a sweep file.
SWEEP_KEYS = ("name", "description", "seeds", "seed", "chunk", "snapshots", "base", "axes",
              "exclude", "variants")
#: The variants' axis that the report reads as the study's plans (a route graph each).
PLAN_AXIS = "plan"
#: Bumped when the meaning of a stored result changes; part of the config hash.
STORE_FORMAT = "taichi-evac-study-1"
#: Snapshot instants when the file gives none: five, evenly spread over [0, T] (0, 20, ..., 80 at T=80).
DEFAULT_SNAPSHOT_COUNT = 5


def canonical_json(obj: Any) -> str:
    """Deterministic JSON (sorted keys, no spaces): the text that is hashed."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=json_default)


def json_default(o: Any):
    """``json.dumps``'s ``default`` for the study's files: tuples as lists, NumPy scalars as numbers."""
    if isinstance(o, tuple):
        return list(o)
    if hasattr(o, "item"):  # numpy scalars
        return o.item()
    raise TypeError(f"not JSON-serialisable: {o!r}")


def short_hash(obj: Any, n: int = 16) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:n]


@dataclass(frozen=True)
class Cell:
    """One combination of axis values: a scenario that runs ``seeds`` times.

    ``values`` holds the axis values in axis order, as resolved by the validator (``humans`` an int,
    ``friction`` a float, ...); ``scenario`` is the full resolved :class:`Scenario`.
    """

    index: int
    cell_id: str
    values: tuple  # ((axis key, value), ...)
    scenario: Scenario
    scenario_hash: str
    snapshot_times: tuple  # instants (in [0, T]) of the representative run's snapshots

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={fmt_value(v)}" for k, v in self.values) or "base"

    def value(self, key: str) -> Any:
        return dict(self.values)[key]


def fmt_value(v: Any) -> str:
    """A value in a cell's label: floats shortest (``0.1``), lists as JSON, a file's resolved
    path (``geometry.file``) by its name."""
    if isinstance(v, str) and os.path.isabs(v):
        return Path(v).name
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return json.dumps(v, default=json_default)
    return str(v)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: its cells, seeds and the hash of everything that decides its results."""

    name: str
    description: str
    seeds: int
    seed: int
    chunk: int | None
    snapshots: tuple | None  # as given in the file (None: the default instants per cell)
    base: dict
    axes: tuple  # ((key, (value, ...)), ...) in file order
    cells: tuple  # (Cell, ...)
    source_text: str | None = None  # the TOML text, when read from a file
    variants: dict | None = None  # {axis key: {name: scenario values}}: [variants] as given

    @property
    def axis_keys(self) -> tuple:
        return tuple(k for k, _ in self.axes)

    @property
    def n_runs(self) -> int:
        return len(self.cells) * self.seeds

    def runs(self) -> Iterator[tuple]:
        """Every (cell, seed index) of the sweep, cell-major."""
        for cell in self.cells:
            for s in range(self.seeds):
                yield cell, s

    def hashed(self) -> dict:
        """What decides the results; its hash identifies a result directory. The name, the
        description, the chunk size and the worker count are left out: they do not change a number."""
        return {
            "format": STORE_FORMAT,
            "seeds": self.seeds,
            "seed": self.seed,
            "axes": list(self.axis_keys),
            "cells": [
                {"values": [[k, v] for k, v in c.values], "scenario": scenario_to_dict(c.scenario),
                 "snapshot_times": list(c.snapshot_times)}
                for c in self.cells
            ],
        }

    @property
    def config_hash(self) -> str:
        return short_hash(self.hashed())

    def resolved(self) -> dict:
        """The resolved config, JSON-friendly (stored in the result directory and the report)."""
        return {
            "name": self.name,
            "description": self.description,
            "seeds": self.seeds,
            "seed": self.seed,
            "chunk": self.chunk,
            "snapshots": None if self.snapshots is None else list(self.snapshots),
            "base": self.base,
            "axes": {k: list(v) for k, v in self.axes},
            **({"variants": self.variants} if self.variants else {}),
            "config_hash": self.config_hash,
            "hashed": self.hashed(),
            "cells": [
                {"index": c.index, "cell_id": c.cell_id, "label": c.label,
                 "values": {k: v for k, v in c.values}, "scenario_hash": c.scenario_hash,
                 "snapshot_times": list(c.snapshot_times)}
                for c in self.cells
            ],
        }


def int_key(d: Mapping, key: str, default: Any, minimum: int, maximum: int | None = None,
            required: bool = False) -> Any:
    """The integer ``d[key]`` in [minimum, maximum]; ``default`` when missing (unless
    ``required``). One-line errors name the key."""
    if key not in d:
        if required:
            raise ConfigError(f"{key}: required (an integer >= {minimum})")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{key}: expected an integer, got {v!r}")
    if v < minimum:
        raise ConfigError(f"{key}: must be >= {minimum}, got {v!r}")
    if maximum is not None and v > maximum:
        raise ConfigError(f"{key}: must be <= {maximum}, got {v!r}")
    return v


def flatten_table(table: Any, what: str, tables: Sequence[str] = NESTED_TABLES,
                  expected: str = "a table") -> list:
    """A table whose keys may be nested ``tables`` (``[axes.gains]``) or dotted strings ->
    [(dotted key, value)] in file order."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{what}: expected {expected}, got {table!r}")
    out = []
    for key, value in table.items():
        if key in tables and isinstance(value, Mapping):
            out.extend((f"{key}.{sub}", v) for sub, v in value.items())
        else:
            out.append((key, value))
    return out


def parse_base(d: Mapping) -> tuple:
    """``d["base"]``, the scenario values every cell shares: (a copy of it, its Scenario)."""
    base = d.get("base", {})
    if not isinstance(base, Mapping):
        raise ConfigError(f"base: expected a table of scenario values, got {base!r}")
    base = copy.deepcopy(dict(base))
    try:
        return base, scenario_from_dict(base)
    except ConfigError as e:
        raise ConfigError(f"[base] {e}") from None


def key_value(d: Mapping, key: str) -> Any:
    """The value of dotted ``key`` given in dict ``d`` (flat alias or nested table), or KeyError."""
    for alias, (t, f) in FLAT_ALIASES.items():
        if key == f"{t}.{f}" and alias in d:
            return d[alias]
    if "." in key:
        t, f = key.split(".", 1)
        if isinstance(d.get(t), Mapping) and f in d[t]:
            return d[t][f]
        raise KeyError(key)
    return d[key]


def merge_values(base: Mapping, assignments) -> dict:
    """``base`` (a scenario dict as written) with each (dotted key, value) set; a value whose key the
    base spells as a flat alias (``friction``) is written there (flat aliases win in
    :func:`scenario_from_dict`)."""
    d = copy.deepcopy(dict(base))
    for key, value in assignments:
        alias = next((a for a, (t, f) in FLAT_ALIASES.items() if key == f"{t}.{f}" and a in d), None)
        if alias is not None:
            d[alias] = value
        elif "." in key:
            t, f = key.split(".", 1)
            sub = dict(d[t]) if isinstance(d.get(t), Mapping) else {}
            sub[f] = value
            d[t] = sub
        else:
            d[key] = value
    return d


def check_axis(base: Mapping, key: str, values: Sequence, where: str, resolve) -> None:
    """The checks of one axis of cells (``where``: ``axes.humans``, ``cells.setup``): not also in
    the base; every value a valid scenario with the base; no value twice (``resolve(scenario,
    key, value)``: the value as the scenario resolved it)."""
    try:
        key_value(base, key)
    except KeyError:
        pass
    else:
        raise ConfigError(f"{where}: also set in [base]; give it in one place")
    seen = []
    for v in values:
        try:
            s = scenario_from_dict(merge_values(base, [(key, v)]))
        except ConfigError as e:
            raise ConfigError(f"{where} = {v!r}: {e}") from None
        r = resolve(s, key, v)
        if r in seen:
            raise ConfigError(f"{where}: value {v!r} appears twice")
        seen.append(r)


def _flatten_axes(axes: Any) -> list:
    """``[axes]`` -> [(key, values)], nested tables (``gains.k_eta``, ``geometry.wall_force``)
    flattened to dotted keys."""
    out = flatten_table(axes, "axes", expected="a table of lists")
    for key, values in out:
        if key == "geometry.moving":
            raise ConfigError("axes.geometry.moving: the moving obstacles are not an axis; give "
                              "them in [base.geometry] ([[base.geometry.moving]] tables)")
        if not isinstance(values, list):
            raise ConfigError(f"axes.{key}: expected a list of values, got {values!r}")
        if len(values) == 0:
            raise ConfigError(f"axes.{key}: empty axis; give at least one value")
    return out


def parse_variants(d: Mapping, base: Mapping, axes: list) -> dict:
    """``[variants]``: {axis key: {name: [(dotted key, value)]}}, checked: each table names an
    axis of ``axes`` that is no scenario key, whose values are its tables' names; a variant sets
    no key of ``[base]`` or of another axis, and is a valid scenario with ``[base]``."""
    from ..config import SCENARIO_KEYS

    raw = d.get("variants", {})
    if not isinstance(raw, Mapping):
        raise ConfigError(f"variants: expected a table of tables ([variants.<axis>.<name>]), "
                          f"got {raw!r}")
    keys = [k for k, _ in axes]
    out: dict = {}
    for key, table in raw.items():
        where = f"variants.{key}"
        if key.split(".")[0] in SCENARIO_KEYS:
            raise ConfigError(f"{where}: {key!r} is a scenario key; name the variants' axis "
                              "otherwise (plan, crowd, ...)")
        if key not in keys:
            raise ConfigError(f"{where}: no axis {key!r} in [axes] lists these variants")
        if not isinstance(table, Mapping) or not table:
            raise ConfigError(f"{where}: expected tables of scenario values, one per variant "
                              f"([{where}.<name>]), got {table!r}")
        out[key] = {}
        for name, values in table.items():
            if not isinstance(values, Mapping):
                raise ConfigError(f"{where}.{name}: expected a table of scenario values, got "
                                  f"{values!r}")
            pairs = flatten_table(values, f"{where}.{name}")
            for k, _ in pairs:
                try:
                    key_value(base, k)
                except KeyError:
                    pass
                else:
                    raise ConfigError(f"{where}.{name}.{k}: also set in [base]; give it in one "
                                      "place")
                if k in keys:
                    raise ConfigError(f"{where}.{name}.{k}: also an axis; give it in one place")
            try:
                scenario_from_dict(merge_values(base, pairs))
            except ConfigError as e:
                raise ConfigError(f"{where}.{name}: {e}") from None
            out[key][name] = pairs
    for key, values in axes:
        if key not in out:
            continue
        for v in values:
            if not isinstance(v, str) or v not in out[key]:
                raise ConfigError(f"axes.{key} = {v!r}: not a variant; [variants.{key}] has "
                                  f"{', '.join(out[key])}")
        if len(set(values)) != len(values):
            raise ConfigError(f"axes.{key}: a variant appears twice")
    for key in out:
        others = [k for k in out if k != key]
        for name, pairs in out[key].items():
            for k, _ in pairs:
                clash = next((o for o in others for n, ps in out[o].items()
                              if k in dict(ps)), None)
                if clash is not None:
                    raise ConfigError(f"variants.{key}.{name}.{k}: also set by the variants of "
                                      f"{clash!r}; give it in one place")
    return out


def _axis_value(scenario: Scenario, key: str, given: Any = None) -> Any:
    """The resolved value of an axis key in a scenario (JSON-friendly); ``given``, the value as
    written, for a key that the scenario's dict does not hold (``geometry.file``: the dict holds
    the WKT it read; a geometry left at its default: the dict has no ``geometry`` table)."""
    if "." in key:
        table, sub = key.split(".", 1)
        return scenario_to_dict(scenario).get(table, {}).get(sub, given)
    v = scenario_to_dict(scenario).get(key, None)
    if v is None:
        v = getattr(scenario, key)
    return v


def _snapshot_times(snapshots: tuple | None, scenario: Scenario) -> tuple:
    T, dt = scenario.T, scenario.dt
    if snapshots is None:
        k = DEFAULT_SNAPSHOT_COUNT
        times = [T * i / (k - 1) for i in range(k)]
    else:
        times = [t for t in snapshots if t <= T + 1e-9]
    # on the iteration grid, as the simulator records them
    return tuple(sorted({round(round(t / dt) * dt, 10) for t in times}))


def _exclusions(value: Any, keys: Sequence[str]) -> list:
    """``exclude``: a list of tables of axis values."""
    if not isinstance(value, list) or not all(isinstance(e, Mapping) and e for e in value):
        raise ConfigError(f"exclude: expected a list of tables of axis values, got {value!r}")
    for e in value:
        for k in e:
            if k not in keys:
                raise ConfigError(f"exclude.{k}: not an axis; axes: {', '.join(keys)}")
    return [dict(e) for e in value]


def parse_header(d: Any, allowed: Sequence[str], kind: str, noun: str) -> tuple:
    """The checks every study file shares: a table of known keys, a name, an optional
    description. Returns (name, description)."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{kind}: expected a table, got {type(d).__name__}")
    for key in d:
        if key not in allowed:
            raise ConfigError(f"{key}: unknown key of a {kind} file; allowed: {', '.join(allowed)}")
    name = d.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"name: {noun} needs a name (a non-empty string)")
    description = d.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"description: expected a string, got {description!r}")
    return name, description


def parse_sweep(d: Mapping[str, Any], source_text: str | None = None) -> Sweep:
    """Validate a sweep dict (a parsed TOML file) and expand it into cells."""
    name, description = parse_header(d, SWEEP_KEYS, "sweep", "a sweep")
    if "seeds" not in d:
        raise ConfigError("seeds: a sweep needs the number of seeds per cell (an integer >= 1)")
    seeds = int_key(d, "seeds", None, 1)
    seed = int_key(d, "seed", 0, 0)
    chunk = int_key(d, "chunk", None, 1)
    snapshots = d.get("snapshots")
    if snapshots is not None:
        if (not isinstance(snapshots, list) or not snapshots
                or not all(isinstance(t, (int, float)) and not isinstance(t, bool) and t >= 0
                           for t in snapshots)):
            raise ConfigError(f"snapshots: expected a non-empty list of times >= 0, got {snapshots!r}")
        snapshots = tuple(float(t) for t in snapshots)

    base, _ = parse_base(d)
    axes = _flatten_axes(d.get("axes", {}))
    variants = parse_variants(d, base, axes)
    for key, values in axes:
        if key not in variants:
            check_axis(base, key, values, f"axes.{key}", _axis_value)
    keys = [k for k, _ in axes]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"axes.{dup}: given twice")

    exclude = _exclusions(d.get("exclude", []), keys)
    combos = list(itertools.product(*[values for _, values in axes])) if axes else [()]
    combos = [c for c in combos
              if not any(all(dict(zip(keys, c))[k] == v for k, v in e.items()) for e in exclude)]
    if not combos:
        raise ConfigError("exclude: every combination of the axes is excluded")
    width = max(3, len(str(len(combos) - 1)))
    cells = []
    for i, combo in enumerate(combos):
        assignment = list(zip(keys, combo))
        # a variant axis sets its variant's values
        pairs = [p for k, v in assignment
                 for p in (variants[k][v] if k in variants else [(k, v)])]
        try:
            scenario = scenario_from_dict(merge_values(base, pairs))
        except ConfigError as e:
            label = ", ".join(f"{k}={fmt_value(v)}" for k, v in assignment)
            raise ConfigError(f"cell ({label}): {e}") from None
        values = tuple((k, v if k in variants else _axis_value(scenario, k, v))
                       for k, v in assignment)
        cells.append(Cell(
            index=i,
            cell_id=f"c{i:0{width}d}",
            values=values,
            scenario=scenario,
            scenario_hash=short_hash(scenario_to_dict(scenario), 12),
            snapshot_times=_snapshot_times(snapshots, scenario),
        ))
    return Sweep(
        name=name.strip(), description=description, seeds=seeds, seed=seed, chunk=chunk,
        snapshots=snapshots, base=base,
        axes=tuple((k, tuple(v)) for k, v in axes), cells=tuple(cells), source_text=source_text,
        variants=copy.deepcopy(dict(d["variants"])) if variants else None,
    )


def sweep_with_geometry(config: str | Path, geometry: str | Path) -> Sweep:
    """The sweep of file ``config`` with the walkable area of its ``[base.geometry]`` read from
    the WKT file ``geometry`` (relative to the working directory): ``taichi-evac sweep
    --geometry``. The sweep's text, stored beside its results, starts with a comment that says so."""
    d = load_toml(config)
    base = d.get("base", {})
    if not isinstance(base, dict):
        raise ConfigError(f"base: expected a table of scenario values, got {base!r}")
    if any("geometry" in dict(t) for vs in d.get("variants", {}).values()
           for t in vs.values() if isinstance(t, Mapping)):
        raise ConfigError("--geometry: the sweep's variants set their own geometry; edit them "
                          "in the file")
    g = base.get("geometry", {})
    if not isinstance(g, dict):
        raise ConfigError(f"[base] geometry: expected a table, got {g!r}")
    g = {k: v for k, v in g.items() if k not in ("walkable", "file")}
    g["file"] = str(Path(geometry).expanduser().resolve())
    d["base"] = {**base, "geometry": g}
    text = Path(config).read_text(encoding="utf-8")
    note = f"# taichi-evac sweep --geometry {geometry}: [base.geometry] walkable read from {g['file']}\n"
    return parse_sweep(d, source_text=note + text)


def load_sweep(config: str | Path | Mapping[str, Any] | Sweep) -> Sweep:
    """A sweep from a TOML path, a dict, or an already parsed :class:`Sweep`."""
    if isinstance(config, Sweep):
        return config
    if isinstance(config, Mapping):
        return parse_sweep(config)
    p = Path(config)
    d = load_toml(p)
    return parse_sweep(d, source_text=p.read_text(encoding="utf-8"))


__all__ = ["Cell", "Sweep", "ConfigError", "parse_sweep", "load_sweep", "sweep_with_geometry",
           "canonical_json", "short_hash",
           "SWEEP_KEYS", "STORE_FORMAT", "PLAN_AXIS"]
