"""Semi-implicit Euler, walls and the obstacle safeguard (SPEC §4, [S-8], [S-9], [S-13]), and the
"stable" obstacle contact.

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
from .obstacles import (AMPLITUDE, HALF, OMEGA, SUBSTEPS, g2_force, nearest_point_on_square,
                        push_out_of_square)
from .robots import robot_accel_at


vec2 = ti.math.vec2


@ti.func
def reflect_walls(p, v):
    """[S-9] zero flux (eq:BC) at the particle scale: fold the position back into [0,1]² and
    reverse the normal velocity; a final clamp guards steps longer than the domain."""
    for c in ti.static(range(2)):
        if p[c] < 0.0:
            p[c] = -p[c]
            v[c] = -v[c]
        elif p[c] > 1.0:
            p[c] = 2.0 - p[c]
            v[c] = -v[c]
        p[c] = ti.math.clamp(p[c], 0.0, 1.0)
    return p, v


@ti.func
def finish_move(p, v, obs: ti.template(), n_obs, half, pos: ti.template(), vel: ti.template(),
                events: ti.template(), b, j):
    """Walls [S-9], then the safeguard against the squares obs (B, L, 2) at t + dt [S-8]; store
    the point's new position and velocity and count its safeguard events."""
    p, v = reflect_walls(p, v)
    for l in range(n_obs):
        hit = 0
        p, v, hit = push_out_of_square(p, v, vec2(obs[b, l, 0], obs[b, l, 1]), half)
        events[b, j] += hit
    pos[b, j, 0] = p[0]
    pos[b, j, 1] = p[1]
    vel[b, j, 0] = v[0]
    vel[b, j, 1] = v[1]


@ti.func
def move_point(pos: ti.template(), vel: ti.template(), acc: ti.template(), obs: ti.template(),
               n_obs, half, dt, events: ti.template(), b, j):
    """Semi-implicit Euler [S-13] of point j of run b, then walls and safeguard (finish_move)."""
    v = vec2(vel[b, j, 0], vel[b, j, 1]) + dt * vec2(acc[b, j, 0], acc[b, j, 1])  # [S-13]
    p = vec2(pos[b, j, 0], pos[b, j, 1]) + dt * v
    finish_move(p, v, obs, n_obs, half, pos, vel, events, b, j)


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
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t + dt
    n_obs: int,
    obs_par: ti.types.ndarray(ndim=2),  # (B, N_OBS_PAR) obstacle_rows: the half side read here
    dt: float,
    # outputs (pos, vel updated in place)
    events: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of safeguard events
    speed_peak: ti.types.ndarray(ndim=1),  # (B,) kinetics_run
    ke_sum: ti.types.ndarray(ndim=1),  # (B,)
):
    """The humans' move (move_point: Euler, walls, safeguard), then their kinetics: one launch."""
    ti.loop_config(serialize=rt.SERIAL)
    for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
        move_point(pos, vel, acc, obs_center, n_obs, obs_par[b, HALF], dt, events, b, j)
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
    obs_par: ti.types.ndarray(ndim=2),  # (B, N_OBS_PAR) obstacle_rows: the half side read here
    robot_par: ti.types.ndarray(ndim=2),  # (B, 5) robots.robot_rows
    robot_cmd: ti.types.ndarray(ndim=3),  # (B, n, 2) a controller's force command (0: none)
    robot_cover: ti.types.ndarray(ndim=2),  # (B, n) weight of the coverage repulsion
    robot_eta: ti.types.ndarray(ndim=2),  # (B, n) θ̇
    dt: float,
    # outputs (pos, vel, robot_theta updated in place)
    acc: ti.types.ndarray(ndim=3),  # (B, n, 2) the robots' acceleration at t
    events: ti.types.ndarray(ndim=2),  # (B, n) int32 running count of safeguard events
    robot_theta: ti.types.ndarray(ndim=2),  # (B, n), kept in [0, 2π)
):
    """The robots' step in one launch: their accelerations at t (robots.robot_accel_at, every
    robot at once: the first loop ends before the second starts), then the move (move_point)
    and the arrows θ."""
    two_pi = 2.0 * math.pi
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, i in ti.ndrange(pos.shape[0], pos.shape[1]):
        robot_accel_at(pos, vel, obs_center, n_obs, obs_par, robot_par, robot_cmd, robot_cover,
                       acc, b, i)
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, i in ti.ndrange(pos.shape[0], pos.shape[1]):
        move_point(pos, vel, acc, obs_next, n_obs, obs_par[b, HALF], dt, events, b, i)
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
    obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at t + dt (the safeguard's)
    n_obs: int,
    t: float,
    dt: float,
    # (B, N_OBS_PAR) obstacles.obstacle_rows: amplitude, ω (c(t) = c0 + amplitude sin(ω t) dir),
    # half side, sub-steps near a square
    obs_par: ti.types.ndarray(ndim=2),
    human_par: ti.types.ndarray(ndim=2),  # (B, 6) humans.human_rows: G2 in columns 3, 4, 5
    # outputs (pos, vel updated in place)
    events: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of safeguard events
    speed_peak: ti.types.ndarray(ndim=1),  # (B,) kinetics_run
    ke_sum: ti.types.ndarray(ndim=1),  # (B,)
):
    ti.loop_config(serialize=rt.SERIAL)
    for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
        amplitude, omega, half = obs_par[b, AMPLITUDE], obs_par[b, OMEGA], obs_par[b, HALF]
        substeps = ti.cast(obs_par[b, SUBSTEPS], ti.i32)  # stored as a float: a whole number
        g2_strength, g2_range, g2_floor = human_par[b, 3], human_par[b, 4], human_par[b, 5]
        a0 = vec2(acc[b, j, 0], acc[b, j, 1])
        v = vec2(vel[b, j, 0], vel[b, j, 1])
        p = vec2(pos[b, j, 0], pos[b, j, 1])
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
        finish_move(p, v, obs_next, n_obs, half, pos, vel, events, b, j)  # [S-8] at t + dt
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
            ws.human_pos, ws.human_vel, ws.human_acc, ws.obs_center0, ws.obs_dir, ws.obs_next,
            ws.n_obstacles, t, dt, ws.obs_par, ws.human_par, ws.human_events, ws.speed_peak,
            ws.ke_sum)
    else:
        move_humans_kernel(ws.human_pos, ws.human_vel, ws.human_acc, ws.obs_next, ws.n_obstacles,
                           ws.obs_par, dt, ws.human_events, ws.speed_peak, ws.ke_sum)
    move_robots_kernel(ws.robot_pos, ws.robot_vel, ws.obs_center, ws.obs_next, ws.n_obstacles,
                       ws.obs_par, ws.robot_par, ws.robot_cmd, ws.robot_cover, ws.robot_eta, dt,
                       ws.robot_acc, ws.robot_events, ws.robot_theta)
