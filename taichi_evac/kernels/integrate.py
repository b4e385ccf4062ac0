"""Semi-implicit Euler, walls and squares that nothing crosses (SPEC §4, [S-8], [S-9], [S-13];
kernels/walls.py), and the "stable" obstacle contact.

contact = "paper" is the explicit step of [S-13]: G2 is evaluated once at x(t). Near a square G2 is
stiff (|G2| up to strength/floor² = 20 with the paper's values, a velocity change of 2 in one step
of 0.1), so the explicit step launches humans across the room: energy that no force of the model
accounts for. contact = "stable" (not in the paper) integrates the G2 term of a human that may come
within G2's range during the step with ``contact_substeps`` semi-implicit Euler sub-steps, the
squares moving with them; every other force is held at its value at t, as in the explicit step.
G2 is conservative (G2 = -∇V with V(d) = strength/d, floored [S-7]), so the resolved contact gives
back what it took. A human far from every square takes one sub-step: the explicit step.
"""
import math

import taichi as ti

from .. import runtime as rt
from .launch import kernel
from ..model import HUMAN, OBSTACLE
from .obstacles import g2_force, nearest_point_on_square
from .robots import robot_accel_at
from .walls import NO_HIT, inside_walkable, stop_at_walls, wall_eps


vec2 = ti.math.vec2


@ti.func
def square_entry(q0, d, half):
    """Where the move q0 -> q0 + d enters the open square |q| < half (centre 0), by slabs
    (Liang-Barsky): (s, axis), s in [0, 1] and the axis of the face it enters by, or (NO_HIT, -1)
    when it does not enter (a start inside counts as no entry: finish_move's check counts it).
    A move that stays on one side of a slab cannot enter: rejected first, without a division
    (most moves are far from every square)."""
    t0 = 0.0
    t1 = 1.0
    axis = -1
    miss = False
    q1 = q0 + d
    for k in ti.static(range(2)):
        if (q0[k] >= half and q1[k] >= half) or (q0[k] <= -half and q1[k] <= -half):
            miss = True
    for k in ti.static(range(2)):
        if miss:
            pass
        elif d[k] == 0.0:
            if ti.abs(q0[k]) >= half:
                miss = True
        else:
            inv = 1.0 / d[k]
            ta = (-half - q0[k]) * inv
            tb = (half - q0[k]) * inv
            lo = ti.min(ta, tb)
            if lo > t0:
                t0 = lo
                axis = k
            t1 = ti.min(t1, ti.max(ta, tb))
    s = NO_HIT
    if not miss and axis >= 0 and t0 < t1:
        s = t0
    return s, axis


@ti.func
def stop_at_squares(p0, p, v, obs_now: ti.template(), obs: ti.template(), n_obs, half, b):
    """The move p0 -> p checked against the squares, each in its own frame (from its centre at t,
    obs_now, to its centre at t + dt, obs): a move that would enter one stops WALL_EPS in front
    of the face it would enter by, carried with the square, its velocity into the face
    reflected [S-8]. Returns (p, v, 1 if stopped else 0)."""
    s_min = NO_HIT
    hit_l = -1
    hit_axis = 0
    for l in range(n_obs):
        c0 = vec2(obs_now[b, l, 0], obs_now[b, l, 1])
        c1 = vec2(obs[b, l, 0], obs[b, l, 1])
        s, axis = square_entry(p0 - c0, (p - c1) - (p0 - c0), half)
        if s < s_min:
            s_min = s
            hit_l = l
            hit_axis = axis
    hit = 0
    if hit_l >= 0:
        hit = 1
        c0 = vec2(obs_now[b, hit_l, 0], obs_now[b, hit_l, 1])
        c1 = vec2(obs[b, hit_l, 0], obs[b, hit_l, 1])
        q0 = p0 - c0
        d = (p - c1) - q0
        qa = ti.select(hit_axis == 0, q0[0], q0[1])
        sign = ti.select(qa > 0.0, 1.0, -1.0)
        n = vec2(sign, 0.0)  # the entered face's outward normal
        if hit_axis == 1:
            n = vec2(0.0, sign)
        d0 = ti.abs(qa) - half
        dn = -d.dot(n)
        stop = 0.0
        if dn > 0.0 and d0 > wall_eps():
            stop = ti.min(s_min, (d0 - wall_eps()) / dn)
        p = c1 + (q0 + stop * d)
        vn = v.dot(n)
        if vn < 0.0:
            v = v - 2.0 * vn * n
    return p, v, hit


@ti.func
def finish_move(p0, p, v, obs_now: ti.template(), obs: ti.template(), n_obs, half,
                walls: ti.template(), E, pos: ti.template(), vel: ti.template(),
                events: ti.template(), violations: ti.template(), b, j):
    """The move p0 -> p of point j of run b, kept out of the squares (stop_at_squares, from t to
    t + dt: obs_now, obs) and inside the walkable area (walls.stop_at_walls); store it and count
    its events: squares met, and violations (the point found outside the walkable area or
    inside a square at t + dt, by an independent test: expected never)."""
    p, v, hit = stop_at_squares(p0, p, v, obs_now, obs, n_obs, half, b)
    if hit != 0:  # counters are written only when they change: most moves meet nothing
        events[b, j] += hit
    p, v, _w = stop_at_walls(p0, p, v, walls, E)
    bad = 0
    for l in range(n_obs):
        q = p - vec2(obs[b, l, 0], obs[b, l, 1])
        if ti.abs(q[0]) < half and ti.abs(q[1]) < half:
            bad = 1
    if not inside_walkable(p, walls, E):
        bad = 1
    if bad != 0:
        violations[b, j] += bad
    pos[b, j, 0] = p[0]
    pos[b, j, 1] = p[1]
    vel[b, j, 0] = v[0]
    vel[b, j, 1] = v[1]


@ti.func
def move_point(pos: ti.template(), vel: ti.template(), acc: ti.template(), obs_now: ti.template(),
               obs: ti.template(), n_obs, half, walls: ti.template(), E, dt,
               events: ti.template(), violations: ti.template(), b, j):
    """Semi-implicit Euler [S-13] of point j of run b, then the walls and squares (finish_move)."""
    p0 = vec2(pos[b, j, 0], pos[b, j, 1])
    v = vec2(vel[b, j, 0], vel[b, j, 1]) + dt * vec2(acc[b, j, 0], acc[b, j, 1])  # [S-13]
    finish_move(p0, p0 + dt * v, v, obs_now, obs, n_obs, half, walls, E, pos, vel, events,
                violations, b, j)


@ti.func
def kinetics_run(vel: ti.template(), speed_peak: ti.template(), ke_sum: ti.template(), b):
    """Run b's running diagnostics after a move: its largest human speed so far, and the sum over
    moves of the humans' mean ½|v|²."""
    N = vel.shape[1]
    peak2 = 0.0
    e = 0.0
    for j in range(N):
        s2 = vel[b, j, 0] * vel[b, j, 0] + vel[b, j, 1] * vel[b, j, 1]
        peak2 = ti.max(peak2, s2)
        e += s2
    speed_peak[b] = ti.max(speed_peak[b], ti.sqrt(peak2))
    ke_sum[b] += 0.5 * e / N


@kernel
def move_humans_kernel(
    pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
    vel: ti.types.ndarray(ndim=3),  # (B, N, 2)
    acc: ti.types.ndarray(ndim=3),  # (B, N, 2)
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t
    obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t + dt
    n_obs: int,
    obs_par: ti.types.ndarray(ndim=2),  # (B, 4) model.OBSTACLE: the half side read here
    walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges (kernels/walls.py)
    dt: float,
    # outputs (pos, vel updated in place)
    events: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of squares met
    violations: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of violations
    speed_peak: ti.types.ndarray(ndim=1),  # (B,) kinetics_run
    ke_sum: ti.types.ndarray(ndim=1),  # (B,)
):
    """The humans' move (move_point: Euler, squares, walls), then their kinetics: one launch."""
    E = walls.shape[0]
    ti.loop_config(serialize=rt.SERIAL)
    for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
        move_point(pos, vel, acc, obs_center, obs_next, n_obs, obs_par[b, OBSTACLE.half], walls,
                   E, dt, events, violations, b, j)
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b in range(pos.shape[0]):
        kinetics_run(vel, speed_peak, ke_sum, b)


@kernel
def move_robots_kernel(
    pos: ti.types.ndarray(ndim=3),  # (B, n, 2)
    vel: ti.types.ndarray(ndim=3),  # (B, n, 2)
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t
    obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t + dt
    n_obs: int,
    obs_par: ti.types.ndarray(ndim=2),  # (B, 4) model.OBSTACLE: the half side read here
    robot_par: ti.types.ndarray(ndim=2),  # (B, 5) model.ROBOT
    robot_cmd: ti.types.ndarray(ndim=3),  # (B, n, 2) a controller's force command (0: none)
    robot_cover: ti.types.ndarray(ndim=2),  # (B, n) weight of the coverage repulsion
    robot_eta: ti.types.ndarray(ndim=2),  # (B, n) θ̇
    walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges
    dt: float,
    # outputs (pos, vel, robot_theta updated in place)
    acc: ti.types.ndarray(ndim=3),  # (B, n, 2) the robots' acceleration at t
    events: ti.types.ndarray(ndim=2),  # (B, n) int32 running count of squares met
    violations: ti.types.ndarray(ndim=2),  # (B, n) int32 running count of violations
    robot_theta: ti.types.ndarray(ndim=2),  # (B, n), kept in [0, 2π)
):
    """The robots' step in one launch: their accelerations at t (robots.robot_accel_at, every
    robot at once: the first loop ends before the second starts), then the move (move_point)
    and the arrows θ."""
    two_pi = 2.0 * math.pi
    E = walls.shape[0]
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, i in ti.ndrange(pos.shape[0], pos.shape[1]):
        robot_accel_at(pos, vel, obs_center, n_obs, obs_par, walls, robot_par, robot_cmd,
                       robot_cover, acc, b, i)
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, i in ti.ndrange(pos.shape[0], pos.shape[1]):
        move_point(pos, vel, acc, obs_center, obs_next, n_obs, obs_par[b, OBSTACLE.half], walls,
                   E, dt, events, violations, b, i)
        th = robot_theta[b, i] + dt * robot_eta[b, i]  # eq:robot model, θ̇ = η
        th -= two_pi * ti.floor(th / two_pi)
        if th >= two_pi:  # rounding
            th -= two_pi
        robot_theta[b, i] = th


@kernel
def integrate_humans_stable_kernel(
    pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
    vel: ti.types.ndarray(ndim=3),  # (B, N, 2)
    acc: ti.types.ndarray(ndim=3),  # (B, N, 2) every force at t but G2
    obs_center0: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacle centres at t = 0
    obs_dir: ti.types.ndarray(ndim=3),  # (B, L, 2) axis of motion (zeros when static)
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at t
    obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at t + dt
    n_obs: int,
    walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges
    t: float,
    dt: float,
    # (B, 4) model.OBSTACLE: amplitude, ω (c(t) = c0 + amplitude sin(ω t) dir),
    # half side, sub-steps near a square
    obs_par: ti.types.ndarray(ndim=2),
    human_par: ti.types.ndarray(ndim=2),  # (B, 6) model.HUMAN: its G2 columns read here
    # outputs (pos, vel updated in place)
    events: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of squares met
    violations: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of violations
    speed_peak: ti.types.ndarray(ndim=1),  # (B,) kinetics_run
    ke_sum: ti.types.ndarray(ndim=1),  # (B,)
):
    E = walls.shape[0]
    ti.loop_config(serialize=rt.SERIAL)
    for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
        amplitude, omega = obs_par[b, OBSTACLE.amplitude], obs_par[b, OBSTACLE.omega]
        half = obs_par[b, OBSTACLE.half]
        substeps = ti.cast(obs_par[b, OBSTACLE.substeps], ti.i32)  # stored as a float: a whole number
        g2_strength, g2_range = human_par[b, HUMAN.g2_strength], human_par[b, HUMAN.g2_range]
        g2_floor = human_par[b, HUMAN.g2_floor]
        a0 = vec2(acc[b, j, 0], acc[b, j, 1])
        v = vec2(vel[b, j, 0], vel[b, j, 1])
        p0 = vec2(pos[b, j, 0], pos[b, j, 1])
        p = p0
        # a square can come within G2's range during the step: how far the human and the square
        # can move in dt, bounded (the squares move at most amplitude·omega·dt)
        reach = dt * (v.norm() + dt * a0.norm()) + amplitude * omega * dt
        s0 = amplitude * ti.sin(omega * t)
        m = 1
        for l in range(n_obs):
            c = vec2(obs_center0[b, l, 0], obs_center0[b, l, 1]) + s0 * vec2(obs_dir[b, l, 0],
                                                                          obs_dir[b, l, 1])
            if (p - nearest_point_on_square(p, c, half)).norm() <= g2_range + reach:
                m = substeps
        h = dt / m
        for q in range(m):
            sq = amplitude * ti.sin(omega * (t + q * h))
            g = vec2(0.0, 0.0)
            for l in range(n_obs):
                c = vec2(obs_center0[b, l, 0], obs_center0[b, l, 1]) + sq * vec2(obs_dir[b, l, 0],
                                                                              obs_dir[b, l, 1])
                g += g2_force(p, c, half, g2_strength, g2_range, g2_floor)  # [S-7]
            v = v + h * (a0 + g)  # [S-13] per sub-step
            p = p + h * v
        # the whole step's displacement checked against the squares and the walls
        finish_move(p0, p, v, obs_center, obs_next, n_obs, half, walls, E, pos, vel, events,
                    violations, b, j)
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b in range(pos.shape[0]):
        kinetics_run(vel, speed_peak, ke_sum, b)


def integrate(scenario, ws, t: float) -> None:
    """Move humans and robots from t to t + dt (ws.obs_center, ws.obs_next hold the obstacles at
    t and t + dt; the robots' accelerations at t are computed here) and update the kinetic
    diagnostics. Under contact = "stable", ws.human_acc holds every force but G2
    (:func:`humans.human_accel`), which is integrated here."""
    dt = scenario.dt
    if scenario.contact == "stable":
        integrate_humans_stable_kernel(
            ws.human_pos, ws.human_vel, ws.human_acc, ws.obs_center0, ws.obs_dir, ws.obs_center,
            ws.obs_next, ws.n_obstacles, ws.walls, t, dt, ws.obs_par, ws.human_par,
            ws.human_events, ws.human_violations, ws.speed_peak, ws.ke_sum)
    else:
        move_humans_kernel(ws.human_pos, ws.human_vel, ws.human_acc, ws.obs_center, ws.obs_next,
                           ws.n_obstacles, ws.obs_par, ws.walls, dt, ws.human_events,
                           ws.human_violations, ws.speed_peak, ws.ke_sum)
    move_robots_kernel(ws.robot_pos, ws.robot_vel, ws.obs_center, ws.obs_next, ws.n_obstacles,
                       ws.obs_par, ws.robot_par, ws.robot_cmd, ws.robot_cover, ws.robot_eta,
                       ws.walls, dt, ws.robot_acc, ws.robot_events, ws.robot_violations,
                       ws.robot_theta)
