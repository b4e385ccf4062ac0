"""The built-in parameter tables (``[human]``, ``[obstacle]``, ``[robot]``, ``[estimator]``,
``[gains]``), each parameter declared once with :func:`taichi_evac.plugins.param`.

A declaration gives the default, the constraint (``gt=0``: "> 0", ``min=0``: ">= 0", an
integer's ``min=1``: "a positive integer"; the config loader's check and one-line error),
whether the runs of one batch may differ in the value (``per_run``, default True: the key is in
:data:`taichi_evac.params.PER_RUN_KEYS`), and the kernel row the value goes into
(``row="human_par"``, ``column=`` for a name of its own there): model.py builds its rows (HUMAN,
ROBOT, ...) from these declarations. A field that names no row reaches the kernels another way
(the initial layout, ρ*, the RBF tables) or through a column computed from several parameters
(model.PAIR).

The tables live apart from :mod:`taichi_evac.params` (which holds the Scenario and re-exports
them) because model.py reads them and params.py imports the plan (geometry.py), which imports
model.py. Units are the paper's (none); ``eq:...`` are the paper's labels, ``[S-n]`` SPEC.md's
choices.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

from .plugins import claim_options, param

VELOCITY_ESTIMATORS = ("kernel", "linear")
#: taichi_evac.human_models' entries (checked there against its registry)
HUMAN_MODELS = ("paper", "sfm", "cfsm")
#: what moves a walking model's people: our Taichi kernels, or JuPedSim 1.4 itself
#: (taichi_evac.jupedsim_engine; the extra ``pip install 'taichi-evac[jupedsim]'``)
ENGINES = ("taichi", "jupedsim")


@dataclass(frozen=True, kw_only=True)
class HumanParams:
    """Humans (eq:human model, eq:human social force; SPEC §2)."""

    # the ranges are bounded so that a padding human of the pair loop (kernels/fields.py FAR)
    # exerts an exact 0 (kernels/humans.py pair_sums_run): e^{-FAR/σ} underflows for σ <= 100
    C_r: float = param(0.02, gt=0, row=None)  # repulsion strength (model.PAIR: C_r/σ_r)
    sigma_r: float = param(0.05, gt=0, max=100.0, row=None,
                           max_error="at most 100 (lengths are in units of the domain's side)")
    C_a: float = param(0.01, gt=0, row=None)  # attraction strength
    sigma_a: float = param(0.1, gt=0, max=100.0, row=None,
                           max_error="at most 100 (lengths are in units of the domain's side)")
    friction: float = param(0.0, min=0, row="human_par", option="--friction",
                            help="γ, the humans' friction")  # not in the paper [S-4]
    # G1(x,t) = -a sin(ω t) [1, 1]
    g1_amplitude: float = param(0.01, min=0, row="human_par")
    g1_omega: float = param(math.pi / 5, min=0, row="human_par")
    # which model moves the humans (taichi_evac.human_models): "paper" (SPEC §2), or a walking
    # model in metres and seconds, "sfm" (social force) or "cfsm" (collision-free speed)
    model: str = param("paper", choices=HUMAN_MODELS, per_run=False, row=None,
                       option="--human-model",
                       help="the paper's humans, or walking pedestrians in metres (social "
                            "force, collision-free speed)")
    # walking models, per person and drawn per run: v0 ~ normal(desired_speed,
    # desired_speed_sd) truncated to ± 3 sd [m/s] (Weidmann), radius ~ uniform(radius ±
    # radius_spread) [m] (Helbing et al. 2000: 2r in [0.5, 0.7] m)
    desired_speed: float = param(1.34, gt=0, row=None)
    desired_speed_sd: float = param(0.26, min=0, row=None)
    radius: float = param(0.3, gt=0, row=None, option="--human-radius")
    radius_spread: float = param(0.05, min=0, row=None)
    # walking models: the humans' time step [s] (JuPedSim's 0.01), whole sub-steps of dt
    walk_dt: float = param(0.01, gt=0, per_run=False, row=None)
    # walking models: who moves the people, "taichi" (kernels/pedestrians.py, batched) or
    # "jupedsim" (one JuPedSim Simulation a run, coupled each control step: jupedsim_engine)
    engine: str = param("taichi", choices=ENGINES, per_run=False, row=None, option="--engine")

    #: left out of scenario dicts at their defaults (config.scenario_to_dict): the paper
    #: model's dicts, and the study hashes made from them, are those they were
    OMIT_AT_DEFAULT_KEYS = ("model", "desired_speed", "desired_speed_sd", "radius",
                            "radius_spread", "walk_dt", "engine")

    @property
    def one_exponential(self) -> bool:
        """σ_a = 2σ_r (the paper's values): e^{-r/σ_r} = (e^{-r/σ_a})², and the pair loop is
        compiled with one exponential a pair. Runs of one batch share this (see batch_key)."""
        return abs(self.sigma_a - 2.0 * self.sigma_r) <= 1e-15 * self.sigma_a


@dataclass(frozen=True, kw_only=True)
class ObstacleParams:
    """Five moving or static squares (SPEC §3)."""

    count: int = param(5, min=1, per_run=False, row=None)  # an array shape
    side: float = param(0.05, gt=0, row=None)
    # [S-5] minimum gap between squares (over the whole run)
    gap: float = param(0.02, min=0, row=None)
    # [S-5] squares stay clear of [0, robot_box]²
    robot_box: float = param(0.35, min=0, row=None)
    # dynamic: c(t) = c(0) ± amplitude sin(omega t) e_axis
    amplitude: float = param(0.1, min=0, row=None)
    omega: float = param(0.2, min=0, row=None)
    # G2 = Σ strength (x - s)/d³  [S-7]: the humans' row
    g2_strength: float = param(0.0005, min=0, row="human_par")
    g2_range: float = param(0.03, gt=0, row="human_par")
    g2_floor: float = param(0.005, gt=0, row="human_par")
    # contact = "stable": sub-steps of the G2 term for a human near a square (kernels/integrate.py;
    # a whole number, exact in float32: the kernels cast it back)
    contact_substeps: int = param(32, min=1, row="obs_par", column="substeps")


@dataclass(frozen=True, kw_only=True)
class RobotParams:
    """Robots, position controller and navigation kernel (eq:robot model, eq:position controller,
    eq:human-robot force; SPEC §5-6)."""

    k_r: float = param(0.003, min=0, row="robot_par")
    k_o: float = param(0.002, min=0, row="robot_par")
    nu: float = param(1.0, min=0, row="robot_par")  # viscosity
    mass: float = param(1.0, gt=0, row="robot_par")  # [S-10]
    distance_floor: float = param(0.01, gt=0, row="robot_par")  # [S-12]
    # [S-11] first robot at (origin, origin)
    start_origin: float = param(0.05, gt=0, row=None)
    start_spacing: float = param(0.075, gt=0, row=None)  # [S-11]
    # each robot's start, one [x, y] per robot (plan units on a plan, else in [0,1]²), inside
    # the walkable area (geometry.check); () = the array [S-11] above
    start: Tuple[Tuple[float, float], ...] = param((), row=None)
    # K̄(ξ) = a exp(-|ξ|²/w) for |ξ| < radius: the row nav_par
    K_amplitude: float = param(0.05, gt=0, row="nav_par", column="amplitude")
    K_width: float = param(0.03, gt=0, row="nav_par", column="width")
    K_radius: float = param(0.15, gt=0, row="nav_par", column="radius")
    # walking human models (metres): no robot moves faster than this [m/s] (a person's brisk
    # walk; the walking batch's guidance row holds it, human_models.GUIDANCE)
    max_speed: float = param(1.5, gt=0, row=None)

    #: left out of scenario dicts at its default: the paper model's dicts stay as they were
    OMIT_AT_DEFAULT_KEYS = ("max_speed",)

    #: left out of scenario dicts at its default (config.scenario_to_dict): the dicts, and the
    #: study hashes made from them, of scenarios without explicit starts are those they were
    OMIT_AT_DEFAULT_KEYS = ("start",)


@dataclass(frozen=True, kw_only=True)
class EstimatorParams:
    """Macro-state estimates on the grid (eq:KDE; SPEC §7)."""

    bandwidth: float = param(0.07, gt=0, row="kde_par")  # h
    # "kernel" (Nadaraya-Watson, [S-15]) or "linear" (Delaunay, SciPy): a compiled path
    velocity: str = param("kernel", choices=VELOCITY_ESTIMATORS, per_run=False, row=None,
                          option="--velocity")
    # ε in u = m / (ρ + ε)
    velocity_eps: float = param(1e-3, gt=0, row="kde_par", column="eps")
    target_sigma: float = param(0.085, gt=0, row=None)  # ρ* Gaussian width [S-16]


@dataclass(frozen=True, kw_only=True)
class ControllerGains:
    """The paper's direction controller (eq:ud, eq:ANN, eq:update law, eq:Fd, eq:controllability,
    eq:direction controller; SPEC §8)."""

    # k_ρ = k_rho / max(|∇ρ̃|, grad_floor)
    k_rho: float = param(0.05, gt=0, row="ctrl_gains")
    grad_floor: float = param(1e-8, gt=0, row="ctrl_gains")
    k_u: float = param(0.1, min=0, row="ctrl_gains")
    Gamma: float = param(0.1, min=0, row="ctrl_gains")
    k_w: float = param(0.1, min=0, row="ctrl_gains")
    k_eta: float = param(0.1, min=0, row="ctrl_gains")
    # [S-19] rbf_lattice² neurons: an array shape
    rbf_lattice: int = param(5, min=1, per_run=False, row=None)
    # [S-19] φ_k(x) = exp(-|x - c_k|² / (2 width²))
    rbf_width: float = param(0.2, gt=0, row=None)
    active_tol: float = param(1e-3, min=0, row="ctrl_gains")  # [S-20]
    # [S-21] not in the paper: |η| clip, rad/s
    eta_max: float = param(math.pi, gt=0, row="ctrl_gains")


#: the built-in tables, by their Scenario field's name, in the Scenario's order
BUILTIN_TABLES = {
    "human": HumanParams,
    "obstacle": ObstacleParams,
    "robot": RobotParams,
    "estimator": EstimatorParams,
    "gains": ControllerGains,
}

# their taichi-evac run options (--human-C-r, ..., and those declared: --friction, --velocity)
for _name, _cls in BUILTIN_TABLES.items():
    claim_options(_name, _cls)
del _name, _cls
