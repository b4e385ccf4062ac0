"""Run a sweep: plan chunks, run them on an executor, store each as it finishes.

>>> from taichi_evac.study import run_sweep
>>> outcome = run_sweep("configs/quick.toml", "out/quick")      # doctest: +SKIP

A chunk is one cell × a slice of its seeds, simulated as one batch. Chunks are planned for the runs
the directory does not hold yet (resume), largest first so that the workers finish together, and
submitted a few at a time so that every finished chunk reaches the disk at once.
"""
from __future__ import annotations

import concurrent.futures as cf
import math
import os
import platform
import socket
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

from .backends import make_executor
from .executors import Executor, cpu_cores, threads_for
from .grid import Sweep, load_sweep
from .. import budget
from ..params import batch_key
from .results import BatchTask, ChunkTask
from .store import Store

#: Upper bound of the automatic chunk size (runs per batch).
MAX_CHUNK = 32


@dataclass
class SweepOutcome:
    out_dir: Path
    runs_total: int
    runs_before: int  # already in the directory when this call started
    runs_computed: int
    failed_chunks: list = field(default_factory=list)  # [(chunk name, one-line error)]
    wall_seconds: float = 0.0
    report_path: Optional[Path] = None
    interrupted: bool = False
    #: (agent, step) pairs outside the walkable area or in a square, over the runs computed now
    violations: int = 0

    @property
    def complete(self) -> bool:
        return self.runs_before + self.runs_computed >= self.runs_total


def auto_chunk(sweep: Sweep, workers: int) -> int:
    """Runs per chunk: all seeds of a cell up to :data:`MAX_CHUNK` (or several cells' seeds when
    cells share batches), but small enough that every worker gets about four chunks (load balance
    on few cores)."""
    if sweep.chunk is not None:
        return sweep.chunk
    per_worker = math.ceil(sweep.n_runs / (4 * max(1, workers)))
    # cells that differ only in per-run values share batches: a chunk may span cells
    shared = len({batch_key(c.scenario) for c in sweep.cells}) < len(sweep.cells)
    return max(1, min(MAX_CHUNK if shared else min(sweep.seeds, MAX_CHUNK), per_worker))


def _contiguous(indices: list) -> list:
    groups: list = []
    for k in sorted(indices):
        if groups and k == groups[-1][-1] + 1:
            groups[-1].append(k)
        else:
            groups.append([k])
    return groups


def plan_chunks(sweep: Sweep, done: set, chunk: int, threads: Optional[int]) -> list:
    """Tasks for every (cell, seed) not in ``done``, largest estimated cost first.

    Cells whose scenarios differ only in per-run values (:func:`taichi_evac.params.batch_key`)
    are packed together into batches of up to ``chunk`` runs (:class:`BatchTask`); any other
    cell is cut into chunks of its own."""
    groups: dict = {}
    for cell in sweep.cells:
        groups.setdefault(batch_key(cell.scenario), []).append(cell)
    tasks = []
    for cells in groups.values():
        parts = []
        for cell in cells:
            missing = [s for s in range(sweep.seeds) if (cell.cell_id, s) not in done]
            for group in _contiguous(missing):
                n = math.ceil(len(group) / chunk)
                size = math.ceil(len(group) / n)  # equal slices, none tiny
                for i in range(0, len(group), size):
                    parts.append(ChunkTask(
                        cell_id=cell.cell_id, cell_index=cell.index, scenario=cell.scenario,
                        seed=sweep.seed, seed_indices=tuple(group[i:i + size]),
                        snapshot_times=cell.snapshot_times, threads=threads))
        if len(cells) == 1:
            tasks += parts
            continue
        batch: list = []
        for part in parts:  # consecutive parts, up to `chunk` runs a batch
            if batch and sum(p.runs for p in batch) + part.runs > chunk:
                tasks.append(BatchTask(tuple(batch)))
                batch = []
            batch.append(part)
        if batch:
            tasks.append(BatchTask(tuple(batch)) if len(batch) > 1 else batch[0])
    # the representative run's chunk of each cell is not delayed behind the others of its cost
    tasks.sort(key=lambda t: (-t.cost, t.cell_index, t.seed_indices[0]))
    return tasks


def host_info() -> dict:
    from ..runtime import cpu_model

    cpu = cpu_model()
    return {"host": socket.gethostname(), "platform": platform.platform(), "cpu": cpu,
            "cores": cpu_cores(), "python": platform.python_version()}


def _one_line(e: BaseException) -> str:
    msg = " ".join(str(e).split()) or type(e).__name__
    return f"{type(e).__name__}: {msg}"


def run_sweep(config: str | Path | Mapping[str, Any] | Sweep, out_dir: str | Path,
              workers: Optional[int] = None, progress: bool = True,
              executor: Executor | str | None = None,
              executor_options: Optional[dict] = None,
              render: Optional[Callable[[Path], Path]] = None) -> SweepOutcome:
    """Run (or resume) a sweep into ``out_dir``; then ``render(out_dir)`` when given.

    ``workers``: worker processes (default: one per core; 0 runs the chunks in this process).
    ``executor``: an :class:`Executor`, or a registered name ("local", "inline", "dask", ...).
    ``render``: writes the directory's report and returns its path (``taichi-evac sweep`` passes
    :func:`taichi_evac.report.render.render_report`; the study layer never imports the report).
    Raises :class:`~taichi_evac.config.ConfigError` (one line) for a bad config or directory.
    """
    sweep = load_sweep(config)
    t0 = time.time()
    store = Store.open(out_dir, sweep)
    try:
        return _run(sweep, store, workers, progress, executor, render, executor_options or {}, t0)
    finally:
        store.close()


def _run(sweep: Sweep, store: Store, workers, progress, executor, render, executor_options, t0):
    done = store.done()
    runs_before = sum(1 for c, s in sweep.runs() if (c.cell_id, s) in done)
    cores = cpu_cores()
    if isinstance(executor, Executor):
        n_workers, threads = max(1, executor.workers), executor.threads_per_worker
    elif workers == 0 or executor == "inline":
        n_workers, threads = 1, cores
        executor = executor or "inline"
    else:
        n_workers = cores if workers is None else int(workers)
        if n_workers < 1:
            raise ValueError(f"workers: must be >= 0, got {workers}")
        threads = threads_for(n_workers, cores)
    # runs per batch, lowered until n_workers batches at once fit in memory (one-line error if
    # not even one run fits)
    chunk = budget.fit_chunk(auto_chunk(sweep, n_workers), [c.scenario for c in sweep.cells],
                             n_workers)
    tasks = plan_chunks(sweep, done, chunk, threads)

    session = f"{time.strftime('%Y%m%dT%H%M%S', time.localtime(t0))}-{os.getpid()}"
    record = {"id": session, "started": t0, "finished": None, "status": "running",
              "runs_before": runs_before, "runs_planned": sum(t.runs for t in tasks),
              "runs_computed": 0, "chunks_planned": len(tasks), "chunk_size": chunk,
              "errors": [], **host_info()}
    outcome = SweepOutcome(Path(store.root), sweep.n_runs, runs_before, 0)

    ex: Optional[Executor] = None
    bar = None
    try:
        if tasks:
            if not isinstance(executor, Executor):
                first = tasks[0].scenario
                # never more processes than chunks: each one compiles the kernels
                n_workers = min(n_workers, len(tasks))
                opts = dict(threads_per_worker=threads, arch=first.arch, precision=first.precision)
                if (executor or "local") != "inline":
                    opts["workers"] = n_workers
                opts.update(executor_options)
                ex = make_executor(executor or "local", **opts)
            else:
                ex = executor
            record.update(ex.describe())
            store.record_session(record)
            bar = _progress_bar(sweep, runs_before, progress)
            _drive(ex, tasks, sweep, store, session, record, outcome, bar)
            ex.close()
        record["status"] = "finished" if not outcome.failed_chunks else "finished with errors"
    except KeyboardInterrupt:
        outcome.interrupted = True
        record["status"] = "interrupted"
        if ex is not None:
            ex.close(cancel=True)
        raise
    finally:
        if bar is not None:
            bar.close()
        record["finished"] = time.time()
        outcome.wall_seconds = record["finished"] - t0
        if tasks or not store.sessions():
            store.record_session(record)
        if not outcome.interrupted:
            store.consolidate()
    if render is not None:
        outcome.report_path = render(store.root)
    return outcome


def _failed(task: ChunkTask, e: BaseException, cells: dict, outcome: SweepOutcome, record: dict,
            bar) -> None:
    err = f"{task.name} ({cells[task.cell_id].label}): {_one_line(e)}"
    outcome.failed_chunks.append((task.name, err))
    record["errors"].append(err)
    if bar is not None:
        bar.write(f"chunk failed: {err}", file=sys.stderr)


def _progress_bar(sweep: Sweep, runs_before: int, progress: bool):
    from tqdm.auto import tqdm

    # runs done, runs per second (never inverted to s/run) and the time left
    fmt = "{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} runs [{elapsed}<{remaining}, {rate_noinv_fmt}]"
    return tqdm(total=sweep.n_runs, initial=runs_before, unit="run", desc=sweep.name,
                disable=not progress, file=sys.stderr, dynamic_ncols=True, smoothing=0.1,
                bar_format=fmt)


def _drive(ex: Executor, tasks: list, sweep: Sweep, store: Store, session: str, record: dict,
           outcome: SweepOutcome, bar) -> None:
    """Keep a few chunks in flight; write each result the moment it arrives."""
    cells = {c.cell_id: c for c in sweep.cells}
    pending = deque(tasks)
    # a backend with its own queue (Dask's scheduler) takes every chunk at once
    window = getattr(ex, "max_in_flight", None) or max(1, ex.workers) + 1
    inflight: dict = {}
    retried: set = set()
    while pending or inflight:
        while pending and len(inflight) < window:
            task = pending.popleft()
            inflight[ex.submit(task)] = task
        fut = next(iter(ex.as_completed(list(inflight))))
        task = inflight.pop(fut)
        try:
            result = fut.result()
        except cf.BrokenExecutor as e:
            if task.name not in retried:  # its worker died (killed, out of memory): once more
                retried.add(task.name)
                pending.appendleft(task)
                continue
            _failed(task, e, cells, outcome, record, bar)
            continue
        except Exception as e:  # noqa: BLE001 - one failed chunk must not lose the others
            _failed(task, e, cells, outcome, record, bar)
            continue
        results = result if isinstance(result, list) else [result]
        for part in results:
            store.write_chunk(part, cells[part.task.cell_id], session)
            bad = int(sum(int(v) for v in part.violations)) if part.violations is not None else 0
            if bad:
                outcome.violations += bad
                if bar is not None:
                    bar.write(f"chunk {part.task.name} ({cells[part.task.cell_id].label}): {bad} "
                              "wall/obstacle violation(s): agents outside the walkable area or "
                              "in a square", file=sys.stderr)
        record["violations"] = outcome.violations
        result = results[-1]
        outcome.runs_computed += task.runs
        record["runs_computed"] = outcome.runs_computed
        record["last_chunk_at"] = result.finished_at
        rt = result.runtime
        record.setdefault("taichi", {"arch": rt.get("arch"), "precision": rt.get("precision"),
                                     "threads": rt.get("threads")})
        store.record_session(record)  # a killed sweep still says how far it got
        if bar is not None:
            bar.update(task.runs)
