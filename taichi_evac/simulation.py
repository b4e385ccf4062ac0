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

from . import budget, controllers, geometry, human_models, runtime, tables
from .kernels import fields as kfields
from .kernels import humans as khumans
from .kernels import integrate as kintegrate
from .kernels import obstacles as kobstacles
from .kernels import robots as krobots
from .kernels import fft as kfft
from .model import (BATCH_ROWS, Batch, ControlArrays, Dims, ModelArrays, OutputArrays,
                    ScratchArrays, StateArrays)
from .params import Scenario, batch_key
from .state import State, draw_people, edge_slots, initial_state, place_people


#: robots = 0 leaves the robots' arrays empty, which NumPy holds and Taichi's device arrays do not
ROBOTS_ON_DEVICE = ("robots: 0 robots run on arch = 'cpu' only (Taichi's device arrays have no "
                    "zero-length axis), got arch = {arch!r}")


class Workspace:
    """Every array a batch needs, allocated once, in typed parts (:mod:`taichi_evac.model`):
    ``model`` (the plan's tables, each run's ρ*, moving obstacles and parameter rows), ``state``
    (what the step advances), ``control`` (what the controller writes), ``outputs`` (what the
    step writes for the host) and ``scratch`` (the kernels' own), and the parts the scenario's
    controller declares (:attr:`taichi_evac.controllers.Controller.parts`: ``ws.herd`` for the
    herds, ``ws.paper`` for the paper's), allocated from their shapes, their parameter rows
    filled. Each array belongs to one part and is reached through it (``ws.state.human_pos``);
    ``ws.info`` (:class:`taichi_evac.model.Batch`) holds the batch's dims, float type and plan.
    The launchers take the parts they read and write. On the CPU the arrays are NumPy arrays
    that the kernels read and write in place (no copies); on a GPU they are ``ti.ndarray`` s:
    :meth:`upload` and :meth:`download` move host values in and out of either."""

    PARTS = {"model": ModelArrays, "state": StateArrays, "control": ControlArrays,
             "outputs": OutputArrays, "scratch": ScratchArrays}

    def __init__(self, scenario: Scenario, batch: int,
                 run_scenarios: Optional[Sequence[Scenario]] = None):
        run_scenarios = tuple(run_scenarios) if run_scenarios is not None else (scenario,) * batch
        lay = geometry.layout(scenario)
        G = scenario.grid
        hmodel = human_models.get(scenario.human.model)
        # a walking human model: its metres, sub-steps and neighbour grid (human_models)
        walk = (human_models.walk_info(scenario, lay, run_scenarios,
                                       signs=controllers.get(scenario.controller).navigation)
                if hmodel.walking else None)
        dims = Dims(B=batch, N=scenario.humans, Np=kfields.kde_padded(scenario.humans),
                    n=scenario.robots, L=max(1, scenario.n_obstacles), P=edge_slots(scenario),
                    G=G, M=scenario.gains.rbf_lattice ** 2, E=len(lay.walls), S=len(lay.safe),
                    K=scenario.steps, R=scenario.gains.rbf_lattice, F=kfft.fft_size(G),
                    C=walk.grid.cells if walk is not None else 0)
        #: the batch's dims, float type, plan and compiled options, for the launchers
        self.info = Batch(dims=dims, dtype=runtime.numpy_dtype(scenario.precision),
                          device=scenario.arch != "cpu", layout=lay, dt=scenario.dt,
                          n_obstacles=scenario.n_obstacles, g2_first=int(lay.g2_first),
                          route_on=int(lay.routes), masked=bool(scenario.geometry.is_plan),
                          one_exp=bool(scenario.human.one_exponential),
                          stable=scenario.contact == "stable",
                          turning=geometry.turning(scenario), walk=walk)
        #: part name -> its Arrays class (the workspace's own, then the controller's)
        self.parts = {**self.PARTS, **controllers.get(scenario.controller).parts}
        if walk is not None:  # the walking model's part: ws.walk
            self.parts["walk"] = hmodel.part
        taken: dict = {}
        for part, cls in self.parts.items():
            if (part in self.PARTS and cls is not self.PARTS[part]
                    or part in ("info", "parts") or hasattr(type(self), part)):
                raise ValueError(f"controller {scenario.controller!r}: its array part {part!r} "
                                 "takes the name of the workspace's own")
            for name in cls.names():
                if name in taken:
                    raise ValueError(f"controller {scenario.controller!r}: array {name!r} of "
                                     f"part {part!r} is already part {taken[name]!r}'s")
                taken[name] = part
            setattr(self, part, cls.allocate(dims, self.new))
        m = self.model
        # ρ* (B, G, G) and ∇ρ* (B, G, G, 2), one table per run (estimator.target_sigma is per run);
        # the kernels read ρ* flat (the KDE kernel's ‖ρ - ρ*‖), ∇ρ* as planar flat rows
        rho_star = tables.per_run(tables.target_density, run_scenarios)
        self.upload(m.rho_star_flat, rho_star.reshape(-1))
        grad = tables.per_run(tables.target_gradient, run_scenarios)
        self.upload(m.grad_rho_star, np.ascontiguousarray(grad.transpose(0, 3, 1, 2)).reshape(-1))
        self.upload(m.gradU_tab, tables.gradU_table(scenario))
        # the plan (geometry.Layout), in model units: edges, walkable cells, routes
        self.upload(m.safe, lay.safe)
        self.upload(m.walls, lay.walls)
        self.upload(m.cell_mask, lay.mask.reshape(-1))
        self.upload(m.mask_rows, lay.mask_rows)
        self.upload(m.route, lay.route)
        for part, cls in self.parts.items():  # the per-run parameter rows, named columns
            rows_of = BATCH_ROWS if part == "model" else cls.ROWS
            for rows in rows_of:
                self.upload(getattr(getattr(self, part), rows.name), rows.table(run_scenarios))
        if walk is not None:
            self.upload(self.walk.walk_walls,
                        human_models.walls_in_metres(lay.walls, walk.unit, walk.origin))
        #: each run's ρ* as the host keeps it (float64), for results and reports
        self.rho_star_host = rho_star

    def new(self, shape: tuple, is_int: bool = False):
        """A zeroed array of the workspace's kind (NumPy on the CPU, ti.ndarray on a device),
        outside its parts: for a caller's own buffer (tests, benchmarks)."""
        dt = np.int32 if is_int else self.info.dtype
        if self.info.device:
            import taichi as ti

            arr = ti.ndarray(dtype=ti.i32 if is_int else (ti.f32 if dt == np.float32 else ti.f64),
                             shape=shape)
            arr.fill(0)
            return arr
        return np.zeros(shape, dt)

    def upload(self, arr, values) -> None:
        """Set array ``arr`` (a part's field) from host values of its shape, converted to its
        type (floats to the batch's precision, as NumPy rounds)."""
        values = np.asarray(values)
        if tuple(arr.shape) != values.shape:
            raise ValueError(f"upload: values of shape {values.shape} for an array of shape "
                             f"{tuple(arr.shape)}")
        if self.info.device:
            import taichi as ti

            want = np.int32 if arr.dtype == ti.i32 else self.info.dtype
            arr.from_numpy(np.ascontiguousarray(values, dtype=want))
        else:
            np.copyto(arr, values, casting="same_kind")

    def download(self, arr) -> np.ndarray:
        """A host copy of array ``arr`` (a part's field)."""
        return arr.to_numpy() if self.info.device else arr.copy()

    def arrays(self) -> dict:
        """Name -> array, every array of the workspace, part by part (names are unique across
        parts): for tests and tools that compare whole workspaces."""
        return {name: arr for part in self.parts
                for name, arr in getattr(self, part).arrays().items()}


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
    # walking human models (human.model = sfm | cfsm): the fraction of people out by an exit
    # at T, and the times [s] at which 50 %, 90 %, 95 % were out (NaN: never); None otherwise
    evacuated: Optional[np.ndarray] = None  # (B,)
    exit_times: Optional[np.ndarray] = None  # (B, 3) t50, t90, t95
    # the evacuation rate (Simulator.evacuation_rate) at the iterations run() was asked for:
    # within the radius then (the paper's humans), out by then (a walking model); None: not asked
    evacuation_steps: Optional[np.ndarray] = None  # (M,) iterations, increasing
    evacuation_curve: Optional[np.ndarray] = None  # (B, M)
    # at the same iterations, which rooms of the plan's route graph hold a robot (run(rooms=...));
    # None: not asked
    robot_rooms: Optional[np.ndarray] = None  # (B, M, R) bool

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
        if scenario.robots == 0 and scenario.arch != "cpu":
            raise ValueError(ROBOTS_ON_DEVICE.format(arch=scenario.arch))
        geometry.check(scenario)  # a bad plan: a one-line error before any kernel runs
        human_models.check(scenario)  # what a walking model does not support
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
        #: human.engine = "jupedsim": the runs' JuPedSim simulations (jupedsim_engine)
        self.engine = None
        if scenario.human.engine == "jupedsim":
            from .jupedsim_engine import JupedsimEngine

            self.engine = JupedsimEngine(self)
        self.reset()

    # -- state --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to t = 0 with the seeded initial state."""
        s, ws = self.scenario, self.ws
        st = initial_state(s, self.seed, self.run_indices, dtype=ws.info.dtype,
                           run_scenarios=self.run_scenarios)
        m, sa, c, out = ws.model, ws.state, ws.control, ws.outputs
        for arr, values in ((sa.human_pos, st.human_pos), (sa.human_vel, st.human_vel),
                            (sa.robot_pos, st.robot_pos), (sa.robot_vel, st.robot_vel),
                            (sa.robot_theta, st.robot_theta), (m.obs_center0, st.obs_center0),
                            (m.obs_motion, st.obs_motion), (m.obs_edges, st.obs_edges),
                            (sa.w_hat, st.w_hat)):
            ws.upload(arr, values)
        for arr in (c.robot_eta, out.eta_max_raw, out.l2, c.robot_cmd, out.speed_peak,
                    out.ke_sum):
            ws.upload(arr, np.zeros(tuple(arr.shape), ws.info.dtype))
        ws.upload(c.robot_cover, np.ones(tuple(c.robot_cover.shape), ws.info.dtype))
        for arr in (out.human_events, out.robot_events, out.human_violations,
                    out.robot_violations):
            ws.upload(arr, np.zeros(tuple(arr.shape), np.int32))
        if ws.info.walk is not None:
            self._reset_walk(st)
        self.iteration = 0
        self._estimated_at = -1
        self.controller.reset(self)

    def _reset_walk(self, st: State) -> None:
        """The walking part at t = 0: the initial positions in metres, at rest, each person's
        v0 and radius drawn for its run (state.draw_people), nobody out yet."""
        ws, wi, w = self.ws, self.ws.info.walk, self.ws.walk
        v0, radius = draw_people(self.scenario, self.seed, self.run_indices, self.run_scenarios)
        # placed apart from the walls and from each other (state.place_people)
        x = place_people(self.scenario, self.seed, self.run_indices, radius, wi.unit)
        ws.upload(ws.state.human_pos, x)
        ws.upload(w.walk_pos, np.asarray(wi.origin) + wi.unit * ws.download(ws.state.human_pos))
        ws.upload(w.walk_v0, v0)
        ws.upload(w.walk_radius, radius)
        # who follows signs, and the wander headings (human_models.draw_guidance); no sign seen
        comply, wander = human_models.draw_guidance(self.scenario, self.seed, self.run_indices)
        ws.upload(w.walk_comply, comply)
        ws.upload(w.walk_wander, wander)
        ws.upload(w.walk_seen, np.full(tuple(w.walk_seen.shape), human_models.NEVER))
        for arr in (w.walk_vel, w.walk_orient, w.walk_e0, w.walk_v0_now, w.walk_acc, w.walk_pair,
                    w.walk_dir, w.walk_speed, w.walk_cvel, w.walk_sign):
            ws.upload(arr, np.zeros(tuple(arr.shape)))
        for arr in (w.walk_gone, w.walk_exit):
            ws.upload(arr, np.zeros(tuple(arr.shape), np.int32))
        ws.upload(w.walk_t_out, np.full(tuple(w.walk_t_out.shape), np.inf))
        ws.upload(ws.state.human_vel, np.zeros(tuple(ws.state.human_vel.shape)))
        if self.engine is not None:  # the same people in JuPedSim (the placement in float64)
            self.engine.reset(x, v0, radius)

    @property
    def t(self) -> float:
        return self.iteration * self.scenario.dt

    @property
    def state(self) -> State:
        """The current state as host arrays (views of the workspace on the CPU)."""
        ws = self.ws
        g = (lambda a: a) if not ws.info.device else ws.download
        sa, m = ws.state, ws.model
        return State(human_pos=g(sa.human_pos), human_vel=g(sa.human_vel),
                     robot_pos=g(sa.robot_pos), robot_vel=g(sa.robot_vel),
                     robot_theta=g(sa.robot_theta), obs_center0=g(m.obs_center0),
                     obs_motion=g(m.obs_motion), obs_edges=g(m.obs_edges), w_hat=g(sa.w_hat),
                     n_obstacles=ws.info.n_obstacles, seeds=(self.seed, tuple(self.run_indices)))

    def obstacle_centers(self) -> np.ndarray:
        """(B, L, 2) the moving obstacles' reference points (geometry.obstacle_shapes) at the
        current time."""
        ws = self.ws
        kobstacles.obstacle_centers(ws.model, ws.outputs, self.t, ws.outputs.obs_center)
        return self.ws.download(self.ws.outputs.obs_center)

    # -- the step -----------------------------------------------------------------------------
    def _estimate(self) -> None:
        if self._estimated_at == self.iteration:
            return
        s, ws = self.scenario, self.ws
        # ρ, u and ‖ρ̃‖_{L²} at this iteration
        kfields.estimate(ws.info, ws.model, ws.state, ws.scratch, ws.outputs, self.iteration)
        if s.estimator.velocity == "linear" and self._needs_u:
            self._linear_velocity()
        self._estimated_at = self.iteration

    def _linear_velocity(self) -> None:
        """The paper's "linear interpolation" velocity field (SPEC §7; SciPy, CPU only)."""
        from .reference import linear_velocity

        ws = self.ws
        for b in range(ws.info.dims.B):
            ws.outputs.u[b] = linear_velocity(ws.state.human_pos[b].astype(float),
                                              ws.state.human_vel[b].astype(float),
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
            if self.engine is not None:  # 3-4. JuPedSim's iterations, then the robots
                self.engine.step(t)
                self.iteration += 1
                continue
            if ws.info.walk is not None:  # 3-4. a walking human model's sub-steps, the robots
                human_models.get(s.human.model).step(ws.info, ws.model, ws.state, ws.control,
                                                     ws.outputs, ws.walk, t)
                self.iteration += 1
                continue
            # 3. the moving obstacles at t and t + dt, the humans' forces at t
            khumans.human_accel(ws.info, ws.model, ws.state, ws.scratch, ws.outputs, t,
                                self.controller.navigation)
            # the robots' forces at t, then 4. move
            kintegrate.integrate(ws.info, ws.model, ws.state, ws.control, ws.outputs, t)
            self.iteration += 1

    def fields(self) -> dict:
        """ρ (B, G, G) and u (B, G, G, 2) at the current time."""
        self._estimate()
        return {"rho": self.ws.download(self.ws.outputs.rho), "u": self.ws.download(self.ws.outputs.u)}

    def snapshot(self) -> dict:
        """Everything the report and the animations draw, at the current time (host copies)."""
        self._estimate()
        ws = self.ws
        if self.scenario.estimator.velocity == "linear" and not self._needs_u:
            self._linear_velocity()
        krobots.grid_navigation_force(ws.model, ws.state, ws.outputs.nav_grid)
        snap = {
            "t": self.t,
            "human_pos": ws.download(ws.state.human_pos),
            "human_vel": ws.download(ws.state.human_vel),
            "robot_pos": ws.download(ws.state.robot_pos),
            "robot_theta": ws.download(ws.state.robot_theta),
            "rho": ws.download(ws.outputs.rho), "u": ws.download(ws.outputs.u),
            "obs_center": self.obstacle_centers(),
            # at t (obstacle_centers)
            "obs_angle": np.ascontiguousarray(ws.download(ws.outputs.obs_angle)[:, :, 0]),
            "nav_force": ws.download(ws.outputs.nav_grid) if self.controller.navigation
            else np.zeros_like(ws.download(ws.outputs.nav_grid)),
        }
        return snap

    # -- outcome ------------------------------------------------------------------------------
    def evacuation_rate(self) -> np.ndarray:
        """(B,) fraction of humans within evac_radius of some safe location (SPEC §10); with a
        walking human model, the fraction out by an exit (they leave on reaching its disc)."""
        if self.ws.info.walk is not None:
            return self.ws.download(self.ws.walk.walk_gone).astype(np.float64).mean(-1)
        pos = self.ws.download(self.ws.state.human_pos).astype(np.float64)
        safe = self.ws.info.layout.safe
        d2 = ((pos[:, :, None, :] - safe[None, None, :, :]) ** 2).sum(-1)
        return (d2 < self._evac_radius[:, None, None] ** 2).any(-1).mean(-1)

    def rooms_holding_robot(self, graph) -> np.ndarray:
        """(B, R) bool: whether room r of the route graph ``graph`` (model units,
        :func:`taichi_evac.routegraph.route_graph` of this batch's Layout) holds a robot now; a
        host reduction of the robots' positions (R point-in-polygon tests of B n points)."""
        r = self.ws.download(self.ws.state.robot_pos).astype(np.float64)  # (B, n, 2)
        B, n = r.shape[:2]
        return graph.holding(r.reshape(-1, 2)).reshape(-1, B, n).any(-1).T

    def nonfinite(self) -> np.ndarray:
        ws = self.ws
        bad = np.zeros(ws.info.dims.B, bool)
        sa = ws.state
        for arr in (sa.human_pos, sa.human_vel, sa.robot_pos, sa.robot_vel, sa.robot_theta,
                    sa.w_hat):
            a = ws.download(arr)
            bad |= ~np.isfinite(a.reshape(ws.info.dims.B, -1)).all(-1)
        l2 = ws.download(ws.outputs.l2)[:, : self.iteration + 1]
        bad |= ~np.isfinite(l2).all(-1)
        return bad

    def result(self, seconds: float = float("nan"), snapshots: Optional[dict] = None) -> SimResult:
        s, ws = self.scenario, self.ws
        self._estimate()
        out = ws.outputs
        ev = ws.download(out.human_events).sum(-1) + ws.download(out.robot_events).sum(-1)
        viol = (ws.download(out.human_violations).sum(-1)
                + ws.download(out.robot_violations).sum(-1))
        return SimResult(
            scenario=s, seed=self.seed, run_indices=self.run_indices.copy(),
            evacuation_rate=self.evacuation_rate(),
            l2_error=ws.download(ws.outputs.l2)[:, : self.iteration + 1].astype(np.float64),
            times=np.arange(self.iteration + 1) * s.dt,
            safeguard_events=ev.astype(np.int64), violations=viol.astype(np.int64),
            eta_max_raw=ws.download(ws.outputs.eta_max_raw).astype(np.float64),
            nonfinite=self.nonfinite(),
            peak_speed=ws.download(ws.outputs.speed_peak).astype(np.float64),
            kinetic_energy=ws.download(ws.outputs.ke_sum).astype(np.float64) / max(self.iteration, 1),
            seconds=seconds, snapshots=snapshots or {},
            rho_star=ws.rho_star_host.copy(), **self._exits())

    def _exits(self) -> dict:
        """evacuated and exit_times of a walking human model's result (none for the paper's)."""
        ws = self.ws
        if ws.info.walk is None:
            return {}
        t_out = ws.download(ws.walk.walk_t_out).astype(np.float64)
        return dict(evacuated=np.isfinite(t_out).mean(-1),
                    exit_times=human_models.fraction_times(t_out))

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

    def run(self, snapshot_times: Sequence[float] = (),
            evacuation_steps: Sequence[int] = (), rooms=None) -> SimResult:
        """Run to T from the current state, taking snapshots at the requested times, and the
        evacuation rate (:meth:`evacuation_rate`, a host reduction of the state: nothing is
        launched or compiled for it) at the requested iterations (``result.evacuation_curve``;
        the one at T is ``result.evacuation_rate``, the same numbers), and with ``rooms`` (a
        route graph of the plan) at those iterations the rooms holding a robot
        (:meth:`rooms_holding_robot`, ``result.robot_rooms``). None of these changes the run."""
        s = self.scenario
        t0 = time.perf_counter()
        want = sorted({int(round(float(t) / s.dt)) for t in snapshot_times})
        for it in want:
            if not (0 <= it <= s.steps):
                raise ValueError(f"snapshot_times: {it * s.dt} lies outside [0, T = {s.T}]")
        evac = sorted({int(k) for k in evacuation_steps})
        if evac and not (self.iteration <= evac[0] and evac[-1] <= s.steps):
            raise ValueError(f"evacuation_steps: must lie in [{self.iteration}, K = {s.steps}], "
                             f"got {evac[0]}..{evac[-1]}")
        snaps, curve, held = [], [], []
        for it in sorted(set(want) | set(evac)):
            if it < self.iteration:
                continue
            self.step(it - self.iteration)
            if it in want:
                snaps.append(self.snapshot())
            if it in evac:
                curve.append(self.evacuation_rate())
                if rooms is not None:
                    held.append(self.rooms_holding_robot(rooms))
        if self.iteration < s.steps:
            self.step(s.steps - self.iteration)
        res = self.result(time.perf_counter() - t0, _stack_snapshots(snaps))
        if evac:
            res.evacuation_steps = np.asarray(evac, np.int64)
            res.evacuation_curve = np.stack(curve, axis=1)
            if rooms is not None:
                res.robot_rooms = np.stack(held, axis=1)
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
