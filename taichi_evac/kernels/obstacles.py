"""Obstacles: moving squares and the repulsive force G2 (SPEC §3); kernels/integrate.py keeps
moves out of them."""
import taichi as ti

from .. import runtime as rt
from ..model import OBSTACLE
from .launch import kernel


vec2 = ti.math.vec2



@ti.func
def nearest_point_on_square(p, c, half):
    """[S-6] Nearest point of the square of centre c and half side `half` to p."""
    return ti.math.clamp(p, c - half, c + half)


@ti.func
def g2_force(p, c, half, strength, rng, floor):
    """[S-7] G2 = strength (x - s)/d³ for d <= range, d floored; s nearest point (G2 in Simulation
    study, Static obstacle)."""
    return g2_from(p, nearest_point_on_square(p, c, half), strength, rng, floor)


@ti.func
def g2_from(p, s, strength, rng, floor):
    """[S-7] G2 of one obstacle whose nearest point to p is s."""
    d_vec = p - s
    d = d_vec.norm()
    f = vec2(0.0, 0.0)
    if d <= rng:
        df = ti.max(d, floor)
        f = strength * d_vec / (df * df * df)
    return f


@ti.func
def obstacle_center(obs_center0: ti.template(), obs_dir: ti.template(), obs_par: ti.template(),
                    t, b, l):
    """Square l of run b at time t: c(t) = c(0) ± amplitude sin(ω t) e_axis (Simulation study,
    Dynamic obstacle: amplitude 0.1, ω 0.2)."""
    s = obs_par[b, OBSTACLE.amplitude] * ti.sin(obs_par[b, OBSTACLE.omega] * t)
    return vec2(obs_center0[b, l, 0], obs_center0[b, l, 1]) + s * vec2(obs_dir[b, l, 0],
                                                                      obs_dir[b, l, 1])


@kernel
def obstacle_centers_kernel(
    obs_center0: ti.types.ndarray(ndim=3),  # (B, L, 2)
    obs_dir: ti.types.ndarray(ndim=3),  # (B, L, 2)
    t: float,
    obs_par: ti.types.ndarray(ndim=2),  # (B, 4) model.OBSTACLE: amplitude, ω read here
    # outputs
    obs_center: ti.types.ndarray(ndim=3),  # (B, L, 2) at t
):
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, l in ti.ndrange(obs_center0.shape[0], obs_center0.shape[1]):
        c = obstacle_center(obs_center0, obs_dir, obs_par, t, b, l)
        for k in ti.static(range(2)):
            obs_center[b, l, k] = c[k]


def obstacle_centers(scenario, ws, t: float, out) -> None:
    """Launcher: the squares at t into `out` (B, L, 2), for snapshots and tests (the step computes
    them at t and t + dt inside humans.human_accel_kernel)."""
    obstacle_centers_kernel(ws.obs_center0, ws.obs_dir, t, ws.obs_par, out)
