"""Plain NumPy reference of the guidance of walking pedestrians (kernels/guidance.py) and of the
robots' capped move under a walking model (kernels/pedestrians.walk_robots_kernel), one run at a
time, all pairs instead of cell lists (docs/model.md, "Guidance of walking pedestrians").

Shapes: N people, R robots; pos, vel, sign (N, 2) in metres; gone (N,) int; v0, comply, seen
(N,); wander (N, 1 + 2K); robot_pos (R, 2) in model units, robot_theta (R,). Every function
computes in the dtype of pos (float64 or float32), its scalars cast to it as the kernels'
arguments and rows are.
"""
from __future__ import annotations

import numpy as np

from ..human_models import FORCE_TIME, WALKING_SPEED, WANDER, walls_in_metres
from .model import navigation_force
from .pedestrians_params import NORM_EPS
from .walls import route_target, segments_meet


def _unit(d):
    """d/|d| (..., 2), 0 where |d| <= NORM_EPS."""
    n = np.sqrt(np.sum(d * d, axis=-1))
    ok = n > NORM_EPS
    return np.where(ok[..., None], d / np.where(ok, n, 1)[..., None], 0).astype(d.dtype)


def sees(x, y, walls):
    """(P, Q) whether the segment from x_p (P, 2) to y_q (Q, 2) meets no wall edge (E, 8)."""
    if len(walls) == 0:
        return np.ones((len(x), len(y)), bool)
    a, b = walls[:, 0:2], walls[:, 2:4]
    hit = segments_meet(x[:, None, None, :], y[None, :, None, :], a[None, None], b[None, None])
    return ~hit.any(-1)


def sees_each(x, y, walls):
    """(K,) whether the segment from x_k to y_k (K, 2 each) meets no wall edge (E, 8)."""
    if len(walls) == 0:
        return np.ones(len(x), bool)
    a, b = walls[:, 0:2], walls[:, 2:4]
    return ~segments_meet(x[:, None, :], y[:, None, :], a[None], b[None]).any(-1)


#: a waypoint counts as seen when the segment from the person to the point this fraction of the
#: way short of it meets no wall: a safe location on the plan's boundary (a waypoint on an
#: edge) is seen, as the route table's shapely test sees it
WAYPOINT_SHORT = 1e-4
#: the cells whose route entries a person weighs: its own first, then the 8 around it in row
#: order (kernels/guidance.seen_waypoint's order, which breaks ties)
AROUND = np.array([(0, 0)] + [(di, dk) for di in (-1, 0, 1) for dk in (-1, 0, 1)
                              if (di, dk) != (0, 0)])


def seen_waypoint(q, x, safe, route, routes: bool, walls, origin, unit):
    """(P, 2) each person's next waypoint (model units) as kernels/guidance.seen_waypoint: for q
    (P, 2) in model units, x (P, 2) the same points in metres (metres = origin + unit · model),
    walls (E, 8) in metres, the entry of route (G, G, 4) among its own cell's and the 8 around
    it whose waypoint the person sees (up to WAYPOINT_SHORT short of it) with the least |q - w| + rest (the first in AROUND's order on ties); its own cell's when it
    sees none; without routes the nearest safe location (walls.route_target)."""
    wp, _, _ = route_target(q, safe, route, routes)
    if not routes or len(q) == 0:
        return wp
    ft = q.dtype.type
    G = route.shape[0]
    rt = np.asarray(route, q.dtype)
    cell = np.clip(np.floor(q * G).astype(int), 0, G - 1)
    ik = cell[:, None, :] + AROUND[None]  # (P, 9, 2)
    inside = np.all((ik >= 0) & (ik < G), -1)
    ik = np.clip(ik, 0, G - 1)
    e = rt[ik[..., 0], ik[..., 1]]  # (P, 9, 4)
    w = e[..., 0:2]
    score = np.sqrt(np.sum((q[:, None, :] - w) ** 2, -1)) + e[..., 2]
    o = np.asarray(origin, q.dtype)
    wm = (o + ft(unit) * w).astype(q.dtype)
    wm = (x[:, None, :] + ft(1.0 - WAYPOINT_SHORT) * (wm - x[:, None, :])).astype(q.dtype)
    seen = np.ones(w.shape[:2], bool)
    if len(walls):
        a, b = walls[:, 0:2], walls[:, 2:4]
        seen = ~segments_meet(x[:, None, None, :], wm[:, :, None, :], a[None, None],
                              b[None, None]).any(-1)
    score = np.where(inside & seen, score, ft(np.inf))
    k = np.argmin(score, axis=1)
    pick = np.isfinite(score[np.arange(len(q)), k])
    return np.where(pick[:, None], w[np.arange(len(q)), k], wp).astype(q.dtype)


def nearest_sign(x, robots_m, vis, walls):
    """(P,) the robot each person x (P, 2) [m] sees nearest (-1: none): within vis, its segment
    crossing no wall, ties to the lower index."""
    d = robots_m[None, :, :] - x[:, None, :]
    d2 = np.sum(d * d, -1)
    ok = d2 <= vis * vis
    if ok.any():  # the line of sight of the pairs within vis only
        p, q = np.nonzero(ok)
        ok[p, q] = sees_each(x[p], robots_m[q], walls)
    d2 = np.where(ok, d2, np.inf)
    k = np.argmin(d2, axis=1) if robots_m.shape[0] else np.zeros(len(x), int)
    return np.where(ok.any(1), k, -1) if robots_m.shape[0] else np.full(len(x), -1)


def wander_direction(wander, t):
    """(N, 2) (cos φ, sin φ), φ = φ0 + σ √(2/K) Σ_k cos(ω_k t + ψ_k) (human_models.WANDER)."""
    K = WANDER["terms"]
    ft = wander.dtype.type
    s = np.zeros(len(wander), wander.dtype)
    for k in range(K):
        s = s + np.cos(wander[:, 1 + k] * ft(t) + wander[:, 1 + K + k])
    phi = wander[:, 0] + ft(WANDER["sd"] * (2.0 / K) ** 0.5) * s
    return np.stack([np.cos(phi), np.sin(phi)], -1)


def follow_direction(pos, vel, active, p, rc, walls):
    """(N, 2) Helbing's herding: normalise((1 - p) o_i + p m_i), o_i = v_i/|v_i|, m_i the mean
    velocity's direction over the visible neighbours within rc among the active people; either
    absent below WALKING_SPEED (then the other alone, or 0)."""
    ft = pos.dtype.type
    N = len(pos)
    d = pos[None, :, :] - pos[:, None, :]
    near = (np.sum(d * d, -1) <= ft(rc) ** 2) & ~np.eye(N, dtype=bool) & active[None, :]
    near &= sees(pos, pos, walls)
    count = near.sum(1)
    s = np.sum(np.where(near[..., None], vel[None, :, :], 0), axis=1).astype(pos.dtype)
    mean = np.where((count > 0)[:, None], s / np.maximum(count, 1)[:, None].astype(pos.dtype),
                    0).astype(pos.dtype)
    w2 = ft(WALKING_SPEED) ** 2
    own = np.sum(vel * vel, -1) > w2
    crowd = np.sum(mean * mean, -1) > w2
    both = _unit((1 - ft(p)) * _unit(vel) + ft(p) * _unit(mean))
    return np.where((own & crowd)[:, None], both,
                    np.where(crowd[:, None], _unit(mean),
                             np.where(own[:, None], _unit(vel), 0))).astype(pos.dtype)


def desired_directions(scenario, walk, layout, pos, vel, gone, v0, comply, wander, sign, seen,
                       robot_pos, robot_theta, t: float, signs: bool = True):
    """One run's desired directions and speeds at time t, as kernels/guidance.guidance_kernel
    computes them: returns (e0 (N, 2), v0_now (N,), sign (N, 2), seen (N,)), the last two the
    signs remembered after this look. ``scenario``: the run's (its guidance, sfm/cfsm and robot
    tables); ``walk``: human_models.WalkInfo; ``layout``: the plan (model units)."""
    ft = pos.dtype.type
    g = scenario.guidance
    unit, o = ft(walk.unit), np.asarray(walk.origin, pos.dtype)
    inv_unit = ft(1.0 / walk.unit)
    walls = np.asarray(walls_in_metres(layout.walls, walk.unit, walk.origin), pos.dtype)
    N = len(pos)
    t = ft(t)
    active = gone == 0
    sign, seen = sign.copy(), seen.copy()
    e0 = np.zeros((N, 2), pos.dtype)
    v0_now = np.zeros(N, pos.dtype)
    force = g.response == "force"
    complier = active & (comply < ft(g.compliance)) & bool(signs)
    guided = np.zeros(N, bool)
    rob = (o + unit * np.asarray(robot_pos, pos.dtype)).astype(pos.dtype)
    th = np.asarray(robot_theta, pos.dtype)
    if not force and complier.any():
        k = np.full(N, -1)
        k[complier] = nearest_sign(pos[complier], rob, ft(g.visibility), walls)
        look = complier & (k >= 0)
        kk = k[look]
        sign[look] = np.stack([np.cos(th[kk]), np.sin(th[kk])], -1)
        seen[look] = t
        guided = complier & (t - seen <= ft(g.memory))
        e0[guided] = sign[guided]
        v0_now[guided] = v0[guided]
    rest = active & ~guided
    if g.unguided == "nearest-exit" and rest.any():
        q = (pos[rest] - o) * inv_unit
        wp = seen_waypoint(q, pos[rest], np.asarray(layout.safe, pos.dtype), layout.route,
                           bool(layout.routes), walls, o, unit)
        e0[rest] = _unit(wp - q)
        v0_now[rest] = v0[rest]
    elif g.unguided == "wander":
        e0[rest] = wander_direction(wander, t)[rest]
        v0_now[rest] = v0[rest]
    elif g.unguided == "follow":
        tab = scenario.cfsm if walk.model == "cfsm" else scenario.sfm
        e = follow_direction(pos, vel, active, g.herding, tab.cutoff, walls)
        e0[rest] = e[rest]
        moving = rest & (np.sum(e * e, -1) > 0)
        v0_now[moving] = v0[moving]
    if force and complier.any():
        tau = ft(scenario.sfm.reaction_time if walk.model == "sfm" else FORCE_TIME)
        q = (pos[complier] - o) * inv_unit
        a = unit * navigation_force(q, np.asarray(robot_pos, pos.dtype), th, scenario.robot)
        u = v0_now[complier, None] * e0[complier] + tau * a
        v = np.sqrt(np.sum(u * u, -1))
        e = _unit(u)
        e0[complier] = e
        v0_now[complier] = np.where(np.sum(e * e, -1) > 0, v, 0)
    return e0, v0_now, sign, seen


def robots_step(r, rv, th, eta, cmd, cover, walls, rp, dt: float, v_max: float):
    """The robots' move under a walking model for one run (model units), as
    kernels/pedestrians.walk_robots_kernel: τ (reference.model.robot_accel), v' = v + dt τ
    capped at |v'| <= v_max, x' = x + dt v' kept inside the walls, θ' = wrap(θ + dt η).
    Returns (x', v', θ')."""
    from .control import wrap_angle
    from .model import robot_accel
    from .walls import stop_at_walls

    ft = r.dtype.type
    a = robot_accel(r, rv, None, rp, cmd=cmd, cover=cover, walls=walls)
    v = rv + ft(dt) * a
    s = np.sqrt(np.sum(v * v, -1))
    cap = ft(v_max)
    v = np.where((s > cap)[:, None], v * (cap / np.where(s > 0, s, 1))[:, None], v).astype(r.dtype)
    x, v, _ = stop_at_walls(r, r + ft(dt) * v, v, walls)
    return x, v, wrap_angle(th + ft(dt) * eta)
