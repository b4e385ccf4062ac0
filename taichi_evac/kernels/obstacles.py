"""Obstacles: moving squares, the repulsive force G2 and the safeguard (SPEC §3)."""
import taichi as ti

from .. import runtime as rt
from .launch import kernel
from .fields import _f64


vec2 = ti.math.vec2

# columns of the per-run obstacle rows obs_par (B, N_OBS_PAR), filled by obstacle_rows()
AMPLITUDE, OMEGA, HALF, SUBSTEPS = range(4)
N_OBS_PAR = 4


@ti.func
def next_float(x, up: ti.template()):
    """The neighbouring float of x > 0 towards +inf (up) or 0, by its bit pattern."""
    if ti.static(_f64()):
        bits = ti.bit_cast(x, ti.i64)
        bits += 1 if ti.static(up) else -1
        x = ti.bit_cast(bits, ti.f64)
    else:
        bits = ti.bit_cast(x, ti.i32)
        bits += 1 if ti.static(up) else -1
        x = ti.bit_cast(bits, ti.f32)
    return x


@ti.func
def face_outside(c, half, up: ti.template()):
    """The face coordinate c ± half, stepped outward by ulps until |face - c| >= half: with
    rounding, c + half may still test as inside. Two extra ulps keep that true under fast-math's
    reassociation of the test. (Squares lie inside Ω, so face > 0.)"""
    f = c + half if ti.static(up) else c - half
    f = next_float(next_float(f, up), up)
    while ti.abs(f - c) < half:
        f = next_float(f, up)
    return f


@ti.func
def nearest_point_on_square(p, c, half):
    """[S-6] Nearest point of the square of centre c and half side `half` to p."""
    return ti.math.clamp(p, c - half, c + half)


@ti.func
def g2_force(p, c, half, strength, rng, floor):
    """[S-7] G2 = strength (x - s)/d³ for d <= range, d floored; s nearest point (G2 in Simulation
    study, Static obstacle)."""
    s = nearest_point_on_square(p, c, half)
    d_vec = p - s
    d = d_vec.norm()
    f = vec2(0.0, 0.0)
    if d <= rng:
        df = ti.max(d, floor)
        f = strength * d_vec / (df * df * df)
    return f


@ti.func
def push_out_of_square(p, v, c, half):
    """[S-8] not in the paper: a point strictly inside the square is put on the nearest face and its
    inward normal velocity reversed. Returns (p, v, 1 if it was inside else 0)."""
    hit = 0
    if ti.abs(p[0] - c[0]) < half and ti.abs(p[1] - c[1]) < half:
        hit = 1
        left = p[0] - (c[0] - half)
        right = (c[0] + half) - p[0]
        bottom = p[1] - (c[1] - half)
        top = (c[1] + half) - p[1]
        m = ti.min(ti.min(left, right), ti.min(bottom, top))
        if m == left:
            p[0] = face_outside(c[0], half, False)
            if v[0] > 0:
                v[0] = -v[0]
        elif m == right:
            p[0] = face_outside(c[0], half, True)
            if v[0] < 0:
                v[0] = -v[0]
        elif m == bottom:
            p[1] = face_outside(c[1], half, False)
            if v[1] > 0:
                v[1] = -v[1]
        else:
            p[1] = face_outside(c[1], half, True)
            if v[1] < 0:
                v[1] = -v[1]
    return p, v, hit


@ti.func
def obstacle_center(obs_center0: ti.template(), obs_dir: ti.template(), obs_par: ti.template(),
                    t, b, l):
    """Square l of run b at time t: c(t) = c(0) ± amplitude sin(ω t) e_axis (Simulation study,
    Dynamic obstacle: amplitude 0.1, ω 0.2)."""
    s = obs_par[b, AMPLITUDE] * ti.sin(obs_par[b, OMEGA] * t)
    return vec2(obs_center0[b, l, 0], obs_center0[b, l, 1]) + s * vec2(obs_dir[b, l, 0],
                                                                      obs_dir[b, l, 1])


@kernel
def obstacle_centers_kernel(
    obs_center0: ti.types.ndarray(ndim=3),  # (B, L, 2)
    obs_dir: ti.types.ndarray(ndim=3),  # (B, L, 2)
    t: float,
    obs_par: ti.types.ndarray(ndim=2),  # (B, N_OBS_PAR) obstacle_rows: amplitude, ω read here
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


def obstacle_rows(scenarios):
    """(B, N_OBS_PAR) float64, each run's obstacle values in the column order above: amplitude
    and ω of the motion c(t) = c0 + amplitude sin(ω t) dir, half the squares' side, and
    contact_substeps (a whole number, exact in float32 too; the kernels cast it back)."""
    import numpy as np

    rows = [[s.obstacle.amplitude, s.obstacle.omega, s.obstacle.side / 2,
             s.obstacle.contact_substeps] for s in scenarios]
    return np.asarray(rows, np.float64)
