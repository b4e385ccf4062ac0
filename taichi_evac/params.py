"""Parameters: frozen dataclasses holding every value of SPEC.md with its default.

Units are the paper's (none): the domain is Ω = [0, 1]², time runs in the paper's seconds.
Equation labels (``eq:...``) are the paper's ``\\label``s; ``[S-n]`` are SPEC.md's choices where the
paper is ambiguous. Every [S-n] choice is a field here so a user can change it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Tuple

from . import plugins
from .geometry import Geometry
from .plugins import PluginParams

SETUPS = ("none", "static", "dynamic")
CONTACTS = ("paper", "stable")
VELOCITY_ESTIMATORS = ("kernel", "linear")
PRECISIONS = ("f32", "f64")
ARCHES = ("cpu", "cuda", "gpu", "vulkan", "metal")


@dataclass(frozen=True, kw_only=True)
class HumanParams:
    """Humans (eq:human model, eq:human social force; SPEC §2)."""

    C_r: float = 0.02  # repulsion strength
    sigma_r: float = 0.05  # repulsion range
    C_a: float = 0.01  # attraction strength
    sigma_a: float = 0.1  # attraction range
    friction: float = 0.0  # γ: not in the paper [S-4]
    g1_amplitude: float = 0.01  # G1(x,t) = -a sin(ω t) [1, 1]
    g1_omega: float = math.pi / 5

    @property
    def one_exponential(self) -> bool:
        """σ_a = 2σ_r (the paper's values): e^{-r/σ_r} = (e^{-r/σ_a})², and the pair loop is
        compiled with one exponential a pair. Runs of one batch share this (see batch_key)."""
        return abs(self.sigma_a - 2.0 * self.sigma_r) <= 1e-15 * self.sigma_a


@dataclass(frozen=True, kw_only=True)
class ObstacleParams:
    """Five moving or static squares (SPEC §3)."""

    count: int = 5
    side: float = 0.05
    gap: float = 0.02  # [S-5] minimum gap between squares (over the whole run)
    robot_box: float = 0.35  # [S-5] squares stay clear of [0, robot_box]²
    amplitude: float = 0.1  # dynamic: c(t) = c(0) ± amplitude sin(omega t) e_axis
    omega: float = 0.2
    g2_strength: float = 0.0005  # G2 = Σ strength (x - s)/d³  [S-7]
    g2_range: float = 0.03
    g2_floor: float = 0.005
    # contact = "stable": sub-steps of the G2 term for a human near a square (kernels/integrate.py)
    contact_substeps: int = 32


@dataclass(frozen=True, kw_only=True)
class RobotParams:
    """Robots, position controller and navigation kernel (eq:robot model, eq:position controller,
    eq:human-robot force; SPEC §5-6)."""

    k_r: float = 0.003
    k_o: float = 0.002
    nu: float = 1.0  # viscosity
    mass: float = 1.0  # [S-10]
    distance_floor: float = 0.01  # [S-12]
    start_origin: float = 0.05  # [S-11] first robot at (origin, origin)
    start_spacing: float = 0.075  # [S-11]
    K_amplitude: float = 0.05  # K̄(ξ) = a exp(-|ξ|²/w) for |ξ| < radius
    K_width: float = 0.03
    K_radius: float = 0.15


@dataclass(frozen=True, kw_only=True)
class EstimatorParams:
    """Macro-state estimates on the grid (eq:KDE; SPEC §7)."""

    bandwidth: float = 0.07  # h
    velocity: str = "kernel"  # "kernel" (Nadaraya-Watson, [S-15]) or "linear" (Delaunay, SciPy)
    velocity_eps: float = 1e-3  # ε in u = m / (ρ + ε)
    target_sigma: float = 0.085  # ρ* Gaussian width [S-16]


@dataclass(frozen=True, kw_only=True)
class ControllerGains:
    """The paper's direction controller (eq:ud, eq:ANN, eq:update law, eq:Fd, eq:controllability,
    eq:direction controller; SPEC §8)."""

    k_rho: float = 0.05  # k_ρ = k_rho / max(|∇ρ̃|, grad_floor)
    grad_floor: float = 1e-8
    k_u: float = 0.1
    Gamma: float = 0.1
    k_w: float = 0.1
    k_eta: float = 0.1
    rbf_lattice: int = 5  # [S-19] rbf_lattice² neurons
    rbf_width: float = 0.2  # [S-19] φ_k(x) = exp(-|x - c_k|² / (2 width²))
    active_tol: float = 1e-3  # [S-20]
    eta_max: float = math.pi  # [S-21] not in the paper: |η| clip, rad/s


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One simulated evacuation, up to its seed. Runs of one batch share a Scenario up to its
    PER_RUN_KEYS values.

    ``safe_locations`` is a tuple of (x, y) points of the walkable area, in the plan's units
    (model units without a plan); ρ* is their mixture, weighted by ``geometry.safe_weights``.
    ``geometry`` is the plan (:mod:`taichi_evac.geometry`); the default is the paper's unit
    square. ``plugins`` holds the registered plugin tables (:mod:`taichi_evac.plugins`), each
    read and given by its name like a built-in table: ``scenario.herd.delta``,
    ``Scenario(herd=HerdParams(delta=0.05))``, ``replace(scenario, herd=...)``.
    """

    humans: int = 250
    robots: int = 16
    setup: str = "none"
    controller: str = "paper"
    safe_locations: Tuple[Tuple[float, float], ...] = ((13 / 16, 1 / 2),)
    evac_radius: float = 0.15
    T: float = 80.0
    dt: float = 0.1
    grid: int = 30
    precision: str = "f64"
    arch: str = "cpu"
    contact: str = "paper"  # "paper": the explicit step [S-13]; "stable": G2 sub-stepped near obstacles
    human: HumanParams = field(default_factory=HumanParams)
    obstacle: ObstacleParams = field(default_factory=ObstacleParams)
    robot: RobotParams = field(default_factory=RobotParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    gains: ControllerGains = field(default_factory=ControllerGains)
    plugins: PluginParams = field(default_factory=PluginParams)
    geometry: Geometry = field(default_factory=Geometry)

    def __getattr__(self, name: str):
        # only names that are no field: a plugin table (scenario.herd)
        if not name.startswith("_") and plugins.is_table(name):
            p = self.__dict__.get("plugins")
            return p.get(name) if p is not None else plugins.default(name)
        raise AttributeError(f"Scenario has no attribute {name!r}")

    @property
    def steps(self) -> int:
        """Number of iterations K = round(T / dt)."""
        return int(round(self.T / self.dt))

    @property
    def friction(self) -> float:
        return self.human.friction

    @property
    def velocity(self) -> str:
        return self.estimator.velocity

    @property
    def n_obstacles(self) -> int:
        """Moving obstacles of a run: the plan's (geometry.moving), then the setup's squares."""
        return len(self.geometry.moving) + (0 if self.setup == "none" else self.obstacle.count)


_dataclass_init = Scenario.__init__


def _scenario_init(self, **kw):
    tables = {k: kw.pop(k) for k in tuple(kw) if plugins.is_table(k)}
    _dataclass_init(self, **kw)
    if tables:  # Scenario(herd=...), replace(s, herd=...)
        object.__setattr__(self, "plugins", self.plugins.replace(**tables))


_scenario_init.__doc__ = _dataclass_init.__doc__
Scenario.__init__ = _scenario_init


# Flat keys that live in a nested table (CLI and TOML spell them at the top level).
FLAT_ALIASES = {"friction": ("human", "friction"), "velocity": ("estimator", "velocity")}
#: Every table, name -> class: the built-in ones, then the registered plugin tables
#: (:func:`taichi_evac.plugins.param_table`; the herd's is controllers/herd.py's).
TABLES = plugins.LiveTables({
    "human": HumanParams,
    "obstacle": ObstacleParams,
    "robot": RobotParams,
    "estimator": EstimatorParams,
    "gains": ControllerGains,
})
plugins.RESERVED.update(f.name for f in fields(Scenario))


#: Values that may differ between the runs of one batch (dotted: table.field). The kernels read
#: them from (B, ·) rows (human_par, robot_par, nav_par, kde_par, obs_par, ctrl_gains, and each
#: plugin table's, e.g. herd_par)
#: and from tables with one entry per run (ρ*, ∇ρ*, the RBF factors, ∇U's spectrum); gap and
#: robot_box shape each run's initial layout. The rest defines a batch, because the batch shares it:
#: - array shapes: humans, robots, grid, gains.rbf_lattice, obstacle.count, the safe locations
#:   (one (S, 2) table);
#: - the time grid, T and dt: every run takes the same steps at the same times;
#: - compiled paths: setup, controller, contact, the velocity estimator, precision, arch;
#:   among them whether σ_a = 2σ_r (HumanParams.one_exponential), for which the pair loop has a
#:   one-exponential path: runs may differ in C_r, σ_r, C_a, σ_a but not in that.
_CORE_PER_RUN_KEYS = (
    "evac_radius", "human.friction", "human.g1_amplitude", "human.g1_omega",
    "human.C_r", "human.sigma_r", "human.C_a", "human.sigma_a",
    "obstacle.side", "obstacle.gap", "obstacle.robot_box",
    "obstacle.amplitude", "obstacle.omega", "obstacle.g2_strength", "obstacle.g2_range",
    "obstacle.g2_floor", "obstacle.contact_substeps",
    "robot.k_r", "robot.k_o", "robot.nu", "robot.mass", "robot.distance_floor",
    "robot.start_origin", "robot.start_spacing",
    "robot.K_amplitude", "robot.K_width", "robot.K_radius",
    "estimator.bandwidth", "estimator.velocity_eps", "estimator.target_sigma",
    "gains.k_rho", "gains.grad_floor", "gains.Gamma", "gains.k_w", "gains.k_u", "gains.k_eta",
    "gains.active_tol", "gains.eta_max", "gains.rbf_width",
)
#: ... then the plugin tables' per-run parameters (``herd.<name>``), read when used
PER_RUN_KEYS = plugins.LiveKeys(lambda: _CORE_PER_RUN_KEYS + plugins.per_run_keys())


def per_run_values(s: Scenario) -> dict:
    """The PER_RUN_KEYS values of a scenario."""
    out = {}
    for key in PER_RUN_KEYS:
        obj, name = (s, key) if "." not in key else (getattr(s, key.split(".")[0]),
                                                     key.split(".")[1])
        out[key] = getattr(obj, name)
    return out


def batch_key(s: Scenario) -> tuple:
    """What runs of one batch must share: the scenario with its PER_RUN_KEYS values left out."""
    per_run = set(PER_RUN_KEYS)

    def shared(name, table):
        return tuple((g.name, getattr(table, g.name)) for g in fields(table)
                     if f"{name}.{g.name}" not in per_run)

    items = []
    for f in fields(s):
        v = getattr(s, f.name)
        if f.name == "plugins":  # each plugin table as if it were a field of its own
            items.extend((name, shared(name, v.get(name))) for name in plugins.tables())
            continue
        if f.name in TABLES:
            v = shared(f.name, v)
        elif f.name in per_run:
            continue
        items.append((f.name, v))
    items.append(("one_exponential", s.human.one_exponential))
    return tuple(items)


def table_fields(cls) -> tuple:
    return tuple(f.name for f in fields(cls))


__all__ = [
    "HumanParams",
    "ObstacleParams",
    "RobotParams",
    "EstimatorParams",
    "ControllerGains",
    "Geometry",
    "Scenario",
    "SETUPS",
    "CONTACTS",
    "PER_RUN_KEYS",
    "batch_key",
    "per_run_values",
    "VELOCITY_ESTIMATORS",
    "replace",
]


def __getattr__(name: str):
    # a registered table's class by its name (``from taichi_evac.params import HerdParams``)
    for cls in plugins.tables().values():
        if cls.__name__ == name:
            return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
