"""Plain NumPy reference of one iteration and of one run (SPEC §8 order, §10 outputs).

Per iteration, from t = it·dt to t + dt [S-18]: obstacles at t → estimate ρ, u → controller
(θ, η) → accelerations at t → semi-implicit Euler [S-13] → the moves kept out of the moving
obstacles (from t to t + dt) and inside the walls (reference/walls.py).
"""
from __future__ import annotations

import copy
import math

import numpy as np

from .. import tables
from ..geometry import layout
from ..model import MOTION
from ..params import Scenario
from ..state import initial_run
from .control import REFERENCE_CONTROLLERS, wrap_angle
from .fields import kde, l2_norm, linear_velocity, target_density
from .model import Obstacles, g1, g2, navigation_force, pair_accel, robot_accel
from .walls import g2_edges, inside_walkable, stop_at_obstacles, stop_at_walls

STATE_KEYS = ("human_pos", "human_vel", "robot_pos", "robot_vel", "robot_theta",
              "obs_center0", "obs_motion", "obs_edges", "w_hat")


def obstacles_at(st: dict, t: float, scenario: Scenario, dtype=None) -> Obstacles:
    """The run's moving obstacles at time t (none for a run without: its state carries one unused
    slot), in `dtype` (default: the state's)."""
    c0 = np.asarray(st["obs_center0"])
    if dtype is not None:
        c0 = c0.astype(dtype)
    return Obstacles.at(c0, st["obs_motion"], st["obs_edges"], t, scenario.n_obstacles)


def obstacle_centers_at(st: dict, t: float, scenario: Scenario) -> np.ndarray:
    """(L, 2) the moving obstacles' reference points at time t (float64)."""
    return np.asarray(obstacles_at(st, t, scenario, np.float64).centers)


def obstacle_angles_at(st: dict, t: float, scenario: Scenario) -> np.ndarray:
    """(L,) the moving obstacles' angles at time t (float64)."""
    return np.asarray(obstacles_at(st, t, scenario, np.float64).angles)


def estimate(human_pos, human_vel, scenario: Scenario):
    """ρ (G, G) by eq:KDE [S-14] and u (G, G, 2) by the scenario's velocity estimator."""
    est = scenario.estimator
    mask = layout(scenario).mask if scenario.geometry.is_plan else None
    rho, u = kde(human_pos, human_vel, scenario.grid, est.bandwidth, est.velocity_eps, mask)
    if est.velocity == "linear":
        u = linear_velocity(human_pos, human_vel, scenario.grid)
    elif est.velocity != "kernel":
        raise ValueError(f"unknown velocity estimator {est.velocity!r}")
    return rho, u


def _rho_star(scenario: Scenario, ctrl_state: dict, dtype) -> np.ndarray:
    rs = ctrl_state.get("rho_star")
    if rs is None or rs.dtype != dtype or rs.shape != (scenario.grid, scenario.grid):
        if scenario.geometry.is_plan:  # the plan's ρ*: walkable cells, routes, weights
            rs = tables.target_density(scenario).astype(dtype)
        else:
            rs = target_density(scenario.safe_locations, scenario.estimator.target_sigma,
                                scenario.grid, dtype)
        ctrl_state["rho_star"] = rs
    return rs


def step(st: dict, it: int, scenario: Scenario, ctrl_state: dict) -> dict:
    """One iteration from t = it·dt to t + dt of one run (SPEC §8 order [S-18]).

    `st` holds the arrays of `initial_run` (any float dtype; the step computes in
    st["human_pos"].dtype). `ctrl_state` (mutated in place) carries "w_hat", "ud_prev",
    "Fd_prev" (and a cached "rho_star") between iterations; start with {}.
    Returns a dict with the state keys at t + dt and "diag": a dict of
    l2_error (‖ρ̃(t)‖, from the ρ of the start of the step), rho, u (the estimates at t),
    eta, eta_raw (n,), eta_raw_max_abs, safeguard_events (humans + robots),
    safeguard_humans, safeguard_robots, theta_used (θ(t) of the navigation force).
    """
    if scenario.controller not in REFERENCE_CONTROLLERS:
        raise ValueError(f"unknown controller {scenario.controller!r}")
    ctrl = ctrl_state.get("controller")
    if ctrl is None:
        ctrl = ctrl_state["controller"] = REFERENCE_CONTROLLERS[scenario.controller](scenario)
    ft = np.asarray(st["human_pos"]).dtype
    x = np.asarray(st["human_pos"])
    v = np.asarray(st["human_vel"], ft)
    r = np.asarray(st["robot_pos"], ft)
    rv = np.asarray(st["robot_vel"], ft)
    th = np.asarray(st["robot_theta"], ft)
    dt = scenario.dt
    t = it * dt
    G = scenario.grid
    op, rp, hp = scenario.obstacle, scenario.robot, scenario.human
    has_obstacles = scenario.n_obstacles > 0
    stable = scenario.contact == "stable"

    obs_t = obstacles_at(st, t, scenario, ft)  # the moving obstacles at time t
    lay = layout(scenario)
    walls = lay.walls.astype(ft)

    # 1. estimate ρ, u (eq:KDE, [S-14], [S-15])
    rho, u = estimate(x, v, scenario)
    rho_star = _rho_star(scenario, ctrl_state, ft)
    l2 = l2_norm(rho - rho_star, G)  # SPEC §10, at time t

    # 2. controller: θ(t) used by the navigation force, η(t) for θ̇, the robots' command
    w = ctrl_state.get("w_hat")
    if w is None:
        w = np.asarray(st["w_hat"], ft)
    c = ctrl.update(dict(t=t, first=it == 0, rho=rho, u=u, rho_star=rho_star, human_pos=x,
                         human_vel=v, robot_pos=r, robot_vel=rv, robot_theta=th, w_hat=w))
    th, eta, eta_raw = c["theta"], c["eta"], c["eta_raw"]
    w_new = ctrl_state["w_hat"] = c["w_hat"]

    # 3. accelerations at time t
    a_h = pair_accel(x, hp) + g1(t, hp, ft)  # eq:human model, G1
    if has_obstacles and not stable:
        a_h = a_h + g2(x, obs_t, op)  # [S-7] G2 of the moving obstacles at t
    a_h = a_h + g2_edges(x, walls, lay.g2_first, op)  # [S-7] the static obstacles
    if ctrl.navigation:
        a_h = a_h + navigation_force(x, r, th, rp)  # eq:navigation force
    a_h = a_h - hp.friction * v  # [S-4] not in the paper: friction γ (default 0)
    a_r = robot_accel(r, rv, obs_t, rp, cmd=c["cmd"], cover=c["cover"], walls=walls)

    # 4. semi-implicit Euler [S-13]; contact = "stable" sub-steps G2 near the obstacles
    if has_obstacles and stable:
        x_new, v_new = stable_contact(x, v, a_h, st, t, scenario)
    else:
        v_new = v + dt * a_h
        x_new = x + dt * v_new
    rv_new = rv + dt * a_r
    r_new = r + dt * rv_new
    th_new = wrap_angle(th + dt * eta)  # eq:robot model, θ̇ = η, θ in [0, 2π)

    # 5. the moves kept out of the moving obstacles (from t to t + dt), then inside the walls
    obs_next = obstacles_at(st, (it + 1) * dt, scenario, ft)  # time t + dt
    x_new, v_new, hit_h = stop_at_obstacles(x, x_new, v_new, obs_t, obs_next)
    r_new, rv_new, hit_r = stop_at_obstacles(r, r_new, rv_new, obs_t, obs_next)
    x_new, v_new, _ = stop_at_walls(x, x_new, v_new, walls)
    r_new, rv_new, _ = stop_at_walls(r, r_new, rv_new, walls)
    ev_h, ev_r = int(hit_h.sum()), int(hit_r.sum())
    viol = sum(int(np.sum(~inside_walkable(p, walls) | obs_next.inside(p))) for p in (x_new, r_new))

    new = dict(human_pos=x_new, human_vel=v_new, robot_pos=r_new, robot_vel=rv_new,
               robot_theta=th_new, obs_center0=st["obs_center0"], obs_motion=st["obs_motion"],
               obs_edges=st["obs_edges"], w_hat=w_new)
    new["diag"] = dict(
        l2_error=l2, rho=rho, u=u, eta=eta, eta_raw=eta_raw,
        eta_raw_max_abs=float(np.max(np.abs(eta_raw))) if eta_raw.size else 0.0,
        safeguard_events=ev_h + ev_r, safeguard_humans=ev_h, safeguard_robots=ev_r,
        violations=viol,
        theta_used=th,
    )
    return new


def stable_contact(x, v, a, st: dict, t: float, scenario: Scenario):
    """contact = "stable" (not in the paper): the move of humans from t to t + dt with G2 integrated
    in ``contact_substeps`` semi-implicit Euler sub-steps for a human that may come within G2's
    range of an obstacle during the step (the obstacles moving with the sub-steps), the other
    forces `a` held at their value at t; a human farther away takes the explicit step.
    Returns (x, v) before walls and the moves' checks."""
    op, dt = scenario.obstacle, scenario.dt
    ft = x.dtype
    reach = dt * (np.sqrt(np.sum(v * v, axis=-1)) + dt * np.sqrt(np.sum(a * a, axis=-1)))
    m_ = np.asarray(st["obs_motion"], np.float64)[:scenario.n_obstacles]
    speed = np.abs(m_[:, MOTION.omega]) * (np.linalg.norm(m_[:, 0:2], axis=1)
                                           + np.linalg.norm(m_[:, 2:4], axis=1)
                                           + (np.abs(m_[:, MOTION.spin]) + np.abs(m_[:, MOTION.swing]))
                                           * m_[:, MOTION.radius])
    obs_t = obstacles_at(st, t, scenario, ft)
    d = np.sqrt(np.sum((x[:, None, :] - obs_t.nearest(x)) ** 2, axis=-1))
    near = np.any(d <= op.g2_range + reach[:, None] + dt * speed[None, :], axis=1)
    x_new, v_new = x.copy(), v.copy()
    far = ~near
    v_new[far] = v[far] + dt * (a[far] + g2(x[far], obs_t, op))  # G2 is 0 there unless it reaches
    x_new[far] = x[far] + dt * v_new[far]
    m = op.contact_substeps
    h = dt / m
    p, q_v, a_n = x[near], v[near], a[near]
    for q in range(m):
        obs_q = obstacles_at(st, t + q * h, scenario, ft)
        q_v = q_v + h * (a_n + g2(p, obs_q, op))
        p = p + h * q_v
    x_new[near], v_new[near] = p, q_v
    return x_new, v_new


def evacuation_rate(human_pos, scenario: Scenario) -> float:
    """Fraction of humans within evac_radius of any safe location (SPEC §10)."""
    x = np.asarray(human_pos, np.float64)
    mus = layout(scenario).safe
    d = np.sqrt(np.sum((x[:, None, :] - mus[None, :, :]) ** 2, axis=-1))
    return float(np.mean(np.any(d < scenario.evac_radius, axis=1))) if len(x) else 0.0


def _snapshot(st: dict, t: float, rho, u, theta_used, scenario: Scenario) -> dict:
    """State at time t before the iteration moves anything. robot_theta is the stored θ;
    robot_theta_used the θ(t) of the navigation force (they differ for controllers that set θ)."""
    return dict(t=float(t), human_pos=np.array(st["human_pos"]),
                human_vel=np.array(st["human_vel"]), robot_pos=np.array(st["robot_pos"]),
                robot_theta=np.array(st["robot_theta"]),
                robot_theta_used=np.array(theta_used), rho=np.array(rho), u=np.array(u),
                obs_center=obstacle_centers_at(st, t, scenario),
                obs_angle=obstacle_angles_at(st, t, scenario))


def _finite(st: dict) -> bool:
    return all(np.all(np.isfinite(st[k])) for k in ("human_pos", "human_vel", "robot_pos",
                                                     "robot_vel", "robot_theta", "w_hat"))


def simulate(scenario: Scenario, seed: int, run: int = 0, snapshot_times=(), *,
             dtype=np.float64) -> dict:
    """One run of K = scenario.steps iterations from `initial_run(scenario, seed, run)`.

    Returns evacuation_rate (float, at T), l2_error (K+1,) (entry k at time k·dt; the last from
    a KDE of the final state), safeguard_events (int), eta_max_raw (float, max |η| before the
    clip), nonfinite (bool), peak_speed (largest human speed over the run), kinetic_energy (the
    humans' mean ½|v|² averaged over the K moves), snapshots (list of dicts t, human_pos, human_vel, robot_pos,
    robot_theta, robot_theta_used, rho, u, obs_center, taken at iteration round(t/dt) before it
    moves anything; t = T uses the final state). `dtype` (not in the brief's signature): the working precision.
    """
    K = scenario.steps
    dt = scenario.dt
    snap_it = {}
    for ts in snapshot_times:
        k = int(round(float(ts) / dt))
        if not 0 <= k <= K:
            raise ValueError(f"snapshot time {ts} outside [0, T={scenario.T}]")
        snap_it.setdefault(k, []).append(float(ts))
    st = {k: np.asarray(a, dtype=dtype) for k, a in initial_run(scenario, seed, run).items()}
    ctrl_state: dict = {}
    l2 = np.empty(K + 1)
    events = 0
    violations = 0
    eta_max = 0.0
    peak = 0.0
    ke = 0.0
    nonfinite = False
    snaps = []
    for it in range(K):
        out = step(st, it, scenario, ctrl_state)
        d = out.pop("diag")
        l2[it] = d["l2_error"]
        events += d["safeguard_events"]
        violations += d["violations"]
        eta_max = max(eta_max, d["eta_raw_max_abs"])
        for _ in snap_it.get(it, ()):
            snaps.append(_snapshot(st, it * dt, d["rho"], d["u"], d["theta_used"], scenario))
        st = out
        s2 = np.sum(np.asarray(st["human_vel"], np.float64) ** 2, axis=-1)
        peak = max(peak, float(np.sqrt(s2.max())) if s2.size else 0.0)
        ke += 0.5 * float(s2.mean()) if s2.size else 0.0
        if not nonfinite and not (_finite(st) and math.isfinite(d["l2_error"])
                                  and math.isfinite(d["eta_raw_max_abs"])):
            nonfinite = True
    rho, u = estimate(st["human_pos"], st["human_vel"], scenario)
    l2[K] = l2_norm(rho - _rho_star(scenario, ctrl_state, rho.dtype), scenario.grid)
    th_final = st["robot_theta"]
    if K in snap_it:  # the arrows the controller would use at T, from a copy of its state
        probe = copy.deepcopy(ctrl_state["controller"])
        th_final = probe.update(dict(
            t=K * dt, first=False, rho=rho, u=u, rho_star=_rho_star(scenario, ctrl_state, rho.dtype),
            human_pos=st["human_pos"], human_vel=st["human_vel"], robot_pos=st["robot_pos"],
            robot_vel=st["robot_vel"], robot_theta=st["robot_theta"],
            w_hat=ctrl_state["w_hat"]))["theta"]
    for _ in snap_it.get(K, ()):
        snaps.append(_snapshot(st, K * dt, rho, u, th_final, scenario))
    nonfinite = nonfinite or not math.isfinite(l2[K])
    snaps.sort(key=lambda s: s["t"])
    return dict(evacuation_rate=evacuation_rate(st["human_pos"], scenario), l2_error=l2,
                safeguard_events=int(events), violations=int(violations),
                eta_max_raw=float(eta_max),
                nonfinite=bool(nonfinite), peak_speed=peak, kinetic_energy=ke / max(K, 1),
                snapshots=snaps)
