"""Macro-states on the grid: KDE density and kernel velocity field, grid derivatives, ∇U∗ρ and
integrals (eq:KDE; SPEC §1, §7).

The Gaussian KDE factorises in x and y: exp(-|x_a - x_j|²/2h²) = wx[j, i] wy[j, k], so the weights
are two rows of G numbers per human and the grid sum is a small product per cell (a gather).
"""
import math

import taichi as ti

vec2 = ti.math.vec2


@ti.func
def gaussian_1d(d, h):
    """One factor of the Gaussian kernel H((x - x_j)/h) (eq:KDE), without its normalisation."""
    return ti.exp(-0.5 * (d / h) * (d / h))


@ti.kernel
def kde_weights_kernel(
    human_pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
    h: float,
    # outputs
    wx: ti.types.ndarray(ndim=3),  # (B, N, G)
    wy: ti.types.ndarray(ndim=3),  # (B, N, G)
):
    G = wx.shape[2]
    for b, j, i in ti.ndrange(human_pos.shape[0], human_pos.shape[1], G):
        xc = (i + 0.5) / G
        wx[b, j, i] = gaussian_1d(xc - human_pos[b, j, 0], h)
        wy[b, j, i] = gaussian_1d(xc - human_pos[b, j, 1], h)


@ti.kernel
def kde_fields_kernel(
    wx: ti.types.ndarray(ndim=3),  # (B, N, G)
    wy: ti.types.ndarray(ndim=3),  # (B, N, G)
    human_vel: ti.types.ndarray(ndim=3),  # (B, N, 2)
    h: float,
    eps: float,
    # outputs
    rho: ti.types.ndarray(ndim=3),  # (B, G, G)
    u: ti.types.ndarray(ndim=4),  # (B, G, G, 2)
):
    N, G = wx.shape[1], wx.shape[2]
    norm = 1.0 / (N * h * h * 2.0 * math.pi)  # 1/(N h²) and H's 1/(2π)
    for b, i, k in ti.ndrange(wx.shape[0], G, G):
        r = 0.0
        m = vec2(0.0, 0.0)
        for j in range(N):
            w = wx[b, j, i] * wy[b, j, k]
            r += w
            m += w * vec2(human_vel[b, j, 0], human_vel[b, j, 1])
        rho[b, i, k] = norm * r  # eq:KDE, not renormalised [S-14]
        uu = (norm * m) / (norm * r + eps)  # Nadaraya-Watson u = m/(ρ + ε) [S-15]
        u[b, i, k, 0] = uu[0]
        u[b, i, k, 1] = uu[1]


@ti.func
def grid_diff(f: ti.template(), b, i, k, c, axis, G, dx):
    """[S-2] ∂f/∂x_axis at cell (i, k) of component c: central inside, one-sided at the edges
    (numpy.gradient). f is (B, G, G, C)."""
    d = 0.0
    if axis == 0:
        if i == 0:
            d = (f[b, 1, k, c] - f[b, 0, k, c]) / dx
        elif i == G - 1:
            d = (f[b, G - 1, k, c] - f[b, G - 2, k, c]) / dx
        else:
            d = (f[b, i + 1, k, c] - f[b, i - 1, k, c]) / (2.0 * dx)
    else:
        if k == 0:
            d = (f[b, i, 1, c] - f[b, i, 0, c]) / dx
        elif k == G - 1:
            d = (f[b, i, G - 1, c] - f[b, i, G - 2, c]) / dx
        else:
            d = (f[b, i, k + 1, c] - f[b, i, k - 1, c]) / (2.0 * dx)
    return d


@ti.func
def grid_diff_scalar(f: ti.template(), b, i, k, axis, G, dx):
    """[S-2] as grid_diff for a scalar field f (B, G, G)."""
    d = 0.0
    if axis == 0:
        if i == 0:
            d = (f[b, 1, k] - f[b, 0, k]) / dx
        elif i == G - 1:
            d = (f[b, G - 1, k] - f[b, G - 2, k]) / dx
        else:
            d = (f[b, i + 1, k] - f[b, i - 1, k]) / (2.0 * dx)
    else:
        if k == 0:
            d = (f[b, i, 1] - f[b, i, 0]) / dx
        elif k == G - 1:
            d = (f[b, i, G - 1] - f[b, i, G - 2]) / dx
        else:
            d = (f[b, i, k + 1] - f[b, i, k - 1]) / (2.0 * dx)
    return d


@ti.kernel
def gradient_kernel(
    f: ti.types.ndarray(ndim=3),  # (B, G, G)
    # outputs
    grad: ti.types.ndarray(ndim=4),  # (B, G, G, 2)
):
    G = f.shape[1]
    dx = 1.0 / G
    for b, i, k in ti.ndrange(f.shape[0], G, G):
        grad[b, i, k, 0] = grid_diff_scalar(f, b, i, k, 0, G, dx)
        grad[b, i, k, 1] = grid_diff_scalar(f, b, i, k, 1, G, dx)


@ti.func
def conv_gradU_at(rho: ti.template(), tab: ti.template(), b, i, k, G, dx):
    """[S-17] (∇U∗ρ)(x_a) = Σ_b ∇U(x_a - x_b) ρ(x_b) Δx², ∇U tabulated by cell offset."""
    acc = vec2(0.0, 0.0)
    for ib, kb in ti.ndrange(G, G):
        r = rho[b, ib, kb]
        acc += r * vec2(tab[i - ib + G - 1, k - kb + G - 1, 0], tab[i - ib + G - 1, k - kb + G - 1, 1])
    return acc * dx * dx


@ti.kernel
def conv_gradU_kernel(
    rho: ti.types.ndarray(ndim=3),  # (B, G, G)
    tab: ti.types.ndarray(ndim=3),  # (2G-1, 2G-1, 2) ∇U at cell offsets
    # outputs
    out: ti.types.ndarray(ndim=4),  # (B, G, G, 2)
):
    G = rho.shape[1]
    dx = 1.0 / G
    for b, i, k in ti.ndrange(rho.shape[0], G, G):
        c = conv_gradU_at(rho, tab, b, i, k, G, dx)
        out[b, i, k, 0] = c[0]
        out[b, i, k, 1] = c[1]


@ti.kernel
def l2_error_kernel(
    rho: ti.types.ndarray(ndim=3),  # (B, G, G)
    rho_star: ti.types.ndarray(ndim=2),  # (G, G)
    it: int,
    # outputs
    l2: ti.types.ndarray(ndim=2),  # (B, K+1), column `it` written
):
    G = rho.shape[1]
    dx = 1.0 / G
    for b in range(rho.shape[0]):
        s = 0.0
        for i, k in ti.ndrange(G, G):
            d = rho[b, i, k] - rho_star[i, k]
            s += d * d
        l2[b, it] = ti.sqrt(s * dx * dx)  # ‖ρ̃‖_{L²(Ω)} (SPEC §10)


def estimate(scenario, ws) -> None:
    """ρ and u of the current human state into ws.rho, ws.u (eq:KDE, [S-15])."""
    est = scenario.estimator
    kde_weights_kernel(ws.human_pos, est.bandwidth, ws.kde_wx, ws.kde_wy)
    kde_fields_kernel(ws.kde_wx, ws.kde_wy, ws.human_vel, est.bandwidth, est.velocity_eps,
                      ws.rho, ws.u)
