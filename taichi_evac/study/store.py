"""The result directory of a sweep: Parquet tables that never lose a finished run.

Layout of ``DIR``::

    config.json              the resolved sweep (every cell's scenario) and its hash
    config.toml              the sweep file as written (when it came from a file)
    sessions.json            one record per `sweep` invocation: start, end, workers, host, errors
    parts/<chunk>.runs.parquet    one row per run of a finished chunk     (the chunk's commit mark);
                                  ``violations``: (agent, step) pairs the simulator found outside
                                  the walkable area or in a square (expected 0; <NA>: not recorded)
    parts/<chunk>.curves.parquet  its L² error curves and evacuation rates (``evacuated``),
                                  every 10 iterations
    snapshots/<cell_id>.npz  the representative run (seed index 0) of each cell, with its plan
                             (``plan_*``, see :func:`~taichi_evac.study.results.plan_arrays`)
    runs.parquet, curves.parquet  the consolidated tables: each (cell, seed) exactly once
    report.html              written by `taichi-evac report DIR`

Every file is written to a temporary name in its folder and renamed into place (``os.replace`` is
atomic on POSIX), so a sweep killed at any moment leaves only whole files. A chunk counts as done
once its ``.runs.parquet`` exists; the curves and the snapshot of a chunk are written before it.
Resuming skips every (cell, seed) already present. A sweep that differs from the stored one only by
more seeds extends it (run k of a cell is the same whatever the number of seeds, so the stored runs
are its first ones; config.json and config.toml are rewritten with the new count). A directory that holds a
different sweep (another config hash) is refused.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
import pandas as pd

from ..config import ConfigError, scenario_to_dict
from ..params import FLAT_ALIASES, Scenario
from .grid import STORE_FORMAT, Cell, Sweep, canonical_json, short_hash
from .results import ChunkResult


class StoreError(ConfigError):
    """The result directory cannot be used (unwritable, another sweep, in use). One line."""


CONFIG = "config.json"
CONFIG_TOML = "config.toml"
SESSIONS = "sessions.json"
PARTS = "parts"
SNAPSHOTS = "snapshots"
RUNS = "runs.parquet"
CURVES = "curves.parquet"
LOCK = ".lock"

#: Columns that identify a run.
ID_COLUMNS = ("cell_id", "cell_index", "seed_index", "seed")
#: Columns that depend on when and where a run was computed, not on what it computed.
TIMING_COLUMNS = ("wall_seconds", "chunk_seconds", "chunk_runs", "compile_seconds", "worker_pid",
                  "worker_host", "threads", "finished_at")
CURVE_COLUMNS = ("cell_id", "cell_index", "seed_index", "step", "t", "l2_error")

_ALIAS_OF = {v: k for k, v in FLAT_ALIASES.items()}  # ("human", "friction") -> "friction"


def scenario_columns(s: Scenario) -> dict:
    """Every scenario value as a flat column: top-level keys, ``friction``, ``velocity`` and the
    nested tables as ``table.field``; ``safe_locations``, ``geometry.moving`` (a list of
    tables) and ``robot.start`` (a list of points) as JSON text."""
    d = scenario_to_dict(s)
    out: dict = {}
    for key, value in d.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                if (key, sub) in (("geometry", "moving"), ("robot", "start")):
                    v = json.dumps(v)
                out[_ALIAS_OF.get((key, sub), f"{key}.{sub}")] = v
        elif key == "safe_locations":
            out[key] = json.dumps(value)
        else:
            out[key] = value
    return out


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def atomic_write_parquet(path: Path, df: pd.DataFrame) -> None:
    buf = io.BytesIO()
    df.to_parquet(buf, engine="pyarrow", index=False)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_json(path: Path, obj, default=str) -> None:
    """``obj`` as indented JSON; ``default``: ``json.dumps``'s, for values JSON has no type for."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False, default=default) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def _unwritable(root: Path, e: OSError) -> StoreError:
    why = e.strerror or str(e)
    return StoreError(f"--out {root}: cannot write there ({why})")


def lock_directory(root: Path, busy: str) -> int:
    """Hold an exclusive lock on ``root/.lock`` (it records this process's id) until the returned
    descriptor is closed; :class:`StoreError` ``busy`` when another process holds it."""
    path = Path(root) / LOCK
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        raise _unwritable(root, e) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise StoreError(busy) from None
        raise _unwritable(root, e) from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def _without_seeds(hashed: dict) -> str:
    return short_hash({k: v for k, v in hashed.items() if k != "seeds"})


def _check_extends(root: Path, old: dict, sweep: Sweep) -> None:
    """Accept a sweep that differs from the stored one only by more seeds (run k's numbers do not
    depend on how many runs there are, so the stored runs are its first ones); refuse any other."""
    old_hashed = old.get("hashed", {})
    old_seeds = old_hashed.get("seeds")
    same_cells = (isinstance(old_seeds, int) and old_hashed.get("format") == STORE_FORMAT
                  and _without_seeds(old_hashed) == _without_seeds(sweep.hashed()))
    if same_cells and sweep.seeds > old_seeds:
        return
    if same_cells:
        raise StoreError(
            f"--out {root}: holds {old_seeds} seeds of this sweep, the config asks for "
            f"seeds = {sweep.seeds}; a stored sweep can only grow (seeds >= {old_seeds}), "
            "or use another --out directory")
    raise StoreError(
        f"--out {root}: holds results of a different sweep (config hash "
        f"{old.get('config_hash')} of {old.get('name')!r}, this config has "
        f"{sweep.config_hash}); use another --out directory or delete that one")


class Store:
    """A result directory. :meth:`open` (for a sweep, with checks and a lock) or :meth:`read`."""

    def __init__(self, root: str | Path, config: dict):
        self.root = Path(root)
        self.config = config
        self._lock_fd: Optional[int] = None

    # -- opening ---------------------------------------------------------------------------------
    @classmethod
    def open(cls, root: str | Path, sweep: Sweep) -> "Store":
        """Create ``root`` for ``sweep``, or reopen it to resume; refuse one that holds another sweep."""
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise StoreError(f"--out {root}: exists and is not a directory")
        try:
            root.mkdir(parents=True, exist_ok=True)
            probe = root / f".probe-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as e:
            raise _unwritable(root, e) from None
        resolved = sweep.resolved()
        cfg_path = root / CONFIG
        extending = False
        if cfg_path.exists():
            try:
                old = json.loads(cfg_path.read_text())
            except (OSError, ValueError) as e:
                raise StoreError(f"--out {root}: {CONFIG} is unreadable ({e}); use another directory") from None
            if old.get("config_hash") != sweep.config_hash:
                _check_extends(root, old, sweep)
                extending = True
        else:
            leftovers = [p.name for p in root.iterdir() if not p.name.startswith(".")]
            if leftovers:
                raise StoreError(f"--out {root}: not empty and holds no sweep ({leftovers[0]!r}, ...); "
                                 "use a new or empty directory")
        store = cls(root, resolved)
        store._lock()
        try:
            (root / PARTS).mkdir(exist_ok=True)
            (root / SNAPSHOTS).mkdir(exist_ok=True)
            if extending or not cfg_path.exists():
                atomic_write_json(cfg_path, resolved)
            if sweep.source_text is not None and (extending or not (root / CONFIG_TOML).exists()):
                atomic_write_bytes(root / CONFIG_TOML, sweep.source_text.encode())
            store._remove_stale_temporaries()
        except OSError as e:
            store.close()
            raise _unwritable(root, e) from None
        return store

    @classmethod
    def read(cls, root: str | Path) -> "Store":
        """An existing result directory, for reading (the report)."""
        root = Path(root)
        cfg = root / CONFIG
        if not cfg.is_file():
            raise StoreError(f"{root}: not a sweep result directory (no {CONFIG})")
        try:
            config = json.loads(cfg.read_text())
        except (OSError, ValueError) as e:
            raise StoreError(f"{root}: {CONFIG} is unreadable ({e})") from None
        if config.get("hashed", {}).get("format") != STORE_FORMAT:
            raise StoreError(f"{root}: written by another version of the study store "
                             f"({config.get('hashed', {}).get('format')!r}, this is {STORE_FORMAT!r})")
        return cls(root, config)

    def _lock(self) -> None:
        self._lock_fd = lock_directory(self.root, f"--out {self.root}: another sweep is writing "
                                                  "there right now")

    def close(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _remove_stale_temporaries(self) -> None:
        # temporaries of a killed sweep (we hold the lock: nobody else writes here now)
        for folder in (self.root, self.root / PARTS, self.root / SNAPSHOTS):
            for p in folder.glob(".*.tmp-*"):
                with contextlib.suppress(OSError):
                    p.unlink()

    # -- paths -----------------------------------------------------------------------------------
    @property
    def config_hash(self) -> str:
        return self.config["config_hash"]

    def run_parts(self) -> list:
        return sorted((self.root / PARTS).glob("*.runs.parquet"))

    def snapshot_path(self, cell_id: str) -> Path:
        return self.root / SNAPSHOTS / f"{cell_id}.npz"

    # -- writing ---------------------------------------------------------------------------------
    def done(self) -> set:
        """(cell_id, seed_index) of every run in a finished chunk."""
        out: set = set()
        for p in self.run_parts():
            try:
                df = pd.read_parquet(p, columns=["cell_id", "seed_index"])
            except Exception:  # noqa: BLE001 - an unreadable part is recomputed, never trusted
                continue
            out.update(zip(df["cell_id"].tolist(), df["seed_index"].astype(int).tolist()))
        return out

    def write_chunk(self, result: ChunkResult, cell: Cell, session: str) -> None:
        """Write one finished chunk: snapshot, curves, then the runs part that marks it done."""
        task = result.task
        if result.snapshot is not None:
            arrays = dict(result.snapshot)
            arrays["meta"] = np.asarray(canonical_json({
                "cell_id": cell.cell_id, "label": cell.label, "seed_index": 0,
                "seed": task.seed, "scenario": scenario_to_dict(cell.scenario)}))
            atomic_write_npz(self.snapshot_path(cell.cell_id), arrays)
        atomic_write_parquet(self.root / PARTS / f"{task.name}.curves.parquet",
                             curves_frame(result))
        atomic_write_parquet(self.root / PARTS / f"{task.name}.runs.parquet",
                             runs_frame(result, cell, session))

    # -- sessions --------------------------------------------------------------------------------
    def sessions(self) -> list:
        p = self.root / SESSIONS
        if not p.exists():
            return []
        try:
            return json.loads(p.read_text())
        except (OSError, ValueError):
            return []

    def record_session(self, record: dict) -> None:
        """Insert or update the session record with the same ``id``."""
        sessions = [s for s in self.sessions() if s.get("id") != record["id"]]
        sessions.append(record)
        sessions.sort(key=lambda s: s.get("started", 0))
        atomic_write_json(self.root / SESSIONS, sessions)

    # -- reading ---------------------------------------------------------------------------------
    def consolidate(self, write: bool = True) -> tuple:
        """The runs and curves tables, each (cell, seed) once, sorted; written when ``write``."""
        runs = _concat(self.run_parts(), ID_COLUMNS)
        if len(runs):
            runs = (runs.drop_duplicates(subset=["cell_id", "seed_index"], keep="first")
                    .sort_values(["cell_index", "seed_index"], kind="stable").reset_index(drop=True))
        curve_parts = sorted((self.root / PARTS).glob("*.curves.parquet"))
        curves = _concat(curve_parts, CURVE_COLUMNS)
        if len(curves):
            keep = pd.MultiIndex.from_frame(runs[["cell_id", "seed_index"]]) if len(runs) else None
            idx = pd.MultiIndex.from_frame(curves[["cell_id", "seed_index"]])
            curves = curves[idx.isin(keep)] if keep is not None else curves.iloc[0:0]
            curves = (curves.drop_duplicates(subset=["cell_id", "seed_index", "step"], keep="first")
                      .sort_values(["cell_index", "seed_index", "step"], kind="stable")
                      .reset_index(drop=True))
        if write:
            try:
                atomic_write_parquet(self.root / RUNS, runs)
                atomic_write_parquet(self.root / CURVES, curves)
            except OSError as e:
                raise _unwritable(self.root, e) from None
        return runs, curves

    def load_snapshots(self) -> dict:
        """{cell_id: dict of arrays} of every stored representative run."""
        out = {}
        for p in sorted((self.root / SNAPSHOTS).glob("*.npz")):
            with np.load(p, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
            meta = json.loads(str(d.pop("meta"))) if "meta" in d else {}
            d["meta"] = meta
            out[p.stem] = d
        return out


def _concat(paths: Iterable[Path], columns) -> pd.DataFrame:
    frames = []
    for p in paths:
        try:
            frames.append(pd.read_parquet(p))
        except Exception:  # noqa: BLE001 - a torn part cannot exist (atomic rename); skip junk
            continue
    if not frames:
        return pd.DataFrame(columns=list(columns))
    return pd.concat(frames, ignore_index=True)


def runs_frame(result: ChunkResult, cell: Cell, session: str) -> pd.DataFrame:
    """One row per run: ids, every scenario value of the cell, results, diagnostics."""
    task = result.task
    B = task.runs
    rate = np.asarray(result.evacuation_rate, dtype=np.float64)
    failed = np.asarray(result.nonfinite, dtype=bool) | ~np.isfinite(rate) | ~np.isfinite(result.l2_final)
    cols: dict = {
        "cell_id": [cell.cell_id] * B,
        "cell_index": np.full(B, cell.index, dtype=np.int64),
        "seed_index": np.asarray(task.seed_indices, dtype=np.int64),
        "seed": np.full(B, task.seed, dtype=np.int64),
    }
    for key, value in scenario_columns(cell.scenario).items():
        cols[key] = [value] * B
    for key, value in cell.values:  # an axis the columns lack: variants, a default left out
        if key not in cols and _ALIAS_OF.get(tuple(key.split(".", 1)), key) not in cols:
            cols[key] = [value] * B
    threads = result.runtime.get("threads")
    cols.update({
        "evacuation_rate": rate,
        "l2_error_final": np.asarray(result.l2_final, dtype=np.float64),
        "l2_error_initial": np.asarray(result.l2_initial, dtype=np.float64),
        "wall_seconds": np.full(B, result.seconds / B),
        "chunk_seconds": np.full(B, result.seconds),
        "chunk_runs": np.full(B, B, dtype=np.int64),
        # the worker's compilation before the chunk, shared like wall_seconds (not in it)
        "compile_seconds": np.full(B, float(getattr(result, "compile_seconds", 0.0)) / B),
        "steps": np.full(B, cell.scenario.steps, dtype=np.int64),
        "safeguard_events": np.asarray(result.safeguard_events, dtype=np.int64),
        "eta_max_raw": np.asarray(result.eta_max_raw, dtype=np.float64),
        "peak_speed": _per_run(result.peak_speed, B),
        "kinetic_energy": _per_run(result.kinetic_energy, B),
        "violations": _count_per_run(result.violations, B),
        "nonfinite": np.asarray(result.nonfinite, dtype=bool),
        "failed": failed,
        "worker_pid": np.full(B, result.pid, dtype=np.int64),
        "worker_host": [result.host] * B,
        "threads": np.full(B, -1 if threads is None else int(threads), dtype=np.int64),
        "finished_at": np.full(B, result.finished_at),
        "session": [session] * B,
    })
    if getattr(result, "evacuated", None) is not None:  # a walking human model's exits
        cols["evacuated"] = np.asarray(result.evacuated, dtype=np.float64)
        for k, name in enumerate(("t50", "t90", "t95")):
            cols[name] = np.asarray(result.exit_times, dtype=np.float64)[:, k]
    return pd.DataFrame(cols)


def _per_run(values, B: int) -> np.ndarray:
    """(B,) float64 of a per-run diagnostic; NaN where a result does not carry it."""
    return np.full(B, np.nan) if values is None else np.asarray(values, dtype=np.float64)


def _count_per_run(values, B: int):
    """(B,) nullable Int64 of a per-run count; <NA> where a result does not carry it."""
    if values is None:
        return pd.array([pd.NA] * B, dtype="Int64")
    return pd.array(np.asarray(values, dtype=np.int64), dtype="Int64")


def curves_frame(result: ChunkResult) -> pd.DataFrame:
    """Long table of the L² error ‖ρ − ρ*‖ every 10 iterations: one row per (run, kept step);
    ``evacuated``, the evacuation rate at that step (within the radius then for the paper's
    humans, out by then for a walking model; at the last step the run's ``evacuation_rate``),
    where the chunk recorded it; on a plan, ``rooms_occupied`` and ``rooms_visited``: the
    fraction of its route graph's rooms holding a robot at that step, and that held one at some
    kept step up to it."""
    task = result.task
    B, M = result.l2_curve.shape
    cols = {
        "cell_id": [task.cell_id] * (B * M),
        "cell_index": np.full(B * M, task.cell_index, dtype=np.int64),
        "seed_index": np.repeat(np.asarray(task.seed_indices, dtype=np.int64), M),
        "step": np.tile(result.curve_steps.astype(np.int64), B),
        "t": np.tile(result.curve_times.astype(np.float64), B),
        "l2_error": result.l2_curve.reshape(-1).astype(np.float64),
    }
    evac = getattr(result, "evacuated_curve", None)
    if evac is not None:
        cols["evacuated"] = np.asarray(evac, dtype=np.float64).reshape(-1)
    for name in ("rooms_occupied", "rooms_visited"):  # on a plan: its rooms' coverage by robots
        v = getattr(result, f"{name}_curve", None)
        if v is not None:
            cols[name] = np.asarray(v, dtype=np.float64).reshape(-1)
    return pd.DataFrame(cols)
