"""Robots: the navigation kernel K̄ and the coverage (position) controller (SPEC §5-6)."""
import taichi as ti

from .. import runtime as rt
from .launch import kernel
from ..model import NAV, ROBOT
from .obstacles import nearest_on_obstacle, rotated, rotates
from .walls import edge, nearest_on_segment


vec2 = ti.math.vec2


@ti.func
def kbar(xi, amp, width, radius):
    """K̄(ξ) = amp exp(-|ξ|²/width) for |ξ| < radius, else 0 (Simulation study; eq:human-robot force)."""
    r2 = xi.dot(xi)
    k = 0.0
    if r2 < radius * radius:
        k = amp * ti.exp(-r2 / width)
    return k


@ti.func
def navigation_force(p, robot_pos: ti.template(), robot_theta: ti.template(), b, n_rob, amp, width,
                     radius):
    """F(x,t) = Σ_i K̄(x - r_i) [cos θ_i, sin θ_i]  (eq:navigation force, eq:human-robot force)."""
    f = vec2(0.0, 0.0)
    for i in range(n_rob):
        k = kbar(p - vec2(robot_pos[b, i, 0], robot_pos[b, i, 1]), amp, width, radius)
        if k != 0.0:
            th = robot_theta[b, i]
            f += k * vec2(ti.cos(th), ti.sin(th))
    return f


@ti.func
def navigation_force_e(p, robot_pos: ti.template(), robot_e: ti.template(), b, n_rob, amp, width,
                       radius):
    """F(x,t) as :func:`navigation_force`, with the arrows [cos θ_i, sin θ_i] precomputed in
    robot_e (B, n, 2) (:func:`robot_arrows`), once per run rather than once per point."""
    f = vec2(0.0, 0.0)
    for i in range(n_rob):
        k = kbar(p - vec2(robot_pos[b, i, 0], robot_pos[b, i, 1]), amp, width, radius)
        if k != 0.0:
            f += k * vec2(robot_e[b, i, 0], robot_e[b, i, 1])
    return f


@ti.func
def robot_arrows(robot_theta: ti.template(), robot_e: ti.template(), b, i):
    """robot_e[b, i] = [cos θ_i, sin θ_i], the arrow of eq:human-robot force."""
    th = robot_theta[b, i]
    robot_e[b, i, 0] = ti.cos(th)
    robot_e[b, i, 1] = ti.sin(th)


@ti.func
def coverage_repulsion(d_vec, gain, floor):
    """One term of f_i = -∇(k / |r_i - s|) = k (r_i - s)/|r_i - s|³, distance floored [S-12]
    (eq:position controller)."""
    d = ti.max(d_vec.norm(), floor)
    return gain * d_vec / (d * d * d)


@ti.func
def robot_accel_at(robot_pos: ti.template(), robot_vel: ti.template(), obs_center: ti.template(),
                   obs_angle: ti.template(), n_obs, obs_motion: ti.template(),
                   obs_edges: ti.template(), walls: ti.template(), robot_par: ti.template(),
                   robot_cmd: ti.template(), robot_cover: ti.template(),
                   robot_acc: ti.template(), b, i, turning: ti.template()):
    """robot_acc[b, i]: robot i of run b at time t (eq:position controller, [S-12])."""
    n_rob = robot_pos.shape[1]
    k_r, k_o = robot_par[b, ROBOT.k_r], robot_par[b, ROBOT.k_o]
    nu, mass = robot_par[b, ROBOT.nu], robot_par[b, ROBOT.mass]
    floor = robot_par[b, ROBOT.distance_floor]
    r = vec2(robot_pos[b, i, 0], robot_pos[b, i, 1])
    f = vec2(0.0, 0.0)
    for k in range(n_rob):
        if k != i:
            f += coverage_repulsion(r - vec2(robot_pos[b, k, 0], robot_pos[b, k, 1]), k_r, floor)
    for l in range(n_obs):  # every moving obstacle, seen at its nearest point [S-12]
        if ti.static(not turning):
            q = r - vec2(obs_center[b, l, 0], obs_center[b, l, 1])
            s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
            f += coverage_repulsion(q - s, k_o, floor)
        elif not rotates(obs_motion, b, l):
            q = r - vec2(obs_center[b, l, 0], obs_center[b, l, 1])
            s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
            f += coverage_repulsion(q - s, k_o, floor)
        else:  # in its frame, the nearest point's offset turned back
            a = obs_angle[b, l, 0]
            q = rotated(r - vec2(obs_center[b, l, 0], obs_center[b, l, 1]), -a)
            s = nearest_on_obstacle(q, obs_motion, obs_edges, b, l)
            f += coverage_repulsion(rotated(q - s, a), k_o, floor)
    # every edge of the walkable area (the unit square's four walls), seen at its nearest point
    # [S-12]
    for e in range(walls.shape[0]):
        a, b_ = edge(walls, e)
        f += coverage_repulsion(r - nearest_on_segment(r, a, b_), k_o, floor)
    v = vec2(robot_vel[b, i, 0], robot_vel[b, i, 1])
    # eq:position controller; a position law of the controller adds its command u_i and may
    # weigh the coverage term (not in the paper): τ = (c_i f_i + u_i - ν ṙ_i)/m
    u = vec2(robot_cmd[b, i, 0], robot_cmd[b, i, 1])
    tau = (robot_cover[b, i] * f + u - nu * v) / mass
    robot_acc[b, i, 0] = tau[0]
    robot_acc[b, i, 1] = tau[1]


@kernel
def robot_accel_kernel(
    robot_pos: ti.types.ndarray(ndim=3),  # (B, n, 2)
    robot_vel: ti.types.ndarray(ndim=3),  # (B, n, 2)
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) obstacles at time t
    obs_angle: ti.types.ndarray(ndim=3),  # (B, L, 2) their angles (column 0: at t)
    n_obs: int,
    obs_motion: ti.types.ndarray(ndim=3),  # (B, L, 14) model.MOTION
    obs_edges: ti.types.ndarray(ndim=4),  # (B, L, P, 8) the obstacles' edges
    walls: ti.types.ndarray(ndim=2),  # (E, 8) the walkable area's edges
    robot_par: ti.types.ndarray(ndim=2),  # (B, 5) each run's k_r, k_o, ν, m, floor (model.ROBOT)
    robot_cmd: ti.types.ndarray(ndim=3),  # (B, n, 2) a controller's force command (0: none)
    robot_cover: ti.types.ndarray(ndim=2),  # (B, n) weight of the coverage repulsion (1: the paper's)
    # outputs
    robot_acc: ti.types.ndarray(ndim=3),  # (B, n, 2)
):
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, i in ti.ndrange(robot_pos.shape[0], robot_pos.shape[1]):
        robot_accel_at(robot_pos, robot_vel, obs_center, obs_angle, n_obs, obs_motion, obs_edges,
                       walls, robot_par, robot_cmd, robot_cover, robot_acc, b, i, True)


def robot_accel(bt, m, st, c, out) -> None:
    """Launcher: ``out.robot_acc`` at time t, from the obstacles at t in ``out`` (the step itself
    does this inside integrate.move_robots_kernel). ``bt``: the batch (model.Batch); ``m``,
    ``st``, ``c``: its model, state and control parts."""
    robot_accel_kernel(st.robot_pos, st.robot_vel, out.obs_center, out.obs_angle, bt.n_obstacles,
                       m.obs_motion, m.obs_edges, m.walls, m.robot_par, c.robot_cmd,
                       c.robot_cover, out.robot_acc)


@kernel
def grid_navigation_force_kernel(
    robot_pos: ti.types.ndarray(ndim=3),  # (B, n, 2)
    robot_theta: ti.types.ndarray(ndim=2),  # (B, n)
    nav_par: ti.types.ndarray(ndim=2),  # (B, 3) each run's K̄ amplitude, width, radius
    # outputs
    grid_F: ti.types.ndarray(ndim=4),  # (B, G, G, 2)
):
    G = grid_F.shape[1]
    ti.loop_config(serialize=rt.SERIAL)
    for b, i, k in ti.ndrange(grid_F.shape[0], G, G):
        x = vec2((i + 0.5) / G, (k + 0.5) / G)
        f = navigation_force(x, robot_pos, robot_theta, b, robot_pos.shape[1], nav_par[b, NAV.amplitude],
                             nav_par[b, NAV.width], nav_par[b, NAV.radius])
        grid_F[b, i, k, 0] = f[0]
        grid_F[b, i, k, 1] = f[1]


def grid_navigation_force(m, st, dst) -> None:
    """Launcher: the navigation force F on the grid's cells into ``dst`` (B, G, G, 2), from the
    robots of state ``st`` and the K̄ rows of model ``m``."""
    grid_navigation_force_kernel(st.robot_pos, st.robot_theta, m.nav_par, dst)
