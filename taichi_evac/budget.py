"""Memory budget: what a batch will allocate, estimated from its sizes before anything is.

A batch's memory grows with B × (the step's arrays: :mod:`taichi_evac.model`'s ``SHAPES`` tables
and those of the array parts the scenario's controller declares, which the controllers' registry
records in :mod:`taichi_evac.plugins`; the error curve (B, K+1)) plus its plan's tables, once (the
grid's G² tables and, on a plan whose paths bend, the visibility graph of its corners:
geometry.Layout). :func:`estimate` adds these up from the scenario's sizes alone, without
building anything; :func:`check` refuses, in one line naming the key to lower, a batch that
needs more than :func:`memory_limit`: the machine's available memory times :data:`SAFETY`, or
the environment variable ``TAICHI_EVAC_MEMORY_LIMIT`` (bytes, or with a unit: ``8GiB``, ``500MB``).

The simulator (Simulator.__init__), the config loader and the sweep planner call it before they
allocate; ``taichi-evac run`` cuts a large ``--runs`` into batches that fit (:func:`max_batch`).
The estimate is of the arrays' bytes; Python's and Taichi's own overhead (compiled kernels, the
interpreter: a few hundred MiB) is not in it, hence the safety fraction.
"""
from __future__ import annotations

import functools
import math
import os
import re
from dataclasses import dataclass, field, replace

from . import plugins
from .model import ControlArrays, Dims, ModelArrays, OutputArrays, ScratchArrays, StateArrays

#: the share of the available memory a batch may take (the rest: the interpreter, Taichi, others)
SAFETY = 0.8
ENV_LIMIT = "TAICHI_EVAC_MEMORY_LIMIT"
#: runs per batch of ``taichi-evac run`` at most (environment: TAICHI_EVAC_RUN_BATCH): beyond a
#: few hundred runs a batch gains little speed per run (taichi-evac bench) and only holds memory
RUN_BATCH = 512
ENV_RUN_BATCH = "TAICHI_EVAC_RUN_BATCH"
#: plans with more vertices than this are simplified at the grid's resolution (geometry.Layout):
#: the step's wall loops and the visibility graph grow with the vertex count, and detail finer
#: than a grid cell changes neither the walkable cells nor, much, the paths
PLAN_VERTICES = 1000
#: bytes a shapely LineString takes (measured with shapely 2 on CPython 3.11: ~265 bytes with its
#: GEOS geometry) plus its coordinates and the distance tables' entries: the visibility graph
#: builds one per pair of points it tests
_SEGMENT_BYTES = 265 + 32 + 1 + 3 * 8
_PAD = 32  # N is padded to a multiple of this (kernels/fields.py PAD)
#: the baseline controllers, which allocate no arrays of their own (controllers/baselines.py)
_NO_ARRAYS = ("naive", "none")
_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9,
          "gb": 10**9, "t": 10**12, "tb": 10**12, "kib": 2**10, "mib": 2**20, "gib": 2**30,
          "tib": 2**40}


class BudgetError(ValueError):
    """A batch needs more memory than the limit; the message is one line that names the key."""


@dataclass(frozen=True)
class Estimate:
    """Bytes by part: ``workspace`` (the Simulator's arrays, B-fold), ``curve`` (the error curve
    and its host copies, B × (K+1)), ``host`` (tables built on the host while the workspace is
    filled, then freed), ``plan`` (geometry.Layout's tables, once), ``snapshots``."""

    parts: dict = field(default_factory=dict)

    @property
    def total(self) -> int:
        return int(sum(self.parts.values()))

    @property
    def workspace(self) -> int:
        return int(self.parts.get("workspace", 0))


def fmt_bytes(n: float) -> str:
    """1.5 GiB, 300 MiB, 72.8 TiB: two or three significant digits."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            v = n / size
            return f"{v:.3g} {unit}" if v < 1000 else f"{v:.0f} {unit}"
    return f"{int(n)} B"


def parse_bytes(text: str) -> int:
    """'8GiB', '500 MB', '1e9' -> bytes."""
    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*([A-Za-z]*)\s*", str(text))
    unit = m.group(2).lower() if m else None
    if m is None or unit not in _UNITS:
        raise BudgetError(f"{ENV_LIMIT}: expected bytes or a size like 8GiB or 500MB, got "
                          f"{text!r}")
    try:
        value = float(m.group(1)) * _UNITS[unit]
    except ValueError:
        raise BudgetError(f"{ENV_LIMIT}: expected bytes or a size like 8GiB, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise BudgetError(f"{ENV_LIMIT}: must be a positive size, got {text!r}")
    return int(value)


def available_memory() -> int:
    """The machine's available memory (MemAvailable of /proc/meminfo, else its physical memory)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 16 * 2**30  # unknown: a modest machine


def memory_limit() -> int:
    """Bytes a batch may take: ``TAICHI_EVAC_MEMORY_LIMIT``, else SAFETY × available memory."""
    given = os.environ.get(ENV_LIMIT)
    if given:
        return parse_bytes(given)
    return int(SAFETY * available_memory())


# -- the sizes ------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def plan_vertices(geometry) -> int:
    """Vertices of a plan's walkable area and static obstacles (4: the unit square)."""
    if not geometry.walkable:
        return 4
    import shapely

    n = 0
    for wkt in (geometry.walkable, *geometry.obstacles):
        try:
            n += int(shapely.get_num_coordinates(shapely.from_wkt(wkt)))
        except Exception:  # noqa: BLE001 - a bad WKT gets its own message from geometry.py
            pass
    return max(n, 4)


@functools.lru_cache(maxsize=64)
def _moving_edges(geometry) -> int:
    import shapely

    most = 0
    for mo in geometry.moving:
        try:
            most = max(most, int(shapely.get_num_coordinates(shapely.from_wkt(mo.polygon))))
        except Exception:  # noqa: BLE001
            pass
    return most


def dims(scenario, batch: int = 1, vertices: int | None = None) -> Dims:
    """The batch's Dims from the scenario alone (no plan built): E is the plan's vertex count,
    capped at PLAN_VERTICES (larger plans are simplified)."""
    s = scenario
    V = plan_vertices(s.geometry) if vertices is None else int(vertices)
    square = 4 if s.setup != "none" else 0
    return Dims(B=int(batch), N=int(s.humans), Np=-(-int(s.humans) // _PAD) * _PAD,
                n=int(s.robots), L=max(1, s.n_obstacles),
                P=max(1, square, _moving_edges(s.geometry)), G=int(s.grid),
                M=int(s.gains.rbf_lattice) ** 2, E=min(V, PLAN_VERTICES),
                S=len(s.safe_locations), K=int(s.steps), R=int(s.gains.rbf_lattice),
                F=_fft_size(int(s.grid)))


def _size(d: Dims, spec: str) -> int:
    return math.prod(d.shape(spec))


def _fft_size(G: int) -> int:
    return max(2, 1 << max(0, (2 * G - 2).bit_length()))  # kernels/fft.py fft_size


def plan_bytes(G: int, vertices: int, safe: int, routes: bool) -> int:
    """geometry.Layout's tables: the grid's (G, G) tables (mask, cell centres, reference points,
    routes, distances: about 15 + S float64 a cell, with their temporaries) and, when routes
    bend, the visibility graph: a segment per pair of its V + S points and per (cell, point)."""
    cells = G * G * (15 + safe) * 8
    if not routes:
        return cells
    pts = vertices + safe
    return cells + (pts * pts + G * G * pts) * _SEGMENT_BYTES


def estimate(scenario, batch: int = 1, snapshots: int = 0, vertices: int | None = None) -> Estimate:
    """What a Simulator of `batch` runs of `scenario` allocates, by part (bytes)."""
    s = scenario
    d = dims(s, batch, vertices)
    f = 4 if s.precision == "f32" else 8
    B, G, N, n = d.B, d.G, d.N, d.n
    ws = 0
    for cls in (ModelArrays, StateArrays, ControlArrays, OutputArrays, ScratchArrays):
        for name, spec in cls.SHAPES.items():
            if name == "l2":
                continue  # the error curve: its own part
            ws += _size(d, spec) * (4 if name in cls.INT else f)
    ws += B * G * G * 8  # each run's ρ*, kept in float64 for the results (rho_star_np)
    host = B * G * G * 3 * 8  # ρ*'s and ∇ρ*'s per-run tables, float64, before the workspace's copy
    ctrl = s.controller
    parts = plugins.controller_parts(ctrl)  # its declared parts (controllers.register(parts=))
    for part in parts.values():
        for name, spec in part.SHAPES.items():
            ws += _size(d, spec) * (4 if name in part.INT else f)
    # The paper's direction controller's arrays, until controllers/paper.py declares them as a
    # part (PaperArrays: then counted above, and this estimate goes): for the controllers that
    # run it (paper*) and, as much, for one that declares no part and is no baseline
    paper = set(plugins.controller_parts("paper").values())
    guess = not paper and (ctrl.startswith("paper") or (not parts and ctrl not in _NO_ARRAYS))
    L, P = int(s.gains.rbf_lattice), _fft_size(G)
    if guess:
        # 12 grid vectors (controllers/paper.py), RBF rows, and ∇U∗ρ by FFT (kernels/fft.py:
        # (B, P, P, 2) and (B, G, P, 2))
        ws += f * B * (12 * G * G + 2 * G + 5 * L * G + P * P * 2 + G * P * 2 + 8 + n) + f * P * 2
        ws += 4 * B * n
    if guess or (paper and paper <= set(parts.values())):
        # its per-run ∇U tables and spectra, built in float64 first
        host += 8 * B * ((2 * G - 1) ** 2 * 2 + P * P * 2)
    # the initial state, drawn per run in float64 (state.py), then copied in
    host += B * 8 * (4 * N + 5 * n + d.L * (13 + 8 * d.P) + 2 * d.M)
    # the error curve: l2 (B, K+1) in the workspace, and the result's float64 copy (+ the
    # non-finite check's), and the times (K+1)
    curve = B * (d.K + 1) * (2 * f + 8) + 8 * (d.K + 1)
    snap = int(snapshots) * B * 8 * (4 * N + 3 * n + 5 * G * G + 2 * d.L)
    # the visibility graph with a corner per vertex (at most); a plan of more than PLAN_VERTICES
    # is simplified first, to a count known only then: geometry.Layout checks it (check_plan)
    V = plan_vertices(s.geometry) if vertices is None else int(vertices)
    plan = plan_bytes(G, V if V <= PLAN_VERTICES else 0, d.S, bool(s.geometry.walkable))
    return Estimate({"workspace": ws, "curve": curve, "host": host, "plan": plan,
                     "snapshots": snap})


# -- refusals ------------------------------------------------------------------------------------
def _one_run(scenario, snapshots: int, vertices=None) -> int:
    return estimate(scenario, 1, snapshots, vertices).total


def _largest(fits, lo: int, hi: int) -> int:
    """The largest k in [lo, hi] with fits(k), fits(lo) true and fits monotone (lo if none)."""
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


def _round_down(x: float) -> str:
    """Two significant digits, rounded down: 1537 -> 1500."""
    if x < 100:
        return f"{int(x)}"
    e = 10 ** (int(math.log10(x)) - 1)
    return f"{int(x // e * e)}"


def _blame(scenario, snapshots: int, limit: int) -> str:
    """The one-line refusal of a single run: the key whose lowering helps most, and how far."""
    s = scenario
    base = type(s)()  # the defaults
    one = _one_run(s, snapshots)
    V = plan_vertices(s.geometry)
    # each key lowered to its default (the plan: to the unit square's 4 vertices)
    candidates = {}
    for key in ("grid", "humans", "robots"):
        if getattr(s, key) > getattr(base, key):
            candidates[key] = _one_run(replace(s, **{key: getattr(base, key)}), snapshots)
    if s.steps > base.steps:
        candidates["T"] = _one_run(replace(s, T=base.steps * s.dt), snapshots)
    if s.geometry.walkable and 4 < V <= PLAN_VERTICES:
        candidates["geometry.walkable"] = _one_run(s, snapshots, vertices=4)
    if snapshots:
        candidates["snapshots"] = _one_run(s, 0)
    key = min(candidates, key=candidates.get) if candidates else None
    need, lim = fmt_bytes(one), fmt_bytes(limit)
    if key == "grid":
        fit = _largest(lambda g: _one_run(replace(s, grid=g), snapshots) <= limit, 1, s.grid)
        return (f"grid: {s.grid} cells a side needs about {need} for one run (limit {lim}); "
                f"at most ~{_round_down(fit)} fit")
    if key in ("humans", "robots"):
        fit = _largest(lambda k: _one_run(replace(s, **{key: k}), snapshots) <= limit, 1,
                       getattr(s, key))
        return (f"{key}: {getattr(s, key)} {key} need about {need} for one run (limit {lim}); "
                f"at most ~{_round_down(fit)} fit")
    if key == "T":
        fit = _largest(lambda k: _one_run(replace(s, T=k * s.dt), snapshots) <= limit, 1, s.steps)
        return (f"T: {s.T:g} is {s.steps:.3g} iterations of dt = {s.dt:g}, and the error curve "
                f"holds a value per iteration: about {need} for one run (limit {lim}); at most "
                f"T ~ {float(_round_down(fit)) * s.dt:.2g} fits")
    if key == "geometry.walkable":
        fit = _largest(lambda v: _one_run(s, snapshots, vertices=v) <= limit, 4, V)
        return (f"geometry.walkable: a plan of {V} vertices needs about {need} for one run "
                f"(limit {lim}); at most ~{_round_down(fit)} vertices fit")
    if key == "snapshots":
        return (f"snapshots: {snapshots} snapshots need about {need} for one run (limit {lim}); "
                "take fewer")
    return f"scenario: needs about {need} for one run (limit {lim}); lower grid, humans or T"


def max_batch(scenario, snapshots: int = 0, limit: int | None = None) -> int:
    """The most runs of `scenario` one batch may hold within the limit (0: not even one)."""
    limit = memory_limit() if limit is None else int(limit)
    one = estimate(scenario, 1, snapshots).total
    if one > limit:
        return 0
    per_run = estimate(scenario, 2, snapshots).total - one  # every part is affine in B
    return int(1 + (limit - one) // max(per_run, 1))


def check(scenario, batch: int = 1, snapshots: int = 0) -> Estimate:
    """The estimate of a batch, or a one-line :class:`BudgetError` naming the key when it needs
    more than :func:`memory_limit` (the runs, when one run fits)."""
    limit = memory_limit()
    est = estimate(scenario, batch, snapshots)
    if est.total <= limit:
        return est
    if _one_run(scenario, snapshots) > limit:
        raise BudgetError(_blame(scenario, snapshots, limit))
    fit = max_batch(scenario, snapshots, limit)
    raise BudgetError(f"runs: {batch} runs in one batch need about {fmt_bytes(est.total)} (limit "
                      f"{fmt_bytes(limit)}); at most ~{_round_down(fit)} fit in one batch "
                      "(taichi-evac run and sweep cut larger ones into batches)")


def check_plan(grid: int, vertices: int, safe: int, routes: bool) -> int:
    """The plan tables' bytes (:func:`plan_bytes`), or a one-line BudgetError naming
    geometry.walkable (or grid) when they need more than the limit."""
    limit = memory_limit()
    need = plan_bytes(grid, vertices, safe, routes)
    if need <= limit:
        return need
    if plan_bytes(grid, 0, safe, False) > limit:
        fit = _largest(lambda g: plan_bytes(g, vertices, safe, routes) <= limit, 1, grid)
        raise BudgetError(f"grid: {grid} cells a side needs about {fmt_bytes(need)} for the "
                          f"plan's tables (limit {fmt_bytes(limit)}); at most ~{_round_down(fit)} fit")
    fit = _largest(lambda v: plan_bytes(grid, v, safe, routes) <= limit, 0, vertices)
    raise BudgetError(f"geometry.walkable: a plan with {vertices} corners needs about "
                      f"{fmt_bytes(need)} for its visibility graph (limit {fmt_bytes(limit)}); "
                      f"at most ~{_round_down(fit)} fit at grid {grid}")


def fit_chunk(chunk: int, scenarios, workers: int = 1, snapshots: int = 0) -> int:
    """A sweep's chunk size (runs per batch), lowered so that `workers` batches at once fit the
    limit; a one-line BudgetError when not even one run of some scenario fits."""
    limit = memory_limit() // max(1, int(workers))
    for s in dict.fromkeys(scenarios):
        most = max_batch(s, snapshots, limit)
        if most == 0:
            check(s, 1, snapshots)  # raises, naming the key (at the whole limit: one worker)
            most = 1
        chunk = min(chunk, most)
    return max(1, int(chunk))


def run_batches(scenario, runs: int) -> list:
    """``taichi-evac run``'s batches of `runs` runs: ranges of run indices of equal sizes (none
    tiny), each of at most RUN_BATCH (or TAICHI_EVAC_RUN_BATCH) runs and within the memory limit;
    a one-line BudgetError when not even one run fits. Run k draws from (seed, k) alone, so the
    numbers do not depend on the batches."""
    given = os.environ.get(ENV_RUN_BATCH)
    bound = RUN_BATCH
    if given:
        try:
            bound = int(given)
        except ValueError:
            bound = 0
        if bound < 1:
            raise BudgetError(f"{ENV_RUN_BATCH}: expected a positive integer, got {given!r}")
    most = max_batch(scenario)
    if most == 0:
        check(scenario, 1)  # raises, naming the key
    size = max(1, min(int(runs), bound, most))
    runs = int(runs)
    n = -(-runs // size)
    edges = [runs * k // n for k in range(n + 1)]  # sizes differ by one at most
    return [range(a, b) for a, b in zip(edges, edges[1:])]
