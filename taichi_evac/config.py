"""TOML / dict -> :class:`Scenario`, with strict validation.

Every rejected value raises :class:`ConfigError` with one line that names the key and what is
allowed, before any kernel runs.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, Mapping

from .params import (
    ARCHES,
    CONTACTS,
    FLAT_ALIASES,
    PRECISIONS,
    SETUPS,
    TABLES,
    VELOCITY_ESTIMATORS,
    Scenario,
)


class ConfigError(ValueError):
    """A configuration value is not allowed. The message is one line naming the key."""


_TOP = ("humans", "robots", "setup", "controller", "safe_locations", "evac_radius", "T", "dt",
        "grid", "precision", "arch", "contact")
SCENARIO_KEYS = _TOP + tuple(FLAT_ALIASES) + tuple(TABLES)

# Per-key constraints for numbers: (kind, lower bound, lower inclusive?)
_POSITIVE_INT = {"humans", "robots", "grid", "count", "rbf_lattice", "contact_substeps"}
_NONNEG_FLOAT = {"friction", "g1_amplitude", "amplitude", "omega", "gap", "k_r", "k_o", "nu", "k_u",
                 "Gamma", "k_w", "k_eta", "g2_strength", "active_tol", "g1_omega", "robot_box",
                 "delta", "spread_time", "compact_radius", "gain", "coverage", "guide_speed",
                 "min_group", "herders", "guide_friction"}


def _number(key: str, value: Any, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key}: expected a {'integer' if integer else 'number'}, got {value!r}")
    if integer and (isinstance(value, float) and not value.is_integer()):
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{key}: must be a finite number, got {value!r}")
    return int(value) if integer else float(value)


def _check_number(key: str, value: Any, default: Any) -> Any:
    leaf = key.rsplit(".", 1)[-1]
    if isinstance(default, int) and not isinstance(default, bool):
        v = _number(key, value, integer=True)
        if leaf in _POSITIVE_INT and v <= 0:
            raise ConfigError(f"{key}: must be a positive integer (>= 1), got {value!r}")
        if leaf == "robots" and v > 4096:
            raise ConfigError(f"{key}: at most 4096 robots are supported, got {value!r}")
        return v
    v = _number(key, value)
    if leaf in _NONNEG_FLOAT:
        if v < 0:
            raise ConfigError(f"{key}: must be >= 0, got {value!r}")
    elif v <= 0:
        raise ConfigError(f"{key}: must be > 0, got {value!r}")
    return v


def _choice(key: str, value: Any, allowed) -> str:
    if value not in allowed:
        raise ConfigError(f"{key}: unknown value {value!r}; allowed: {', '.join(allowed)}")
    return value


def _safe_locations(value: Any) -> tuple:
    key = "safe_locations"
    if (isinstance(value, (list, tuple)) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        value = [value]  # a single point
    if not isinstance(value, (list, tuple)) or len(value) == 0:
        raise ConfigError(f"{key}: expected a non-empty list of [x, y] points in [0,1]², got {value!r}")
    out = []
    for p in value:
        if not isinstance(p, (list, tuple)) or len(p) != 2:
            raise ConfigError(f"{key}: each safe location is an [x, y] pair, got {p!r}")
        x, y = (_number(key, c) for c in p)
        if not (0.0 <= x <= 1.0 and 0.0 <= y <= 1.0):
            raise ConfigError(f"{key}: {[x, y]} lies outside the domain Ω = [0,1]²")
        out.append((x, y))
    return tuple(out)


def _table(name: str, value: Any, base, flat: bool = False):
    cls = TABLES[name]
    if not isinstance(value, Mapping):
        raise ConfigError(f"{name}: expected a table of {', '.join(f.name for f in fields(cls))}")
    allowed = {f.name: f for f in fields(cls)}
    kw = {}
    for k, v in value.items():
        if k not in allowed:
            raise ConfigError(f"{name}.{k}: unknown key; allowed: {', '.join(allowed)}")
        default = getattr(base, k)
        label = k if flat else f"{name}.{k}"  # flat aliases are named as the user wrote them
        if name == "estimator" and k == "velocity":
            kw[k] = _choice(label, v, VELOCITY_ESTIMATORS)
        else:
            kw[k] = _check_number(label, v, default)
    return replace(base, **kw)


def scenario_from_dict(d: Mapping[str, Any], base: Scenario | None = None) -> Scenario:
    """Build a validated Scenario from flat keys (+ optional nested tables)."""
    from .controllers import available as available_controllers

    s = base or Scenario()
    if not isinstance(d, Mapping):
        raise ConfigError(f"scenario: expected a table of keys, got {type(d).__name__}")
    top: dict = {}
    tables = {name: getattr(s, name) for name in TABLES}
    for key in d:
        if key not in SCENARIO_KEYS:
            raise ConfigError(f"{key}: unknown key; allowed: {', '.join(SCENARIO_KEYS)}")
    # tables first, flat aliases override them
    for name in TABLES:
        if name in d:
            tables[name] = _table(name, d[name], tables[name])
    for alias, (tname, fname) in FLAT_ALIASES.items():
        if alias in d:
            tables[tname] = _table(tname, {fname: d[alias]}, tables[tname], flat=True)
    for key in _TOP:
        if key not in d:
            continue
        v = d[key]
        if key == "setup":
            top[key] = _choice(key, v, SETUPS)
        elif key == "controller":
            top[key] = _choice(key, v, available_controllers())
        elif key == "precision":
            top[key] = _choice(key, v, PRECISIONS)
        elif key == "arch":
            top[key] = _choice(key, v, ARCHES)
        elif key == "contact":
            top[key] = _choice(key, v, CONTACTS)
        elif key == "safe_locations":
            top[key] = _safe_locations(v)
        else:
            top[key] = _check_number(key, v, getattr(s, key))
    out = replace(s, **top, **tables)
    if out.T < out.dt:
        raise ConfigError(f"T: must be at least dt ({out.dt}), got {out.T}")
    if out.estimator.velocity == "linear" and out.arch != "cpu":
        raise ConfigError("velocity: 'linear' (SciPy Delaunay) runs on arch='cpu' only; use 'kernel'")
    return out


def scenario_to_dict(s: Scenario) -> dict:
    """Flat, TOML-friendly dict of every value (tables nested)."""
    d = {k: getattr(s, k) for k in _TOP}
    d["safe_locations"] = [list(p) for p in s.safe_locations]
    for name in TABLES:
        t = getattr(s, name)
        d[name] = {f.name: getattr(t, f.name) for f in fields(t)}
    return d


def load_toml(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config: no such file {str(p)!r}")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config: {p} is not valid TOML: {e}") from None


def load_scenario(path: str | Path) -> Scenario:
    return scenario_from_dict(load_toml(path))
