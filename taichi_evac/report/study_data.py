"""A result directory as the report reads it: the :class:`Study`, its groups and primary values.

The three axes of the paper's study (``humans``, ``robots``, ``setup``) are *primary*; every other
axis of a sweep (``controller``, ``friction``, ...) makes *groups* that the report shows side by
side. Everything here and in the modules that read it is plain data: pandas tables, NumPy arrays,
small dataclasses; :mod:`.figures` only draws it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np
import pandas as pd

from ..params import FLAT_ALIASES, SETUPS
from ..study import grid
from ..study.store import CONFIG_TOML, Store, StoreError

PRIMARY = ("humans", "robots", "setup")
_ALIAS_OF = {f"{t}.{f}": a for a, (t, f) in FLAT_ALIASES.items()}


def column_of(axis_key: str) -> str:
    """The runs-table column of an axis key (``human.friction`` is stored as ``friction``)."""
    return _ALIAS_OF.get(axis_key, axis_key)


def setup_order(values) -> list:
    """The distinct setups in :data:`~taichi_evac.params.SETUPS` order, unknown ones after them."""
    vals = list(dict.fromkeys(values))
    return sorted(vals, key=lambda v: (SETUPS.index(v) if v in SETUPS else len(SETUPS), str(v)))


def fmt_value(v: Any) -> str:
    """An axis value as the report writes it: as in the cells' labels (floats shortest, ``0.1``
    not ``0.1000``; a plan's file by its name)."""
    return grid.fmt_value(float(v) if isinstance(v, np.floating) else v)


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
    return Study(root=Path(root), config=store.config, runs=with_axis_values(runs, cells),
                 curves=curves, snapshots=store.load_snapshots(), sessions=store.sessions(),
                 config_text=text_path.read_text() if text_path.exists() else None, cells=cells)


def with_axis_values(runs: pd.DataFrame, cells: pd.DataFrame) -> pd.DataFrame:
    """``runs`` with each axis column of ``cells`` filled in from the run's cell where the runs
    table lacks it: an axis of variants (``plan``), or a value the stored scenario leaves out at
    its default (``human.model = "paper"``). Values the runs hold are kept."""
    if not len(runs) or not len(cells):
        return runs
    out = runs
    for col in cells.columns:
        if col in ("cell_id", "cell_index", "label"):
            continue
        if col in runs.columns and not runs[col].isna().any():
            continue
        of_cell = runs["cell_id"].map(dict(zip(cells["cell_id"], cells[col])))
        if out is runs:
            out = runs.copy()
        out[col] = of_cell if col not in runs.columns else runs[col].where(runs[col].notna(),
                                                                            of_cell)
    return out


def group_label(keys: list, values: tuple) -> str:
    return ", ".join(f"{k}={fmt_value(v)}" for k, v in zip(keys, values)) if keys else "all runs"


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


def rows_where(df: pd.DataFrame, where: dict) -> pd.DataFrame:
    """The rows of ``df`` whose columns equal every ``{column: value}`` of ``where``."""
    m = np.ones(len(df), bool)
    for k, v in where.items():
        m &= (df[k] == v).to_numpy()
    return df[m]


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
        out[key] = setup_order(vals) if key == "setup" else sorted(set(vals))
    return out


def with_primary(study: Study, summary: pd.DataFrame) -> pd.DataFrame:
    """Summary rows with humans/robots/setup filled in also where they are not axes."""
    s = summary.copy()
    first = study.config["hashed"]["cells"]
    for key in PRIMARY:
        if key not in s.columns:
            s[key] = [c["scenario"][key] for c in first]
    return s
