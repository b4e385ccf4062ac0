"""Plain NumPy/SciPy reference of the macro-states on the grid (SPEC §1, §7; eq:KDE).

Grid arrays are indexed [i, k] with cell centre x_a = ((i+½)/G, (k+½)/G): the first index is x.
Every spatial integral is Σ_a f(x_a) Δx², Δx = 1/G [S-1]. Functions compute in the dtype of
their array inputs (float64 or float32).
"""
from __future__ import annotations

import functools
import math

import numpy as np
import scipy.signal

from ..params import HumanParams
from .model import grad_U


def grid_centers(G: int, dtype=np.float64) -> np.ndarray:
    """Cell centres (i + ½)/G, i = 0..G-1 [S-1].  -> (G,)."""
    return ((np.arange(G, dtype=np.float64) + 0.5) / G).astype(dtype)


def grid_points(G: int, dtype=np.float64) -> np.ndarray:
    """All cell centres, [i, k] -> ((i+½)/G, (k+½)/G).  -> (G, G, 2)."""
    c = grid_centers(G, dtype)
    X, Y = np.meshgrid(c, c, indexing="ij")
    return np.stack([X, Y], axis=-1)


def integrate(f: np.ndarray, G: int):
    """∫_Ω f dx ≈ Σ_a f(x_a) Δx² over the two leading grid axes [S-1]."""
    f = np.asarray(f)
    return f.sum(axis=(0, 1)) * (1.0 / G) ** 2


def _gauss_1d(c: np.ndarray, x: np.ndarray, h: float) -> np.ndarray:
    """exp(-(c_i - x_j)²/(2h²)), (G,), (N,) -> (G, N)."""
    d = c[:, None] - x[None, :]
    return np.exp(-(d * d) / (2 * h * h))


def kde(human_pos: np.ndarray, human_vel: np.ndarray, G: int, h: float, eps: float,
        mask: np.ndarray | None = None):
    """Density and Nadaraya-Watson velocity on the grid.

    ρ(x_a) = 1/(N h²) Σ_j H((x_a - x_j)/h), H(z) = exp(-|z|²/2)/(2π) (eq:KDE), not renormalised
    [S-14]; m(x_a) = 1/(N h²) Σ_j H(·) v_j and u = m/(ρ + ε) [S-15].
    The Gaussian is separable, H = (1/2π) e^{-dx²/2h²} e^{-dy²/2h²}: the sums over j are matrix
    products of the 1-D factors (exact, not an approximation).
    With a walkable-cell mask (G, G) (a plan), each human's kernel is scaled to mass 1 on the
    walkable cells, M_j = Σ_{a walkable} H_j(x_a) Δx² / h², and ρ, m are 0 off them.
    (N, 2), (N, 2) -> rho (G, G), u (G, G, 2).
    """
    x = np.asarray(human_pos)
    v = np.asarray(human_vel, dtype=x.dtype)
    N = x.shape[0]
    c = grid_centers(G, x.dtype)
    Ex = _gauss_1d(c, x[:, 0], h)  # (G, N) factor in x, first grid index
    Ey = _gauss_1d(c, x[:, 1], h)  # (G, N) factor in y, second grid index
    norm = 1.0 / (N * h * h * 2 * math.pi)  # 1/(N h²) · 1/(2π)
    if mask is not None:
        mk = np.asarray(mask, x.dtype)
        M = np.einsum("ij,ik,kj->j", Ex, mk, Ey) * ((1.0 / G) ** 2 / (2 * math.pi * h * h))
        Ex = Ex / np.where(M > 0, M, 1)[None, :]
    rho = norm * (Ex @ Ey.T)  # eq:KDE  [S-14]
    m = np.stack([norm * ((Ex * v[:, 0]) @ Ey.T), norm * ((Ex * v[:, 1]) @ Ey.T)], axis=-1)
    if mask is not None:
        rho = rho * mk
        m = m * mk[..., None]
    u = m / (rho + eps)[..., None]  # [S-15] Nadaraya-Watson
    return rho, u


def linear_velocity(human_pos: np.ndarray, human_vel: np.ndarray, G: int) -> np.ndarray:
    """Delaunay linear interpolation of the v_j at the cell centres, 0 outside the convex hull
    (the paper's "linear interpolation"; SPEC §7, SciPy, CPU only).  -> (G, G, 2)."""
    from scipy.interpolate import LinearNDInterpolator
    from scipy.spatial import QhullError

    x = np.asarray(human_pos)
    pts = grid_points(G, np.float64).reshape(-1, 2)
    try:
        interp = LinearNDInterpolator(np.asarray(x, np.float64),
                                      np.asarray(human_vel, np.float64), fill_value=0.0)
        u = interp(pts)
    except (QhullError, ValueError):  # fewer than 3 humans or all collinear: empty hull
        u = np.zeros((G * G, 2))
    return u.reshape(G, G, 2).astype(x.dtype)


def grid_gradient(f: np.ndarray, dx: float) -> np.ndarray:
    """[S-2] ∇f with second-order central differences inside and first-order one-sided ones at
    the edges, i.e. numpy.gradient; component 0 = ∂/∂x (first index).  (G, G) -> (G, G, 2)."""
    gx, gy = np.gradient(np.asarray(f), dx)  # [S-2]
    return np.stack([gx, gy], axis=-1)


def target_density(safe_locations, sigma: float, G: int, dtype=np.float64) -> np.ndarray:
    """ρ* [S-16]: equal-weight mixture of Gaussians of width σ at the safe locations, each
    normalised so that its grid integral Σ_a ρ Δx² is 1 (the paper's 1/(2πσ) misses a square).
    -> (G, G)."""
    X = grid_points(G, np.float64)
    mus = np.asarray(safe_locations, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((G, G))
    for mu in mus:
        g = np.exp(-np.sum((X - mu) ** 2, axis=-1) / (2 * sigma * sigma))
        out += g / integrate(g, G)  # [S-16] grid integral 1
    return (out / len(mus)).astype(dtype)


@functools.lru_cache(maxsize=16)
def _gradU_stencil(G: int, hp: HumanParams, dtype_str: str) -> np.ndarray:
    """∇U at every grid offset (di, dk)/G, di, dk in -(G-1)..G-1, ∇U(0) = 0.  (2G-1, 2G-1, 2)."""
    off = np.arange(-(G - 1), G, dtype=np.float64) / G
    X, Y = np.meshgrid(off, off, indexing="ij")
    k = grad_U(np.stack([X, Y], axis=-1), hp).astype(np.dtype(dtype_str))
    k.setflags(write=False)  # cached: shared between calls
    return k


def conv_gradU(rho: np.ndarray, hp: HumanParams, G: int) -> np.ndarray:
    """[S-17] (∇U∗ρ)(x_a) = Σ_b ∇U(x_a - x_b) ρ(x_b) Δx², ∇U(0) = 0 (eq:Fd's ∇U∗ρ).

    A direct (non-FFT) discrete convolution with the stencil of ∇U at every grid offset: the
    'valid' part of the full convolution is exactly the sum over b for every a.
    (G, G) -> (G, G, 2)."""
    rho = np.asarray(rho)
    K = _gradU_stencil(G, hp, rho.dtype.str)
    dA = (1.0 / G) ** 2
    out = [scipy.signal.convolve2d(rho, K[..., c], mode="valid") for c in range(2)]  # [S-17]
    return (np.stack(out, axis=-1) * dA).astype(rho.dtype, copy=False)


def conv_gradU_bruteforce(rho: np.ndarray, hp: HumanParams, G: int) -> np.ndarray:
    """The same sum as conv_gradU as an explicit double loop over cells (for tests; slow)."""
    rho = np.asarray(rho)
    X = grid_points(G, rho.dtype)
    out = np.zeros((G, G, 2), dtype=rho.dtype)
    for i in range(G):
        for k in range(G):
            xi = X[i, k] - X  # (G, G, 2) x_a - x_b
            out[i, k] = np.sum(grad_U(xi, hp) * rho[..., None], axis=(0, 1)) / G ** 2
    return out


def convective(u: np.ndarray, dx: float, mask=None) -> np.ndarray:
    """(u·∇)u component-wise with the grid derivatives of [S-2]:
    [(u·∇)u]_c = u_x ∂_x u_c + u_y ∂_y u_c (eq:momentum, eq:Fd); with a walkable mask, the
    walls' one-sided derivatives (tables.masked_gradient).  (G, G, 2) -> (G, G, 2)."""
    from ..tables import masked_gradient

    u = np.asarray(u)
    out = np.empty_like(u)
    for c in range(2):
        g = (grid_gradient(u[..., c], dx) if mask is None
             else masked_gradient(u[..., c], mask, dx).astype(u.dtype))
        out[..., c] = u[..., 0] * g[..., 0] + u[..., 1] * g[..., 1]
    return out


def rbf_basis(G: int, lattice: int, width: float, dtype=np.float64) -> np.ndarray:
    """[S-19] φ_m(x) = exp(-|x - c_m|²/(2 width²)), c_m = ((p+½)/L, (q+½)/L), m = p L + q,
    L = lattice (eq:ANN; the same basis for both force components).  -> (M, G, G)."""
    X = grid_points(G, np.float64)
    cc = (np.arange(lattice) + 0.5) / lattice
    P, Q = np.meshgrid(cc, cc, indexing="ij")
    centres = np.stack([P.ravel(), Q.ravel()], axis=-1)  # m = p*L + q
    d2 = np.sum((X[None, :, :, :] - centres[:, None, None, :]) ** 2, axis=-1)
    return np.exp(-d2 / (2 * width * width)).astype(dtype)


def l2_norm(f: np.ndarray, G: int):
    """‖f‖_{L²(Ω)} = sqrt(Σ_a f² Δx²) (SPEC §10)."""
    f = np.asarray(f)
    return np.sqrt(np.sum(f * f) * (1.0 / G) ** 2)

