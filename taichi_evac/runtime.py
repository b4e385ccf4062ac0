"""The one place Taichi is initialised.

Nothing in the package calls ``ti.init`` at import. :func:`ensure` is called by the simulator before
any kernel runs; it is safe to call many times and re-initialises only when the requested
(arch, precision, threads) differ from what is running. Kernels are written against the default
float type, so the precision of a whole process is chosen here: ``f32`` or ``f64``.

Worker processes must be *spawned*, never forked after ``ti.init`` (a forked Taichi runtime
deadlocks): see :mod:`taichi_evac.study.executors`.
"""
from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass
from typing import Optional

import numpy as np

ARCHES = ("cpu", "cuda", "gpu", "vulkan", "metal")
PRECISIONS = ("f32", "f64")


@dataclass(frozen=True)
class RuntimeConfig:
    arch: str = "cpu"
    precision: str = "f64"
    threads: Optional[int] = None  # CPU threads; None = all cores


_current: Optional[RuntimeConfig] = None

# Read by the kernels at compile time (``ti.loop_config(serialize=runtime.SERIAL)``); set by
# :func:`ensure` before ``ti.init``, and ``ti.reset`` makes every kernel compile again when they
# change. A parallel loop on the CPU is a hand-off to Taichi's thread pool and back (condition
# variables), measured at 100-150 µs per loop on a 2-core VM whatever the loop's size: 24 loops a
# step cost more than the step's arithmetic at small batches. Serial and parallel loops compute
# every item the same way, so results do not depend on these flags.
SERIAL = False  # every loop serial: the CPU with one thread (no hand-off at all)
SERIAL_SMALL = False  # loops over a few thousand cheap items serial: the CPU, any thread count
# RUN_BLOCK. A loop with one heavy item per run (`for b in range(B)`) sets block_dim=1, and
# ensure() turns off Taichi's make_cpu_multithreading_loop pass: with it, Taichi 1.7.4 cuts a
# loop into one chunk per thread, then its adaptive block size (>= 512 items) puts all the chunks
# of a loop of fewer than 1024 items into one block, run by one thread (measured: a loop of 128
# heavy items took as long on two threads as on one; without the pass, half as long). On a GPU
# such a loop is B threads, far from filling the device: correct, not tuned (no GPU was at hand).
RUN_BLOCK = None
#: bumped at every ti.init: launch contexts cached before it are stale (kernels/launch.py)
GENERATION = 0
CACHE_TAG = "taichi-evac-1"  # our offline-cache folder: change it with the options in ensure()


@contextlib.contextmanager
def serial_compilation(on: bool = True):
    """Within this block, kernels compile with every loop serial (SERIAL), whatever the thread
    count: kernels/launch.py compiles a serial twin of each kernel for batches of one run."""
    global SERIAL
    if not on:
        yield
        return
    saved = SERIAL
    SERIAL = True
    try:
        yield
    finally:
        SERIAL = saved


def numpy_dtype(precision: str) -> type:
    return np.float32 if precision == "f32" else np.float64


def ensure(arch: str = "cpu", precision: str = "f64", threads: Optional[int] = None) -> RuntimeConfig:
    """Initialise Taichi for (arch, precision, threads) unless it already runs so."""
    global _current, SERIAL, SERIAL_SMALL, RUN_BLOCK, GENERATION
    if arch not in ARCHES:
        raise ValueError(f"arch: unknown value {arch!r}; allowed: {', '.join(ARCHES)}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision: unknown value {precision!r}; allowed: f32, f64")
    if threads is not None and int(threads) <= 0:
        raise ValueError(f"threads: must be a positive integer, got {threads!r}")
    want = RuntimeConfig(arch, precision, None if threads is None else int(threads))
    if _current == want:
        return want
    # Taichi prints a banner at import and a line at init on stdout; keep stdout for results
    # (`taichi-evac run --json` prints exactly one JSON object there).
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
    import taichi as ti

    if _current is not None:
        ti.reset()
    kwargs = dict(
        arch=getattr(ti, arch),
        default_fp=ti.f32 if precision == "f32" else ti.f64,
        default_ip=ti.i32,
        offline_cache=True,
        # Taichi's default fast-math stays on: it lets LLVM vectorise the serial inner sums
        # (measured 6-14x on the KDE and ∇U∗ρ gathers). The compiled code is the same for every
        # thread, so results stay independent of thread count and batch; they differ from the
        # NumPy reference by ulps, and NaN is detected on the host (Simulator.nonfinite).
        fast_math=True,
        log_level=ti.WARN,
    )
    # Taichi's offline-cache key leaves out some compile options (make_cpu_multithreading_loop
    # among them), so kernels cached under other options would be loaded as they are: ours live
    # in a folder of their own, named after the options set here
    from taichi._lib import core as _ti_core

    root = os.environ.get("TAICHI_EVAC_CACHE") or _ti_core.CompileConfig().offline_cache_file_path
    kwargs["offline_cache_file_path"] = os.path.join(root, CACHE_TAG)
    if arch == "cpu" and want.threads is not None:
        kwargs["cpu_max_num_threads"] = want.threads
    if arch == "cpu":
        kwargs["make_cpu_multithreading_loop"] = False  # see RUN_BLOCK above
    RUN_BLOCK = 1 if arch == "cpu" else None
    SERIAL = arch == "cpu" and (want.threads or os.cpu_count() or 1) == 1
    SERIAL_SMALL = arch == "cpu"
    with contextlib.redirect_stdout(sys.stderr):
        ti.init(**kwargs)
    GENERATION += 1
    _current = want
    return want


def current() -> Optional[RuntimeConfig]:
    """The running configuration, or None before the first :func:`ensure`."""
    return _current


def describe() -> dict:
    """Arch, precision and threads as plain values (for provenance records)."""
    c = _current
    if c is None:
        return {"arch": None, "precision": None, "threads": None}
    return {"arch": c.arch, "precision": c.precision, "threads": c.threads or os.cpu_count()}


def cpu_model() -> str:
    """The CPU's model name (for provenance and benchmark records)."""
    import platform

    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
