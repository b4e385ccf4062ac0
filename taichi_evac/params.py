"""Parameters: frozen dataclasses holding every value of SPEC.md with its default.

Units are the paper's (none): the domain is Ω = [0, 1]², time runs in the paper's seconds.
Equation labels (``eq:...``) are the paper's ``\\label``s; ``[S-n]`` are SPEC.md's choices where the
paper is ambiguous. Every [S-n] choice is a field here so a user can change it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Tuple

SETUPS = ("none", "static", "dynamic")
CONTROLLERS = ("paper", "paper-nonadaptive", "naive", "none")  # built in; see controllers/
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
    """One simulated evacuation, up to its seed. Runs of one batch share a Scenario.

    ``safe_locations`` is a tuple of (x, y) points in Ω; ρ* is their equal-weight mixture.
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
    human: HumanParams = field(default_factory=HumanParams)
    obstacle: ObstacleParams = field(default_factory=ObstacleParams)
    robot: RobotParams = field(default_factory=RobotParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    gains: ControllerGains = field(default_factory=ControllerGains)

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
        return 0 if self.setup == "none" else self.obstacle.count

    def with_(self, **flat) -> "Scenario":
        """A copy with flat keys replaced (``friction``, ``velocity`` and table keys included)."""
        from .config import scenario_from_dict, scenario_to_dict

        d = scenario_to_dict(self)
        d.update(flat)
        return scenario_from_dict(d)


# Flat keys that live in a nested table (CLI and TOML spell them at the top level).
FLAT_ALIASES = {"friction": ("human", "friction"), "velocity": ("estimator", "velocity")}
TABLES = {
    "human": HumanParams,
    "obstacle": ObstacleParams,
    "robot": RobotParams,
    "estimator": EstimatorParams,
    "gains": ControllerGains,
}


def table_fields(cls) -> tuple:
    return tuple(f.name for f in fields(cls))


__all__ = [
    "HumanParams",
    "ObstacleParams",
    "RobotParams",
    "EstimatorParams",
    "ControllerGains",
    "Scenario",
    "SETUPS",
    "CONTROLLERS",
    "VELOCITY_ESTIMATORS",
    "replace",
]
