"""Semi-implicit Euler, walls and the obstacle safeguard (SPEC §4, [S-8], [S-9], [S-13])."""
import math

import taichi as ti

from .. import runtime as rt
from .obstacles import push_out_of_square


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


@ti.kernel
def integrate_points_kernel(
    pos: ti.types.ndarray(ndim=3),  # (B, P, 2) humans or robots
    vel: ti.types.ndarray(ndim=3),  # (B, P, 2)
    acc: ti.types.ndarray(ndim=3),  # (B, P, 2)
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t + dt
    n_obs: int,
    half: float,
    dt: float,
    # outputs (pos, vel updated in place)
    events: ti.types.ndarray(ndim=2),  # (B, P) int32 running count of safeguard events
):
    ti.loop_config(serialize=rt.SERIAL)
    for b, j in ti.ndrange(pos.shape[0], pos.shape[1]):
        v = vec2(vel[b, j, 0], vel[b, j, 1]) + dt * vec2(acc[b, j, 0], acc[b, j, 1])  # [S-13]
        p = vec2(pos[b, j, 0], pos[b, j, 1]) + dt * v
        p, v = reflect_walls(p, v)
        for l in range(n_obs):
            hit = 0
            p, v, hit = push_out_of_square(p, v, vec2(obs_center[b, l, 0], obs_center[b, l, 1]), half)
            events[b, j] += hit
        pos[b, j, 0] = p[0]
        pos[b, j, 1] = p[1]
        vel[b, j, 0] = v[0]
        vel[b, j, 1] = v[1]


@ti.kernel
def integrate_theta_kernel(
    robot_eta: ti.types.ndarray(ndim=2),  # (B, n)
    dt: float,
    # outputs
    robot_theta: ti.types.ndarray(ndim=2),  # (B, n), updated in place, kept in [0, 2π)
):
    two_pi = 2.0 * math.pi
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, i in ti.ndrange(robot_theta.shape[0], robot_theta.shape[1]):
        th = robot_theta[b, i] + dt * robot_eta[b, i]  # eq:robot model, θ̇ = η
        th -= two_pi * ti.floor(th / two_pi)
        if th >= two_pi:  # rounding
            th -= two_pi
        robot_theta[b, i] = th


def integrate(scenario, ws) -> None:
    """Move humans and robots from t to t + dt (ws.obs_next holds the obstacles at t + dt)."""
    half, dt = scenario.obstacle.side / 2, scenario.dt
    integrate_points_kernel(ws.human_pos, ws.human_vel, ws.human_acc, ws.obs_next, ws.n_obstacles,
                            half, dt, ws.human_events)
    integrate_points_kernel(ws.robot_pos, ws.robot_vel, ws.robot_acc, ws.obs_next, ws.n_obstacles,
                            half, dt, ws.robot_events)
    integrate_theta_kernel(ws.robot_eta, dt, ws.robot_theta)
