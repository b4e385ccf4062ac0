"""Sweeps over scenarios: grid expansion (:mod:`.grid`), executors (:mod:`.executors`), the Parquet
store with resume (:mod:`.store`) and the runner (:mod:`.runner`).

    >>> from taichi_evac.study import run_sweep
    >>> run_sweep("configs/quick.toml", "out/quick")            # doctest: +SKIP
"""
from .backends import available_executors, make_executor, register_executor
from .executors import Executor, InlineExecutor, LocalExecutor
from .grid import Cell, Sweep, load_sweep, parse_sweep
from .results import ChunkResult, ChunkTask, run_chunk
from .runner import SweepOutcome, plan_chunks, run_sweep
from .store import Store, StoreError

__all__ = ["Cell", "Sweep", "load_sweep", "parse_sweep", "ChunkTask", "ChunkResult", "run_chunk",
           "Executor", "LocalExecutor", "InlineExecutor", "register_executor", "make_executor",
           "available_executors", "Store", "StoreError", "run_sweep", "plan_chunks", "SweepOutcome"]
