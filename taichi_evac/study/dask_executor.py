"""Run a sweep's chunks on a Dask cluster.

>>> run_sweep("configs/paper.toml", "out/paper", executor="dask",
...           executor_options={"scheduler": "tcp://10.0.0.5:8786"})       # doctest: +SKIP

:class:`DaskExecutor` is an :class:`~taichi_evac.study.executors.Executor` registered as ``"dask"``.
It connects to an existing cluster (a scheduler address ``tcp://HOST:PORT``, a ``Cluster`` object such
as dask-jobqueue's ``SLURMCluster``, or a ``Client``), or starts a local cluster of K worker processes
on loopback. Workers run the same :func:`~taichi_evac.study.results.run_chunk` as the local executor
and send back a picklable ``ChunkResult``; the parent alone writes the store, so resume and atomic
writes are the local ones.

- Each worker process initialises Taichi once (:class:`TaichiRuntimePlugin`), one Taichi thread per
  worker by default, with the offline cache in a folder per worker (``<host>-<worker name>``).
- Every chunk is one Dask task (``pure=False``, a readable unique key). A worker that dies mid-chunk
  loses it to the scheduler, which runs it again elsewhere; the parent writes each chunk once, when its
  future finishes (and the store keeps one row per (cell, seed) anyway).
- All chunks are submitted at once, largest first: the scheduler keeps the queue (so an adaptive
  cluster sees the demand and scales) and hands tasks out as workers free up.

This module imports ``distributed``; :mod:`taichi_evac.study.executors` imports it only when the
``"dask"`` executor is asked for, so ``import taichi_evac`` never imports Dask.
"""
from __future__ import annotations

import asyncio
import concurrent.futures as cf
import dataclasses
import logging
import os
import re
import signal
import socket
import threading
import uuid
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional

import distributed
from distributed.diagnostics.plugin import WorkerPlugin

from .executors import Executor, cpu_cores
from .results import ChunkResult, ChunkTask, run_chunk

#: ``tcp://HOST:PORT`` (or ``tls://``); HOST a name, an IPv4 address or a bracketed IPv6 address.
SCHEDULER_ADDRESS = re.compile(r"^(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(\d{1,5})$")

_taichi_thread: Optional[cf.ThreadPoolExecutor] = None
_taichi_thread_lock = threading.Lock()


def taichi_thread() -> cf.ThreadPoolExecutor:
    """The one thread of this process that initialises Taichi and runs every chunk.

    Taichi's LLVM backend compiles only on the thread that called ``ti.init`` (seen with 1.7.4 on a
    worker with two Dask threads: ``Assertion failure: std::this_thread::get_id() ==
    main_thread_id_``), and one runtime must not run two chunks at once: whatever the worker's
    Dask threads, its chunks queue here, one at a time.
    """
    global _taichi_thread
    with _taichi_thread_lock:
        if _taichi_thread is None:
            _taichi_thread = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="taichi-evac")
        return _taichi_thread


def check_scheduler_address(address: str, what: str = "scheduler") -> str:
    """``address`` if it reads ``tcp://HOST:PORT`` (or ``tls://``), else a one-line ValueError."""
    m = SCHEDULER_ADDRESS.match(str(address).strip())
    if not m or not 1 <= int(m.group(3)) <= 65535:
        raise ValueError(f"{what}: expected tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786), got {address!r}")
    return str(address).strip()


def default_cache_root() -> Optional[str]:
    """Where a local cluster keeps its workers' Taichi offline caches between sweeps."""
    env = os.environ.get("TAICHI_EVAC_CACHE")
    if env:
        return env
    try:
        return str(Path.home() / ".cache" / "taichi-evac" / "dask")
    except RuntimeError:  # no home directory: each worker's scratch folder
        return None


def _safe(name: Any) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(name)) or "worker"


class TaichiRuntimePlugin(WorkerPlugin):
    """Initialises Taichi once in each worker process, on the thread that will run its chunks.

    The offline cache goes to ``<root>/<host>-<worker name>``: ``root`` is ``cache_dir`` if given,
    else the worker's own ``TAICHI_EVAC_CACHE``, else the worker's ``local_directory`` (node-local
    scratch on a batch cluster). A restarted worker keeps its name, hence its compiled kernels.
    """

    name = "taichi-evac-runtime"
    idempotent = False  # a new sweep may ask for another precision: replace the old plugin

    def __init__(self, arch: str = "cpu", precision: str = "f64", threads: Optional[int] = 1,
                 cache_dir: Optional[str] = None, ignore_sigint: bool = False):
        self.arch = arch
        self.precision = precision
        self.threads = threads
        self.cache_dir = cache_dir
        self.ignore_sigint = ignore_sigint

    def cache_folder(self, worker) -> str:
        root = self.cache_dir or os.environ.get("TAICHI_EVAC_CACHE") or worker.local_directory
        return os.path.join(root, f"{_safe(socket.gethostname())}-{_safe(worker.name)}")

    async def setup(self, worker) -> None:
        os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
        if self.ignore_sigint and threading.current_thread() is threading.main_thread():
            # a local cluster's workers share the terminal: Ctrl-C is for the parent, which stops them
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        folder = self.cache_folder(worker)
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError:
            folder = os.path.join(worker.local_directory, "taichi-cache")
            os.makedirs(folder, exist_ok=True)
        os.environ["TAICHI_EVAC_CACHE"] = folder  # read by runtime.ensure
        await asyncio.wrap_future(taichi_thread().submit(_ensure_runtime, self.arch,
                                                         self.precision, self.threads))


def _ensure_runtime(arch: str, precision: str, threads: Optional[int]) -> dict:
    from .. import runtime

    runtime.ensure(arch, precision, threads)
    return runtime.describe()


def run_chunk_on_worker(task: ChunkTask) -> ChunkResult:
    """:func:`run_chunk` on this process's Taichi thread (see :func:`taichi_thread`)."""
    return taichi_thread().submit(run_chunk, task).result()


class DaskExecutor(Executor):
    """Chunks as tasks on a Dask cluster: an existing one, or a local one on 127.0.0.1.

    ``scheduler``: ``"tcp://HOST:PORT"``, a ``distributed.Client`` or a ``Cluster`` object (e.g.
    ``SLURMCluster``); None starts ``LocalCluster(n_workers=workers, threads_per_worker=1,
    processes=True)`` on loopback (``workers`` default: one per core) and closes it at the end.
    ``threads_per_worker``: Taichi CPU threads in each worker (1). ``retries``: how many more times a
    chunk that raised is tried (a chunk whose worker died is re-run by the scheduler regardless).
    ``cache_dir``: root of the per-worker offline caches (see :class:`TaichiRuntimePlugin`).
    """

    name = "dask"
    #: keep every chunk submitted: the scheduler queues them (the runner reads this)
    max_in_flight = 1 << 30
    #: what each task runs (a test wraps it to hold one chunk until its worker is killed)
    chunk_function = staticmethod(run_chunk_on_worker)

    def __init__(self, scheduler: Any = None, workers: Optional[int] = None,
                 threads_per_worker: Optional[int] = 1, arch: str = "cpu", precision: str = "f64",
                 retries: int = 2, cache_dir: Optional[str] = None, connect_timeout: float = 30.0,
                 local_directory: Optional[str] = None):
        threads = 1 if threads_per_worker is None else int(threads_per_worker)
        if threads < 1:
            raise ValueError(f"threads_per_worker: must be >= 1, got {threads_per_worker}")
        self.retries = int(retries)
        self._cluster = None  # owned: closed by close()
        self._client: Optional[distributed.Client] = None
        self._own_client = True
        self._closed = False
        self._pending: set = set()
        self._ready: list = []  # finished futures not asked for yet
        local = scheduler is None
        if local:
            workers = cpu_cores() if workers is None else int(workers)
            if workers < 1:
                raise ValueError(f"workers: a local Dask cluster needs >= 1 worker, got {workers}")
            self._cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, silence_logs=logging.ERROR, local_directory=local_directory)
            try:
                self._client = distributed.Client(self._cluster, set_as_default=False)
            except BaseException:
                self._cluster.close()
                raise
            if cache_dir is None:
                cache_dir = default_cache_root()
        elif isinstance(scheduler, distributed.Client):
            self._client, self._own_client = scheduler, False
        elif isinstance(scheduler, str):
            address = check_scheduler_address(scheduler)
            try:
                self._client = distributed.Client(address, timeout=connect_timeout,
                                                  set_as_default=False)
            except (OSError, asyncio.TimeoutError) as e:
                raise OSError(f"scheduler {address}: cannot connect ({' '.join(str(e).split())})") from None
        else:  # a Cluster object (LocalCluster, SLURMCluster, ...): not ours to close
            self._client = distributed.Client(scheduler, set_as_default=False)
        self.local = local
        try:
            self._client.register_plugin(TaichiRuntimePlugin(arch, precision, threads, cache_dir,
                                                             ignore_sigint=local))
        except BaseException:
            self.close()
            raise
        self._completed = distributed.as_completed(loop=self._client.loop)
        connected = self._worker_count()
        super().__init__(workers if local else connected, threads)

    @property
    def client(self) -> distributed.Client:
        return self._client

    @property
    def scheduler_address(self) -> str:
        return self._client.scheduler.address

    def _worker_count(self) -> int:
        """Worker processes connected now (a batch cluster may have none yet); each runs one chunk
        at a time, whatever its Dask threads."""
        try:
            info = self._client.scheduler_info(n_workers=-1)
        except TypeError:  # older distributed: no n_workers argument
            info = self._client.scheduler_info()
        return len(info.get("workers", {}))

    def submit(self, task: ChunkTask):
        if task.threads != self.threads_per_worker:  # as the plugin initialised it: no re-init
            task = dataclasses.replace(task, threads=self.threads_per_worker)
        key = f"taichi-evac-{task.name}-{uuid.uuid4().hex[:8]}"
        fut = self._client.submit(self.chunk_function, task, key=key, pure=False,
                                  retries=self.retries)
        self._pending.add(fut)
        self._completed.add(fut)
        return fut

    def as_completed(self, futures: Iterable[Any]) -> Iterator[Any]:
        wanted = set(futures)
        while wanted:
            for i, fut in enumerate(self._ready):
                if fut in wanted:
                    del self._ready[i]
                    break
            else:
                fut = next(self._completed, None)  # blocks until one of ours finishes
                if fut is None:
                    return
                self._pending.discard(fut)
                if fut not in wanted:
                    self._ready.append(fut)
                    continue
            wanted.discard(fut)
            yield fut

    def close(self, cancel: bool = False) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._client is not None and self._pending and (cancel or self._own_client):
                self._client.cancel(list(self._pending), force=True)
            self._pending.clear()
        finally:
            try:
                if self._client is not None and self._own_client:
                    self._client.close()
            finally:
                if self._cluster is not None:
                    self._cluster.close()

    def describe(self) -> dict:
        d = super().describe()
        d.update({"scheduler": self.scheduler_address if self._client is not None else None,
                  "cluster": "local" if self.local else "remote",
                  "dask": distributed.__version__})
        if not self.local:
            d["workers"] = self._worker_count()
        return d
