"""Where the chunks of a sweep run: a small interface and its local implementations.

An :class:`Executor` has three verbs: ``submit(task) -> future``, ``as_completed(futures)`` and
``close()``. The runner uses nothing else, so another backend (a Dask cluster) is one more
subclass registered with :func:`taichi_evac.study.backends.register_executor`; its workers call the same
:func:`taichi_evac.study.results.run_chunk` and send back a picklable
:class:`~taichi_evac.study.results.ChunkResult`; only the parent process writes the store.

:class:`LocalExecutor` uses a process pool with the ``spawn`` start method: a process forked after
``ti.init`` deadlocks, and spawning keeps the workers independent of what the parent initialised.
Each worker initialises Taichi once (:func:`taichi_evac.runtime.ensure`) with
``threads = max(1, cores // workers)`` so that the workers together use every core once.

A new backend is a subclass and one registration, e.g. (a sketch)::

    class DaskExecutor(Executor):
        name = "dask"

        def __init__(self, address=None, threads_per_worker=None, **_ignored):
            from dask.distributed import Client
            self.client = Client(address)
            super().__init__(len(self.client.scheduler_info()["workers"]), threads_per_worker)

        def submit(self, task):
            return self.client.submit(run_chunk, task, pure=False)

        def as_completed(self, futures):
            from dask.distributed import as_completed
            return as_completed(list(futures))

        def close(self, cancel=False):
            self.client.close()

    register_executor("dask", DaskExecutor)   # run_sweep(cfg, out, executor="dask",
                                              #           executor_options={"address": ...})

The runner keeps about ``workers + 1`` chunks in flight and writes each result as it arrives; a
future that raises ``concurrent.futures.BrokenExecutor`` (its worker died) is retried once.
"""
from __future__ import annotations

import abc
import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import threading
import time
from typing import Any, Iterable, Iterator, Optional

from .results import ChunkTask, run_chunk


def cpu_cores() -> int:
    """Cores this process may use (the affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def threads_for(workers: int, cores: Optional[int] = None) -> int:
    """Taichi CPU threads per worker so that ``workers`` processes share the cores."""
    cores = cpu_cores() if cores is None else cores
    return max(1, cores // max(1, workers))


class Executor(abc.ABC):
    """Runs :class:`ChunkTask` s somewhere and hands back their results."""

    #: registry name ("local", "inline", "dask", ...)
    name: str = "abstract"

    def __init__(self, workers: int, threads_per_worker: Optional[int]):
        self.workers = workers
        self.threads_per_worker = threads_per_worker

    @abc.abstractmethod
    def submit(self, task: ChunkTask) -> Any:
        """Start ``task``; return a future whose ``result()`` is a ChunkResult (or raises)."""

    def as_completed(self, futures: Iterable[Any]) -> Iterator[Any]:
        """Yield the futures as they finish (override for futures of another library)."""
        return cf.as_completed(list(futures))

    @abc.abstractmethod
    def close(self, cancel: bool = False) -> None:
        """Release the workers; with ``cancel``, drop queued tasks and stop running ones now."""

    def describe(self) -> dict:
        return {"executor": self.name, "workers": self.workers,
                "threads_per_worker": self.threads_per_worker, "cores": cpu_cores()}

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(cancel=exc_type is not None)


def _watch_parent(parent_pid: int, period: float = 1.0) -> None:
    """End this worker when the parent is gone (killed with SIGKILL, it cannot tell us)."""
    while True:
        time.sleep(period)
        if os.getppid() != parent_pid:
            os._exit(1)


def _init_worker(parent_pid: int, arch: str, precision: str, threads: Optional[int]) -> None:
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    # Ctrl-C reaches the whole process group: the parent alone handles it (and stops us)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    from .. import runtime

    runtime.ensure(arch, precision, threads)  # once per worker; chunks reuse it


class LocalExecutor(Executor):
    """A pool of spawned worker processes on this machine."""

    name = "local"

    def __init__(self, workers: Optional[int] = None, threads_per_worker: Optional[int] = None,
                 arch: str = "cpu", precision: str = "f64", cores: Optional[int] = None):
        cores = cpu_cores() if cores is None else cores
        workers = cores if workers is None else int(workers)
        if workers < 1:
            raise ValueError(f"workers: must be >= 1, got {workers}")
        threads = threads_for(workers, cores) if threads_per_worker is None else threads_per_worker
        super().__init__(workers, threads)
        self._initargs = (os.getpid(), arch, precision, threads)
        self._pool = self._new_pool()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                      initializer=_init_worker, initargs=self._initargs)

    def submit(self, task: ChunkTask):
        try:
            return self._pool.submit(run_chunk, task)
        except cf.BrokenExecutor:
            # a worker died (killed, out of memory, crashed): its chunks fail, the sweep goes on
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            return self._pool.submit(run_chunk, task)

    def close(self, cancel: bool = False) -> None:
        if cancel:
            procs = list(getattr(self._pool, "_processes", {}).values())
            self._pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # a running chunk would otherwise finish first
                if p.is_alive():
                    p.terminate()
            for p in procs:
                p.join(timeout=5)
        else:
            self._pool.shutdown(wait=True)


class InlineExecutor(Executor):
    """Runs each chunk at once in this process (``--workers 0``): for debugging and tiny sweeps."""

    name = "inline"

    def __init__(self, threads_per_worker: Optional[int] = None, **_ignored):
        super().__init__(0, threads_per_worker)

    def submit(self, task: ChunkTask):
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(run_chunk(task))
        except BaseException as e:  # noqa: BLE001 - delivered through the future like a pool does
            if isinstance(e, KeyboardInterrupt):
                raise
            fut.set_exception(e)
        return fut

    def close(self, cancel: bool = False) -> None:
        pass

    def describe(self) -> dict:
        d = super().describe()
        d["workers"] = 1
        return d
