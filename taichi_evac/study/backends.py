"""The executors by name: ``run_sweep(executor=NAME)`` and ``taichi-evac sweep --executor NAME``.

"local" and "inline" are :mod:`.executors`; "dask" is :mod:`.dask_executor`, imported only when
asked for (``import taichi_evac`` never imports Dask); another backend is one
:func:`register_executor` call.
"""
from __future__ import annotations

from typing import Callable

from .executors import Executor, InlineExecutor, LocalExecutor

DASK_INSTALL = "pip install 'taichi-evac[dask]'"


def _dask_executor(**options) -> Executor:
    """The "dask" executor (:mod:`.dask_executor`), imported only when asked for: ``import
    taichi_evac`` never imports Dask. Runs one Taichi thread per worker unless ``worker_threads``."""
    try:
        from .dask_executor import DaskExecutor
    except ModuleNotFoundError as e:
        if (e.name or "").split(".")[0] in ("dask", "distributed"):
            raise RuntimeError(f"executor 'dask' needs Dask distributed: {DASK_INSTALL}") from None
        raise
    options.pop("threads_per_worker", None)  # the runner's share of this machine's cores
    return DaskExecutor(threads_per_worker=options.pop("worker_threads", 1), **options)


_REGISTRY: dict = {"local": LocalExecutor, "inline": InlineExecutor, "dask": _dask_executor}


def register_executor(name: str, factory: Callable[..., Executor]) -> None:
    """Make ``factory(workers=..., threads_per_worker=..., arch=..., precision=..., **options)``
    available to :func:`make_executor` (and to ``run_sweep(executor=name)``)."""
    _REGISTRY[name] = factory


def available_executors() -> tuple:
    return tuple(_REGISTRY)


def make_executor(name: str = "local", **options) -> Executor:
    if name not in _REGISTRY:
        raise ValueError(f"executor: unknown {name!r}; available: {', '.join(_REGISTRY)}")
    return _REGISTRY[name](**options)
