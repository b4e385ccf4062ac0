"""The step order of SPEC §8 over a batch of runs, the step-wise :class:`Simulator` and
:func:`simulate`.

One iteration, from t = it·dt to t + dt, for every run of the batch at once:

1. estimate ρ and u on the grid from the humans (eq:KDE, [S-15]); record ‖ρ̃‖ (SPEC §10);
2. the controller sets the arrows (writes η, may set θ);
3. humans' and robots' accelerations at time t (eq:human model, eq:position controller);
4. semi-implicit Euler, walls, safeguard against the obstacles at t + dt ([S-8], [S-9], [S-13]).

Arrays are allocated once per Simulator (batch shape); kernels compile once per process and
precision, never per run.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from . import budget, controllers, geometry, runtime, tables
from .kernels import fields as kfields
from .kernels import humans as khumans
from .kernels import integrate as kintegrate
from .kernels import obstacles as kobstacles
from .kernels import robots as krobots
from .model import (BATCH_ROWS, ControlArrays, Dims, ModelArrays, OutputArrays, ScratchArrays,
                    StateArrays)
from .params import Scenario, batch_key
from .state import State, edge_slots, initial_state


class Workspace:
    """Every array a batch needs, allocated once, in typed parts (:mod:`taichi_evac.model`):
    ``model`` (the plan's tables, each run's ρ*, moving obstacles and parameter rows), ``state``
    (what the step advances), ``control`` (what the controller writes), ``outputs`` (what the
    step writes for the host) and ``scratch`` (the kernels' own), and the parts the scenario's
    controller declares (:attr:`taichi_evac.controllers.Controller.parts`: ``ws.herd`` for the
    herds), allocated from their shapes, their parameter rows filled. Every array is also
    reachable by its name (``ws.human_pos`` is
    ``ws.state.human_pos``, the same object), which is how the launchers pass them to the
    kernels; :meth:`alloc` and :meth:`put` keep the two the same. On the CPU
    these are NumPy arrays that the kernels read and write in place (no copies); on a GPU they
    are ``ti.ndarray`` s."""

    PARTS = {"model": ModelArrays, "state": StateArrays, "control": ControlArrays,
             "outputs": OutputArrays, "scratch": ScratchArrays}

    def __init__(self, scenario: Scenario, batch: int,
                 run_scenarios: Optional[Sequence[Scenario]] = None):
        run_scenarios = tuple(run_scenarios) if run_scenarios is not None else (scenario,) * batch
        self.scenario = scenario
        self.layout = lay = geometry.layout(scenario)
        self.batch = batch
        self.dtype = runtime.numpy_dtype(scenario.precision)
        self.device = scenario.arch != "cpu"
        self.n_obstacles = scenario.n_obstacles
        self.dims = dims = Dims(B=batch, N=scenario.humans, Np=kfields.kde_padded(scenario.humans),
                                n=scenario.robots, L=max(1, scenario.n_obstacles),
                                P=edge_slots(scenario), G=scenario.grid,
                                M=scenario.gains.rbf_lattice ** 2, E=len(lay.walls),
                                S=len(lay.safe), K=scenario.steps)
        self.parts = {**self.PARTS, **controllers.get(scenario.controller).parts}
        for part, cls in self.parts.items():
            if (part in self.PARTS and cls is not self.PARTS[part] or part in self.__dict__
                    or hasattr(type(self), part)):
                raise ValueError(f"controller {scenario.controller!r}: its array part {part!r} "
                                 "takes the name of the workspace's own")
            setattr(self, part, cls(**dict.fromkeys(cls.names())))
        taken: dict = {}
        for part, cls in self.parts.items():
            for name in cls.names():
                if name in taken or hasattr(self, name):
                    raise ValueError(f"controller {scenario.controller!r}: array {name!r} of "
                                     f"part {part!r} is already part "
                                     f"{taken.get(name, 'workspace')!r}'s")
                taken[name] = part
        for cls in (StateArrays, ControlArrays, OutputArrays, ScratchArrays):
            for name, spec in cls.SHAPES.items():
                self.alloc(name, dims.shape(spec), int_=name in cls.INT)
        for name in ("obs_center0", "obs_motion", "obs_edges"):
            self.alloc(name, dims.shape(ModelArrays.SHAPES[name]))
        # ρ* (B, G, G) and ∇ρ* (B, G, G, 2), one table per run (estimator.target_sigma is per run);
        # the kernels read ρ* flat (the KDE kernel's ‖ρ - ρ*‖); the host keeps rho_star_np for
        # results and reports
        self.rho_star_np = tables.per_run(tables.target_density, run_scenarios)
        self.put("rho_star_flat", self.rho_star_np.reshape(-1))
        self.put("grad_rho_star", tables.per_run(tables.target_gradient, run_scenarios))
        self.put("gradU_tab", tables.gradU_table(scenario))
        # the plan (geometry.Layout), in model units: edges, walkable cells, routes
        self.put("safe", lay.safe)
        self.put("walls", lay.walls)
        self.g2_first = lay.g2_first
        self.put("cell_mask", lay.mask.reshape(-1))
        self.put("mask_rows", lay.mask_rows)
        self.put("route", lay.route)
        self.route_on = int(lay.routes)
        for rows in BATCH_ROWS:  # the per-run parameter rows, named columns (model.Rows)
            self.put(rows.name, rows.table(run_scenarios))
        for part, cls in self.parts.items():  # the controller's own parts
            if part in self.PARTS:
                continue
            for name, spec in cls.SHAPES.items():
                self.alloc(name, dims.shape(spec), int_=name in cls.INT)
            for rows in cls.ROWS:
                self.put(rows.name, rows.table(run_scenarios))

    def _part(self, name: str):
        for part in self.__dict__.get("parts", self.PARTS):
            obj = self.__dict__.get(part)
            if obj is not None and name in obj.__dataclass_fields__:
                return obj
        return None


    def alloc(self, name: str, shape: tuple, int_: bool = False):
        dt = np.int32 if int_ else self.dtype
        if self.device:
            import taichi as ti

            arr = ti.ndarray(dtype=ti.i32 if int_ else (ti.f32 if dt == np.float32 else ti.f64),
                             shape=shape)
            arr.fill(0)
        else:
            arr = np.zeros(shape, dt)
        # a typed part's array is also the workspace's attribute of that name: the launchers read
        # a dozen arrays a launch, and a plain attribute is the fastest lookup
        part = self._part(name)
        if part is not None:
            setattr(part, name, arr)
        setattr(self, name, arr)
        return arr

    def put(self, name: str, values: np.ndarray) -> None:
        """Set array `name` (allocating it on first use) from host values."""
        values = np.ascontiguousarray(values, dtype=self.dtype if values.dtype.kind == "f" else values.dtype)
        arr = getattr(self, name, None)
        if arr is None or tuple(arr.shape) != values.shape:
            arr = self.alloc(name, values.shape, int_=values.dtype.kind == "i")
        if self.device:
            arr.from_numpy(values)
        else:
            np.copyto(arr, values)

    def get(self, name: str) -> np.ndarray:
        """A host copy of array `name`."""
        arr = getattr(self, name)
        return arr.to_numpy() if self.device else arr.copy()


@dataclass
class SimResult:
    """What a batch yields (SPEC §10). Leading axis B = runs of the batch."""

    scenario: Scenario
    seed: int
    run_indices: np.ndarray  # (B,)
    evacuation_rate: np.ndarray  # (B,) fraction within evac_radius of a safe location at T
    l2_error: np.ndarray  # (B, K+1) ‖ρ̃‖_{L²} at t = 0, dt, ..., K dt
    times: np.ndarray  # (K+1,)
    safeguard_events: np.ndarray  # (B,) int, moves of humans and robots stopped at an obstacle
    violations: np.ndarray  # (B,) int, (agent, step) pairs found outside the walkable area or in a
    # moving obstacle by the move's own check (expected: 0)
    eta_max_raw: np.ndarray  # (B,) max |η| before the clip (0 for controllers without η)
    nonfinite: np.ndarray  # (B,) bool: NaN/inf seen in the state or the error curve
    peak_speed: np.ndarray  # (B,) largest human speed over the run
    kinetic_energy: np.ndarray  # (B,) the humans' mean ½|v|² over the run's iterations
    seconds: float  # wall time of the batch (compilation included on a cold process)
    snapshots: dict = field(default_factory=dict)  # see Simulator.snapshot; leading axis S
    rho_star: Optional[np.ndarray] = None  # (B, G, G) each run's ρ*

    @property
    def n_obstacles(self) -> int:
        return self.scenario.n_obstacles

    @property
    def l2_error_final(self) -> np.ndarray:
        return self.l2_error[:, -1]


class Simulator:
    """A batch of independent runs, stepped on demand. The runs share one Scenario, up to the
    per-run values of ``run_scenarios`` (:data:`taichi_evac.params.PER_RUN_KEYS`).

    >>> sim = Simulator(Scenario(humans=50, robots=4, T=1.0), runs=2, seed=0)   # doctest: +SKIP
    >>> sim.step(5); sim.t, sim.state.human_pos.shape                           # doctest: +SKIP
    (0.5, (2, 50, 2))
    """

    def __init__(self, scenario: Scenario, runs: int = 1, seed: int = 0,
                 run_indices: Optional[Sequence[int]] = None, threads: Optional[int] = None,
                 run_scenarios: Optional[Sequence[Scenario]] = None):
        if not isinstance(scenario, Scenario):
            raise TypeError("scenario: expected a taichi_evac.Scenario")
        if run_scenarios is not None and run_indices is None:
            run_indices = range(len(run_scenarios))
        idx = tuple(range(int(runs))) if run_indices is None else tuple(int(k) for k in run_indices)
        if len(idx) == 0 or (run_indices is None and int(runs) <= 0):
            raise ValueError(f"runs: must be a positive integer (>= 1), got {runs!r}")
        budget.check(scenario, len(idx))  # the batch fits in memory: before anything is built
        per_run = tuple(run_scenarios) if run_scenarios is not None else (scenario,) * len(idx)
        if len(per_run) != len(idx):
            raise ValueError(f"run_scenarios: {len(per_run)} scenarios for {len(idx)} runs")
        key = batch_key(scenario)
        for k, rs in enumerate(per_run):
            if not isinstance(rs, Scenario):
                raise TypeError(f"run_scenarios[{k}]: expected a taichi_evac.Scenario")
            other = batch_key(rs)
            if other != key:
                name = next(a[0] for a, b in zip(key, other) if a != b)
                if name == "one_exponential":
                    raise ValueError(f"run_scenarios[{k}]: σ_a = 2σ_r holds for this run or for "
                                     "the batch's scenario but not for both (the pair loop's "
                                     "one-exponential path is compiled per batch)")
                raise ValueError(f"run_scenarios[{k}]: differs from the batch's scenario in "
                                 f"{name!r}, which is not a per-run value (see PER_RUN_KEYS)")
        ctrl_cls = controllers.get(scenario.controller)
        geometry.check(scenario)  # a bad plan: a one-line error before any kernel runs
        runtime.ensure(scenario.arch, scenario.precision, threads)
        self.scenario = scenario
        #: each run's scenario: the batch's, up to the PER_RUN_KEYS values
        self.run_scenarios = per_run
        self.seed = int(seed)
        self.run_indices = np.asarray(idx)
        self.ws = Workspace(scenario, len(idx), per_run)
        self._evac_radius = np.asarray([rs.evac_radius for rs in per_run], np.float64)
        self.controller = ctrl_cls(scenario)
        self.controller.setup(self)
        self._needs_u = self.controller.needs_velocity
        self.reset()

    # -- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to t = 0 with the seeded initial state."""
        s, ws = self.scenario, self.ws
        st = initial_state(s, self.seed, self.run_indices, dtype=ws.dtype,
                           run_scenarios=self.run_scenarios)
        for name in ("human_pos", "human_vel", "robot_pos", "robot_vel", "robot_theta",
                     "obs_center0", "obs_motion", "obs_edges", "w_hat"):
            ws.put(name, getattr(st, name))
        for name in ("robot_eta", "eta_max_raw", "l2", "robot_cmd", "speed_peak", "ke_sum"):
            ws.put(name, np.zeros(tuple(getattr(ws, name).shape), ws.dtype))
        ws.put("robot_cover", np.ones(tuple(ws.robot_cover.shape), ws.dtype))
        for name in ("human_events", "robot_events", "human_violations", "robot_violations"):
            ws.put(name, np.zeros(tuple(getattr(ws, name).shape), np.int32))
        self.iteration = 0
        self._estimated_at = -1
        self.controller.reset(self)

    @property
    def t(self) -> float:
        return self.iteration * self.scenario.dt

    @property
    def state(self) -> State:
        """The current state as host arrays (views of the workspace on the CPU)."""
        ws = self.ws
        g = (lambda n: getattr(ws, n)) if not ws.device else ws.get
        return State(human_pos=g("human_pos"), human_vel=g("human_vel"), robot_pos=g("robot_pos"),
                     robot_vel=g("robot_vel"), robot_theta=g("robot_theta"),
                     obs_center0=g("obs_center0"), obs_motion=g("obs_motion"),
                     obs_edges=g("obs_edges"), w_hat=g("w_hat"),
                     n_obstacles=ws.n_obstacles, seeds=(self.seed, tuple(self.run_indices)))

    def obstacle_centers(self) -> np.ndarray:
        """(B, L, 2) the moving obstacles' reference points (geometry.obstacle_shapes) at the
        current time."""
        kobstacles.obstacle_centers(self.scenario, self.ws, self.t, self.ws.obs_center)
        return self.ws.get("obs_center")

    # -- the step -----------------------------------------------------------------------------
    def _estimate(self) -> None:
        if self._estimated_at == self.iteration:
            return
        s, ws = self.scenario, self.ws
        kfields.estimate(s, ws, self.iteration)  # ρ, u and ‖ρ̃‖_{L²} at this iteration
        if s.estimator.velocity == "linear" and self._needs_u:
            self._linear_velocity()
        self._estimated_at = self.iteration

    def _linear_velocity(self) -> None:
        """The paper's "linear interpolation" velocity field (SPEC §7; SciPy, CPU only)."""
        from .reference import linear_velocity

        ws = self.ws
        for b in range(ws.batch):
            ws.u[b] = linear_velocity(ws.human_pos[b].astype(float), ws.human_vel[b].astype(float),
                                      self.scenario.grid)

    def step(self, k: int = 1) -> None:
        """Advance every run by k iterations (never past T)."""
        s, ws = self.scenario, self.ws
        for _ in range(int(k)):
            if self.iteration >= s.steps:
                raise RuntimeError(f"the simulation has reached T = {s.T}")
            t = self.t
            self._estimate()  # 1. ρ, u, ‖ρ̃‖ at t
            self.controller.update(self, self.iteration == 0)  # 2. arrows
            # 3. the moving obstacles at t and t + dt, the humans' forces at t
            khumans.human_accel(s, ws, t, self.controller.navigation)
            kintegrate.integrate(s, ws, t)  # the robots' forces at t, then 4. move
            self.iteration += 1

    def fields(self) -> dict:
        """ρ (B, G, G) and u (B, G, G, 2) at the current time."""
        self._estimate()
        return {"rho": self.ws.get("rho"), "u": self.ws.get("u")}

    def snapshot(self) -> dict:
        """Everything the report and the animations draw, at the current time (host copies)."""
        self._estimate()
        ws = self.ws
        if self.scenario.estimator.velocity == "linear" and not self._needs_u:
            self._linear_velocity()
        krobots.grid_navigation_force(self.scenario, ws, self._nav_buffer())
        snap = {
            "t": self.t,
            "human_pos": ws.get("human_pos"), "human_vel": ws.get("human_vel"),
            "robot_pos": ws.get("robot_pos"), "robot_theta": ws.get("robot_theta"),
            "rho": ws.get("rho"), "u": ws.get("u"),
            "obs_center": self.obstacle_centers(),
            "obs_angle": np.ascontiguousarray(ws.get("obs_angle")[:, :, 0]),  # at t (obstacle_centers)
            "nav_force": ws.get("nav_grid") if self.controller.navigation
            else np.zeros_like(ws.get("nav_grid")),
        }
        return snap

    def _nav_buffer(self):
        if not hasattr(self.ws, "nav_grid"):
            G = self.scenario.grid
            self.ws.alloc("nav_grid", (self.ws.batch, G, G, 2))
        return self.ws.nav_grid

    # -- outcome ------------------------------------------------------------------------------
    def evacuation_rate(self) -> np.ndarray:
        """(B,) fraction of humans within evac_radius of some safe location (SPEC §10)."""
        pos = self.ws.get("human_pos").astype(np.float64)
        safe = self.ws.layout.safe
        d2 = ((pos[:, :, None, :] - safe[None, None, :, :]) ** 2).sum(-1)
        return (d2 < self._evac_radius[:, None, None] ** 2).any(-1).mean(-1)

    def nonfinite(self) -> np.ndarray:
        ws = self.ws
        bad = np.zeros(ws.batch, bool)
        for name in ("human_pos", "human_vel", "robot_pos", "robot_vel", "robot_theta", "w_hat"):
            a = ws.get(name)
            bad |= ~np.isfinite(a.reshape(ws.batch, -1)).all(-1)
        l2 = ws.get("l2")[:, : self.iteration + 1]
        bad |= ~np.isfinite(l2).all(-1)
        return bad

    def result(self, seconds: float = float("nan"), snapshots: Optional[dict] = None) -> SimResult:
        s, ws = self.scenario, self.ws
        self._estimate()
        ev = ws.get("human_events").sum(-1) + ws.get("robot_events").sum(-1)
        viol = ws.get("human_violations").sum(-1) + ws.get("robot_violations").sum(-1)
        return SimResult(
            scenario=s, seed=self.seed, run_indices=self.run_indices.copy(),
            evacuation_rate=self.evacuation_rate(),
            l2_error=ws.get("l2")[:, : self.iteration + 1].astype(np.float64),
            times=np.arange(self.iteration + 1) * s.dt,
            safeguard_events=ev.astype(np.int64), violations=viol.astype(np.int64),
            eta_max_raw=ws.get("eta_max_raw").astype(np.float64),
            nonfinite=self.nonfinite(),
            peak_speed=ws.get("speed_peak").astype(np.float64),
            kinetic_energy=ws.get("ke_sum").astype(np.float64) / max(self.iteration, 1),
            seconds=seconds, snapshots=snapshots or {},
            rho_star=ws.rho_star_np.copy())

    def warm_up(self, snapshot: bool = False) -> float:
        """Launch every kernel a run of this batch launches, once, then go back to t = 0
        (:meth:`reset`): one step from the initial state (and one snapshot, whose kernels only
        snapshots launch). Taichi compiles a kernel (or loads it from its offline cache) on its
        first launch in a process, so a :meth:`run` after this times the arithmetic alone.
        Returns the wall seconds of the step and snapshot: the compilation plus one step's work
        (the reset is not counted). Only at t = 0: the state it leaves is the initial one."""
        if self.iteration != 0:
            raise RuntimeError(f"warm_up: at t = {self.t}, not at t = 0")
        t0 = time.perf_counter()
        if self.scenario.steps > 0:
            self.step(1)
        if snapshot:
            self.snapshot()
        seconds = time.perf_counter() - t0
        self.reset()
        return seconds

    def run(self, snapshot_times: Sequence[float] = ()) -> SimResult:
        """Run to T from the current state, taking snapshots at the requested times."""
        s = self.scenario
        t0 = time.perf_counter()
        want = sorted({int(round(float(t) / s.dt)) for t in snapshot_times})
        for it in want:
            if not (0 <= it <= s.steps):
                raise ValueError(f"snapshot_times: {it * s.dt} lies outside [0, T = {s.T}]")
        snaps = []
        for it in want:
            if it < self.iteration:
                continue
            self.step(it - self.iteration)
            snaps.append(self.snapshot())
        if self.iteration < s.steps:
            self.step(s.steps - self.iteration)
        res = self.result(time.perf_counter() - t0, _stack_snapshots(snaps))
        return res


def _stack_snapshots(snaps: list) -> dict:
    if not snaps:
        return {}
    return {k: np.asarray([sn[k] for sn in snaps]) for k in snaps[0]}


def simulate(scenario: Scenario, runs: int = 1, seed: int = 0, snapshot_times: Sequence[float] = (),
             threads: Optional[int] = None, run_indices: Optional[Sequence[int]] = None) -> SimResult:
    """Simulate a batch of `runs` independent evacuations of `scenario` to T.

    Run k uses the seed derived from (seed, k) alone, so its result does not depend on the batch
    it shares. ``run_indices`` selects the run indices explicitly (for chunks of seeds).
    """
    sim = Simulator(scenario, runs=runs, seed=seed, run_indices=run_indices, threads=threads)
    return sim.run(snapshot_times)


def simulate_runs(scenarios: Sequence[Scenario], seed: int = 0,
                  run_indices: Optional[Sequence[int]] = None, snapshot_times: Sequence[float] = (),
                  threads: Optional[int] = None) -> SimResult:
    """One batch whose runs have scenarios of their own: run b simulates ``scenarios[b]`` with run
    index ``run_indices[b]`` (default b). The scenarios may differ only in
    :data:`~taichi_evac.params.PER_RUN_KEYS` (gains, friction, evacuation radius, herding
    values, ...): the rest defines the batch. Each run's numbers are those of the same run
    simulated alone, bit for bit. ``result.scenario`` is the first scenario."""
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError("scenarios: give at least one")
    idx = range(len(scenarios)) if run_indices is None else run_indices
    sim = Simulator(scenarios[0], seed=seed, run_indices=idx, threads=threads,
                    run_scenarios=scenarios)
    return sim.run(snapshot_times)
