"""Semi-implicit Euler, walls and moving obstacles that nothing crosses (SPEC §4, [S-8], [S-9],
[S-13]; kernels/walls.py, kernels/obstacles.py), and the "stable" obstacle contact.

contact = "paper" is the explicit step of [S-13]: G2 is evaluated once at x(t). Near an obstacle G2 is
stiff (|G2| up to strength/floor² = 20 with the paper's values, a velocity change of 2 in one step
of 0.1), so the explicit step launches humans across the room: energy that no force of the model
accounts for. contact = "stable" (not in the paper) integrates the G2 term of a human that may come
within G2's range during the step with ``contact_substeps`` semi-implicit Euler sub-steps, the
obstacles moving with them; every other force is held at its value at t, as in the explicit step.
G2 is conservative (G2 = -∇V with V(d) = strength/d, floored [S-7]), so the resolved contact gives
back what it took. A human far from every obstacle takes one sub-step: the explicit step.
"""
import math

import taichi as ti

from .. import runtime as rt
from .launch import kernel
from ..model import HUMAN, OBSTACLE
from .obstacles import (box_gap2, g2_from, g2_turning, inside_any_obstacle, nearest_on_obstacle,
                        obstacle_angle, obstacle_at, obstacle_speed, rotated, rotates,
                        stop_at_obstacles, turning_speed)
from .robots import robot_accel_at
from .walls import inside_walkable, stop_at_walls


vec2 = ti.math.vec2


@ti.func
def finish_move(p0, p, v, obs_now: ti.template(), obs: ti.template(), obs_angle: ti.template(),
                n_obs,
                obs_motion: ti.template(), obs_edges: ti.template(), walls: ti.template(), E,
                pos: ti.template(), vel: ti.template(), events: ti.template(),
                violations: ti.template(), b, j, turning: ti.template()):
    """The move p0 -> p of point j of run b, kept out of the moving obstacles
    (obstacles.stop_at_obstacles, from t to t + dt: obs_now, obs, obs_angle) and inside the walkable area
    (walls.stop_at_walls); store it and count its events: obstacles met, and violations (the
    point found outside the walkable area or inside an obstacle at t + dt, by an independent
    test: expected never)."""
    p, v, hit = stop_at_obstacles(p0, p, v, obs_now, obs, obs_angle, n_obs, obs_motion,
                                  obs_edges, b, turning)
    if hit != 0:  # counters are written only when they change: most moves meet nothing
        events[b, j] += hit
    p, v, _w = stop_at_walls(p0, p, v, walls, E)
    bad = 0
    if inside_any_obstacle(p, obs, obs_angle, 1, n_obs, obs_motion, obs_edges, b, turning):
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
               obs: ti.template(), obs_angle: ti.template(), n_obs, obs_motion: ti.template(),
               obs_edges: ti.template(), walls: ti.template(), E, dt, events: ti.template(),
               violations: ti.template(), b, j, turning: ti.template()):
    """Semi-implicit Euler [S-13] of point j of run b, then the walls and obstacles
    (finish_move)."""
    p0 = vec2(pos[b, j, 0], pos[b, j, 1])
    v = vec2(vel[b, j, 0], vel[b, j, 1]) + dt * vec2(acc[b, j, 0], acc[b, j, 1])  # [S-13]
    finish_move(p0, p0 + dt * v, v, obs_now, obs, obs_angle, n_obs, obs_motion, obs_edges, walls,
                E, pos, vel, events, violations, b, j, turning)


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


def _move_humans(turning: bool):
    """move_humans_kernel, built for batches whose obstacles may turn (`turning`) or never do."""

    @kernel
    def move_humans_kernel(
        pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
        vel: ti.types.ndarray(ndim=3),  # (B, N, 2)
        acc: ti.types.ndarray(ndim=3),  # (B, N, 2)
        obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t
        obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t + dt
        obs_angle: ti.types.ndarray(ndim=3),  # (B, L, 2) their angles at t and at t + dt
        n_obs: int,
        obs_motion: ti.types.ndarray(ndim=3),  # (B, L, 14) model.MOTION: box, edges read here
        obs_edges: ti.types.ndarray(ndim=4),  # (B, L, P, 8) their edges (kernels/obstacles.py)
        walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges (kernels/walls.py)
        dt: float,
        # outputs (pos, vel updated in place)
        events: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of obstacles met
        violations: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of violations
        speed_peak: ti.types.ndarray(ndim=1),  # (B,) kinetics_run
        ke_sum: ti.types.ndarray(ndim=1),  # (B,)
    ):
        """The humans' move (move_point: Euler, obstacles, walls), then their kinetics: one
        launch."""
        E = walls.shape[0]
        ti.loop_config(serialize=rt.SERIAL)
        for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
            move_point(pos, vel, acc, obs_center, obs_next, obs_angle, n_obs, obs_motion, obs_edges,
                       walls, E, dt, events, violations, b, j, turning)
        ti.loop_config(serialize=rt.SERIAL_SMALL)
        for b in range(pos.shape[0]):
            kinetics_run(vel, speed_peak, ke_sum, b)

    return move_humans_kernel


#: move_humans_kernel by `turning`: the second holds a turning obstacle's arithmetic
MOVE_HUMANS = {t: _move_humans(t) for t in (False, True)}
move_humans_kernel = MOVE_HUMANS[False]


def _move_robots(turning: bool):
    """move_robots_kernel, built for batches whose obstacles may turn (`turning`) or never do."""

    @kernel
    def move_robots_kernel(
        pos: ti.types.ndarray(ndim=3),  # (B, n, 2)
        vel: ti.types.ndarray(ndim=3),  # (B, n, 2)
        obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t
        obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t + dt
        obs_angle: ti.types.ndarray(ndim=3),  # (B, L, 2) their angles at t and at t + dt
        n_obs: int,
        obs_motion: ti.types.ndarray(ndim=3),  # (B, L, 14) model.MOTION
        obs_edges: ti.types.ndarray(ndim=4),  # (B, L, P, 8)
        robot_par: ti.types.ndarray(ndim=2),  # (B, 5) model.ROBOT
        robot_cmd: ti.types.ndarray(ndim=3),  # (B, n, 2) a controller's force command (0: none)
        robot_cover: ti.types.ndarray(ndim=2),  # (B, n) weight of the coverage repulsion
        robot_eta: ti.types.ndarray(ndim=2),  # (B, n) θ̇
        walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges
        dt: float,
        # outputs (pos, vel, robot_theta updated in place)
        acc: ti.types.ndarray(ndim=3),  # (B, n, 2) the robots' acceleration at t
        events: ti.types.ndarray(ndim=2),  # (B, n) int32 running count of obstacles met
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
            robot_accel_at(pos, vel, obs_center, obs_angle, n_obs, obs_motion, obs_edges, walls,
                           robot_par, robot_cmd, robot_cover, acc, b, i, turning)
        ti.loop_config(serialize=rt.SERIAL_SMALL)
        for b, i in ti.ndrange(pos.shape[0], pos.shape[1]):
            move_point(pos, vel, acc, obs_center, obs_next, obs_angle, n_obs, obs_motion, obs_edges,
                       walls, E, dt, events, violations, b, i, turning)
            th = robot_theta[b, i] + dt * robot_eta[b, i]  # eq:robot model, θ̇ = η
            th -= two_pi * ti.floor(th / two_pi)
            if th >= two_pi:  # rounding
                th -= two_pi
            robot_theta[b, i] = th

    return move_robots_kernel


#: move_robots_kernel by `turning`: the second holds a turning obstacle's arithmetic
MOVE_ROBOTS = {t: _move_robots(t) for t in (False, True)}
move_robots_kernel = MOVE_ROBOTS[False]


def _integrate_humans_stable(turning: bool):
    """integrate_humans_stable_kernel, built for batches whose obstacles may turn (`turning`) or never do."""

    @kernel
    def integrate_humans_stable_kernel(
        pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
        vel: ti.types.ndarray(ndim=3),  # (B, N, 2)
        acc: ti.types.ndarray(ndim=3),  # (B, N, 2) every force at t but G2
        obs_center0: ti.types.ndarray(ndim=3),  # (B, L, 2) the obstacles' path centres
        obs_motion: ti.types.ndarray(ndim=3),  # (B, L, 14) model.MOTION: their motion laws
        obs_edges: ti.types.ndarray(ndim=4),  # (B, L, P, 8) their edges
        obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at t
        obs_next: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at t + dt
        obs_angle: ti.types.ndarray(ndim=3),  # (B, L, 2) their angles at t and at t + dt
        n_obs: int,
        walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges
        t: float,
        dt: float,
        obs_par: ti.types.ndarray(ndim=2),  # (B, 1) model.OBSTACLE: sub-steps near an obstacle
        human_par: ti.types.ndarray(ndim=2),  # (B, 6) model.HUMAN: its G2 columns read here
        # outputs (pos, vel updated in place)
        events: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of obstacles met
        violations: ti.types.ndarray(ndim=2),  # (B, N) int32 running count of violations
        speed_peak: ti.types.ndarray(ndim=1),  # (B,) kinetics_run
        ke_sum: ti.types.ndarray(ndim=1),  # (B,)
    ):
        E = walls.shape[0]
        ti.loop_config(serialize=rt.SERIAL)
        for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
            substeps = ti.cast(obs_par[b, OBSTACLE.substeps], ti.i32)  # stored as a float: a whole number
            g2_strength, g2_range = human_par[b, HUMAN.g2_strength], human_par[b, HUMAN.g2_range]
            g2_floor = human_par[b, HUMAN.g2_floor]
            a0 = vec2(acc[b, j, 0], acc[b, j, 1])
            v = vec2(vel[b, j, 0], vel[b, j, 1])
            p0 = vec2(pos[b, j, 0], pos[b, j, 1])
            p = p0
            # an obstacle can come within G2's range during the step: how far the human and the
            # obstacle can move in dt, bounded
            reach = dt * (v.norm() + dt * a0.norm())
            m = 1
            for l in range(n_obs):
                if ti.static(not turning):
                    q = p - vec2(obs_center[b, l, 0], obs_center[b, l, 1])
                    r = g2_range + reach + dt * obstacle_speed(obs_motion, b, l)
                    if box_gap2(q, obs_motion, b, l) <= r * r:
                        s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
                        if (q - s).norm() <= r:
                            m = substeps
                elif not rotates(obs_motion, b, l):
                    q = p - vec2(obs_center[b, l, 0], obs_center[b, l, 1])
                    r = g2_range + reach + dt * obstacle_speed(obs_motion, b, l)
                    if box_gap2(q, obs_motion, b, l) <= r * r:
                        s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
                        if (q - s).norm() <= r:
                            m = substeps
                else:
                    q = rotated(p - vec2(obs_center[b, l, 0], obs_center[b, l, 1]),
                                -obs_angle[b, l, 0])
                    r = g2_range + reach + dt * turning_speed(obs_motion, b, l)
                    if box_gap2(q, obs_motion, b, l) <= r * r:
                        s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
                        if (q - s).norm() <= r:
                            m = substeps
            h = dt / m
            for k in range(m):
                g = vec2(0.0, 0.0)
                for l in range(n_obs):
                    if ti.static(not turning):
                        q = p - obstacle_at(obs_center0, obs_motion, t + k * h, b, l)
                        if box_gap2(q, obs_motion, b, l) <= g2_range * g2_range:
                            s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
                            g += g2_from(q, s, g2_strength, g2_range, g2_floor)  # [S-7]
                    elif not rotates(obs_motion, b, l):
                        q = p - obstacle_at(obs_center0, obs_motion, t + k * h, b, l)
                        if box_gap2(q, obs_motion, b, l) <= g2_range * g2_range:
                            s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
                            g += g2_from(q, s, g2_strength, g2_range, g2_floor)  # [S-7]
                    else:
                        g += g2_turning(p, obstacle_at(obs_center0, obs_motion, t + k * h, b, l),
                                        obstacle_angle(obs_motion, t + k * h, b, l), obs_motion,
                                        obs_edges, g2_strength, g2_range, g2_floor, b, l)  # [S-7]
                v = v + h * (a0 + g)  # [S-13] per sub-step
                p = p + h * v
            # the whole step's displacement checked against the obstacles and the walls
            finish_move(p0, p, v, obs_center, obs_next, obs_angle, n_obs, obs_motion, obs_edges,
                        walls, E, pos, vel, events, violations, b, j, turning)
        ti.loop_config(serialize=rt.SERIAL_SMALL)
        for b in range(pos.shape[0]):
            kinetics_run(vel, speed_peak, ke_sum, b)

    return integrate_humans_stable_kernel


#: integrate_humans_stable_kernel by `turning`: the second holds a turning obstacle's arithmetic
INTEGRATE_HUMANS_STABLE = {t: _integrate_humans_stable(t) for t in (False, True)}
integrate_humans_stable_kernel = INTEGRATE_HUMANS_STABLE[False]


def integrate(bt, m, st, c, out, t: float) -> None:
    """Launcher: move humans and robots from t to t + dt (``out.obs_center``, ``out.obs_next``
    hold the obstacles at t and t + dt; the robots' accelerations at t are computed here) and
    update the kinetic diagnostics. Under contact = "stable", ``out.human_acc`` holds every force
    but G2 (:func:`humans.human_accel`), which is integrated here. ``bt``: the batch
    (model.Batch); ``m``, ``st``, ``c``, ``out``: its model, state, control and outputs parts."""
    dt, turn, n_obs = bt.dt, bt.turning, bt.n_obstacles
    if bt.stable:
        INTEGRATE_HUMANS_STABLE[turn](
            st.human_pos, st.human_vel, out.human_acc, m.obs_center0, m.obs_motion, m.obs_edges,
            out.obs_center, out.obs_next, out.obs_angle, n_obs, m.walls, t, dt, m.obs_par,
            m.human_par, out.human_events, out.human_violations, out.speed_peak, out.ke_sum)
    else:
        MOVE_HUMANS[turn](st.human_pos, st.human_vel, out.human_acc, out.obs_center, out.obs_next,
                          out.obs_angle, n_obs, m.obs_motion, m.obs_edges, m.walls, dt,
                          out.human_events, out.human_violations, out.speed_peak, out.ke_sum)
    MOVE_ROBOTS[turn](st.robot_pos, st.robot_vel, out.obs_center, out.obs_next, out.obs_angle,
                      n_obs, m.obs_motion, m.obs_edges, m.robot_par, c.robot_cmd,
                      c.robot_cover, c.robot_eta, m.walls, dt, out.robot_acc, out.robot_events,
                      out.robot_violations, st.robot_theta)
