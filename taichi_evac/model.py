"""The typed model of a batch: what a simulator holds, in named parts with their shapes.

* :class:`Rows`: each per-run parameter table (B, K) and the names of its K columns. The kernels
  read a value as ``human_par[b, HUMAN.friction]``: a column by its name, never by position, so
  two gains cannot be swapped silently. Each column is computed from a run's Scenario, once: a
  parameter that declares the row (param_tables.py, ``row="human_par"``), or a value of several
  (PAIR).
* :class:`ModelArrays` (constant over a run: the plan's tables, the target density, the moving obstacles'
  layout, the parameter rows), :class:`StateArrays` (what the step advances: positions,
  velocities, arrows, ŵ) and :class:`ControlArrays` (what a controller writes: arrow rates, the
  robots' force command and coverage weight), :class:`OutputArrays` (what the step writes for
  the host: accelerations, ρ and u, the obstacles at t and t + dt, diagnostics and counters) and
  :class:`ScratchArrays` (the kernels' own scratch). Their fields are the arrays; ``SHAPES``
  gives each one's shape in the batch's dimensions (:class:`Dims`). A controller plugin adds
  parts of its own, :class:`Arrays` dataclasses like these (controllers/herd.py: ``ws.herd``).

Shapes use B runs, N humans (Np padded, kernels/fields.py), n robots, L moving obstacle slots of P edges, G grid
cells a side, M RBF neurons (R a side), E plan edges, S safe locations, F the FFT's length
(kernels/fft.py).

* :class:`Batch`: what the launchers compile in or branch on, fixed for a batch (its Dims, float
  type, the plan's Layout, ...), built once by the Workspace and handed to every launcher.
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, fields
from typing import Callable

from .param_tables import BUILTIN_TABLES
from .plugins import Rows, declared_rows  # noqa: F401 - Rows: the kernels' row layouts


# The rows' columns are the parameters that declare them (param_tables.py: row="human_par"),
# in the tables' order, then each table's fields'.
#: humans: friction γ [S-4], G1 = -a sin(ω t) [1, 1], G2's strength, range and floor [S-7]
HUMAN = declared_rows("human_par", BUILTIN_TABLES)
#: the pair force's constants, divided once in double precision: C_r/σ_r, 1/σ_r, C_a/σ_a, 1/σ_a
PAIR = Rows("pair_par", {
    "cr": lambda s: s.human.C_r / s.human.sigma_r,
    "inv_sr": lambda s: 1.0 / s.human.sigma_r,
    "ca": lambda s: s.human.C_a / s.human.sigma_a,
    "inv_sa": lambda s: 1.0 / s.human.sigma_a,
})
#: robots: k_r, k_o, ν, m, the distance floor (eq:position controller, [S-10], [S-12])
ROBOT = declared_rows("robot_par", BUILTIN_TABLES)
#: the navigation kernel K̄(ξ) = amplitude exp(-|ξ|²/width) for |ξ| < radius
NAV = declared_rows("nav_par", BUILTIN_TABLES)
#: the estimator: bandwidth h and ε (eps) of u = m/(ρ + ε) (eq:KDE, [S-15])
KDE = declared_rows("kde_par", BUILTIN_TABLES)
#: the "stable" contact's sub-steps near a moving obstacle (a whole number, exact in float32;
#: the kernels cast it back)
OBSTACLE = declared_rows("obs_par", BUILTIN_TABLES)
#: the columns of a moving obstacle's row (state.obs_motion): its pose is its reference point
#: c(t) = c0 + u sin(ω t + φ) + w cos(ω t + φ) and its angle θ(t) = spin (ω t + φ) + swing
#: sin(ω t + φ) (spin 1: it revolves; swing > 0: it swings like a door; both 0: it does not
#: turn); ``edges`` is how many rows of its edge table are used (a whole number);
#: (x0, y0)-(x1, y1) is a box about that point that holds the polygon in its own frame, and
#: ``radius`` the polygon's largest distance from the point (geometry.pose_at reads the same
#: columns; Layout.moving_motion holds the motion law's, ux ... phase, spin, swing)
MOTION = namedtuple("obs_motion_columns",
                    "ux uy wx wy omega phase edges x0 y0 x1 y1 spin swing radius")(*range(14))
#: the paper's direction controller (eq:ud ... eq:direction controller, [S-20], [S-21])
GAINS = declared_rows("ctrl_gains", BUILTIN_TABLES)
#: the tables every batch holds (controllers add theirs: GAINS; a plugin's, e.g. the herd's,
#: are its parameter table's ROWS, filled into its array part)
BATCH_ROWS = (HUMAN, PAIR, ROBOT, NAV, KDE, OBSTACLE)


@dataclass(frozen=True)
class Dims:
    """The sizes that shape a batch's arrays."""

    B: int
    N: int
    Np: int
    n: int
    L: int
    P: int  # edge rows of a moving obstacle
    G: int
    M: int
    E: int
    S: int
    K: int  # iterations; the error curve holds K + 1 values
    R: int = 0  # the RBF lattice's side (M = R²)
    F: int = 0  # the FFT's length (kernels/fft.py fft_size(G))
    C: int = 0  # a walking human model's neighbour cells (human_models.WalkInfo.grid)

    def shape(self, spec: str) -> tuple:
        """A shape written with these names, e.g. "B, N, 2" or "B*Np"."""
        env = {f.name: getattr(self, f.name) for f in fields(self)}
        return tuple(int(eval(part, {}, env)) for part in spec.split(","))


class Arrays:
    """Typed array groups (a dataclass of arrays): SHAPES maps each field to its shape in Dims'
    names; INT lists the int32 ones; ROWS the parameter rows (:class:`Rows`) the Workspace fills,
    each into the field of its name (a plugin's part, e.g. controllers/herd.py's HerdArrays)."""

    SHAPES: dict = {}
    INT: tuple = ()
    ROWS: tuple = ()

    @classmethod
    def names(cls) -> tuple:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def allocate(cls, dims: Dims, new: Callable) -> "Arrays":
        """The part with every field allocated, zeroed: ``new(shape, is_int)`` makes one array."""
        return cls(**{name: new(dims.shape(cls.SHAPES[name]), name in cls.INT)
                      for name in cls.names()})

    def arrays(self) -> dict:
        """Field name -> array."""
        return {name: getattr(self, name) for name in self.names()}


@dataclass(frozen=True)
class Batch:
    """What a batch's launchers compile in or branch on, fixed when its Workspace is built
    (simulation.Workspace): the Dims, the float type, the plan (geometry.Layout, derived once
    here), and the batch-wide options that pick a kernel's compilation."""

    dims: Dims
    dtype: object  # numpy.float32 or numpy.float64
    device: bool  # ti.ndarray arrays (a GPU), not NumPy
    layout: object  # geometry.Layout, in model units
    dt: float
    n_obstacles: int  # moving obstacles in use (L holds at least one slot)
    g2_first: int  # walls rows from which G2 acts (geometry.Layout.g2_first)
    route_on: int  # whether routes bend (walls.route_target)
    masked: bool  # a plan: the grid work covers the walkable cells
    one_exp: bool  # σ_a = 2σ_r: the pair loop's one-exponential path
    stable: bool  # contact = "stable": G2 sub-stepped in the move
    turning: bool  # some moving obstacle turns (geometry.turning): its arithmetic compiled in
    walk: object = None  # a walking human model's human_models.WalkInfo (None: the paper's)


@dataclass
class ModelArrays(Arrays):
    """Constant over a run: the plan (geometry.Layout in model units), each run's target density
    and moving obstacles, and the parameter rows."""

    walls: object  # the plan's edges (x0, y0, x1, y1, ring, nx, ny, c): geometry.Layout.walls
    cell_mask: object  # 1 on walkable cells, flat
    mask_rows: object  # the grid's rows grouped by their mask row (geometry.Layout.mask_rows)
    route: object  # per cell: the route's next waypoint, the path beyond it, its safe location
    safe: object  # safe locations
    rho_star_flat: object  # each run's ρ*, flat
    grad_rho_star: object  # each run's ∇ρ*
    gradU_tab: object  # ∇U at the grid's cell offsets [S-17] (the direct ∇U∗ρ)
    obs_center0: object  # the moving obstacles' path centres (state.py)
    obs_motion: object  # their motion laws and sizes (MOTION)
    obs_edges: object  # their edges about their reference points
    human_par: object
    pair_par: object
    robot_par: object
    nav_par: object
    kde_par: object
    obs_par: object

    SHAPES = {"walls": "E, 8", "cell_mask": "G*G", "mask_rows": "2, G", "route": "G, G, 4",
              "safe": "S, 2",
              "rho_star_flat": "B*G*G", "grad_rho_star": "B*2*G*G",
              "gradU_tab": "2*G-1, 2*G-1, 2",
              "obs_center0": "B, L, 2", "obs_motion": f"B, L, {len(MOTION)}", "obs_edges": "B, L, P, 8",
              **{r.name: f"B, {len(r)}" for r in BATCH_ROWS}}
    INT = ("mask_rows",)


@dataclass
class StateArrays(Arrays):
    """What the step advances (the host-side image is state.State)."""

    human_pos: object
    human_vel: object
    robot_pos: object
    robot_vel: object
    robot_theta: object  # arrows θ in [0, 2π)
    w_hat: object  # adaptive weights ŵ (eq:ANN): x-component then y-component

    SHAPES = {"human_pos": "B, N, 2", "human_vel": "B, N, 2", "robot_pos": "B, n, 2",
              "robot_vel": "B, n, 2", "robot_theta": "B, n", "w_hat": "B, 2, M"}


@dataclass
class ControlArrays(Arrays):
    """What a controller writes each iteration (controllers/base.py)."""

    robot_eta: object  # θ̇
    robot_cmd: object  # the robots' force command u_i (0: the paper's coverage law)
    robot_cover: object  # the weight c_i of the coverage repulsion (1: the paper's)

    SHAPES = {"robot_eta": "B, n", "robot_cmd": "B, n, 2", "robot_cover": "B, n"}


@dataclass
class OutputArrays(Arrays):
    """What the step writes for the host and the controllers to read (simulation.Simulator)."""

    human_acc: object  # the humans' accelerations at t
    robot_acc: object  # the robots' accelerations at t
    rho: object  # ρ on the grid (eq:KDE)
    u: object  # u on the grid
    obs_center: object  # the moving obstacles' reference points at t
    obs_next: object  # ... and at t + dt
    obs_angle: object  # their angles θ at t (column 0) and at t + dt (column 1)
    l2: object  # ‖ρ̃‖ at each iteration (SPEC §10)
    eta_max_raw: object  # the largest |η| before the clip [S-21], so far
    speed_peak: object  # the largest human speed, so far
    ke_sum: object  # Σ over moves of the humans' mean ½|v|²
    human_events: object  # moves stopped at a moving obstacle, per human
    robot_events: object
    human_violations: object  # points found outside the walkable area or in an obstacle
    robot_violations: object
    nav_grid: object  # the navigation force F on the grid, for snapshots (Simulator.snapshot)

    SHAPES = {"human_acc": "B, N, 2", "robot_acc": "B, n, 2", "rho": "B, G, G",
              "u": "B, G, G, 2", "obs_center": "B, L, 2", "obs_next": "B, L, 2",
              "obs_angle": "B, L, 2",
              "l2": "B, K+1", "eta_max_raw": "B", "speed_peak": "B", "ke_sum": "B",
              "human_events": "B, N", "robot_events": "B, n", "human_violations": "B, N",
              "robot_violations": "B, n", "nav_grid": "B, G, G, 2"}
    INT = ("human_events", "robot_events", "human_violations", "robot_violations")


@dataclass
class ScratchArrays(Arrays):
    """The kernels' own scratch: structure-of-arrays copies and KDE weight rows, flat rows of
    N_pad per run (kernels/fields.py, soa_row), and the robots' arrows."""

    human_x: object
    human_y: object
    human_vx: object
    human_vy: object
    pair_x: object  # Σ_k -∇U, x-component
    pair_y: object
    kde_wx: object  # the KDE's separable weight rows
    kde_wy: object
    robot_e: object  # [cos θ, sin θ]

    SHAPES = {"human_x": "B*Np", "human_y": "B*Np", "human_vx": "B*Np", "human_vy": "B*Np",
              "pair_x": "B*Np", "pair_y": "B*Np", "kde_wx": "B*G*Np", "kde_wy": "B*G*Np",
              "robot_e": "B, n, 2"}

