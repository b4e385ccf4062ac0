"""Constant grid tables of a scenario, computed once on the host: ρ*, ∇ρ*, the RBF basis φ and
∇U at every cell offset (SPEC §7-8). Small (G² or (2G-1)² entries) and outside the time loop."""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from .geometry import layout
from .params import Scenario


def per_run(table: Callable[[Scenario], np.ndarray], scenarios: Sequence[Scenario]) -> np.ndarray:
    """(B, ...) ``table(s)`` of each run's scenario, stacked; computed once per distinct scenario
    (the runs of one sweep cell share theirs)."""
    done: dict = {}
    for s in scenarios:
        if s not in done:
            done[s] = table(s)
    return np.stack([done[s] for s in scenarios])


def cell_centers(G: int) -> np.ndarray:
    """(G,) cell centres (i + ½)/G of the uniform grid on [0, 1] [S-1]."""
    return (np.arange(G) + 0.5) / G


def target_density(s: Scenario) -> np.ndarray:
    """(G, G) ρ*: a mixture of Gaussians of σ at the safe locations, each normalised to grid
    integral 1 over the walkable cells [S-16] (the paper's printed 1/(2πσ) misses a square),
    weighted by geometry.safe_weights (equal by default). On a plan whose shortest paths bend
    (geometry.Layout.routes) the Gaussian's distance is the geodesic one, so that ρ* decays along
    the walkable paths and not through walls; cells off the walkable area hold 0."""
    G = s.grid
    lay = layout(s)
    c = cell_centers(G)
    X, Y = np.meshgrid(c, c, indexing="ij")
    sig = s.estimator.target_sigma
    out = np.zeros((G, G))
    parts = []
    for k, (mx, my) in enumerate(lay.safe):
        d2 = lay.distance[k] ** 2 if lay.routes else (X - mx) ** 2 + (Y - my) ** 2
        g = np.where(lay.mask > 0, np.exp(-d2 / (2 * sig**2)), 0.0)
        parts.append(g / (g.sum() / G**2))
    if not s.geometry.safe_weights:
        for g in parts:
            out += g
        return out / len(parts)
    for w, g in zip(lay.safe_weights, parts):
        out += w * g
    return out


def masked_gradient(f: np.ndarray, mask: np.ndarray, dx: float) -> np.ndarray:
    """(G, G, 2) the grid derivative [S-2] of f on the walkable cells: central where both
    neighbours are walkable, one-sided where one is (the zero-flux wall of eq:BC, like the
    domain's edge), 0 where neither is; 0 off the walkable area. On a full mask it is
    numpy.gradient's."""
    G = f.shape[0]
    out = np.zeros(f.shape + (2,))
    w = mask > 0
    for axis in range(2):
        fs = np.moveaxis(f, axis, 0)
        ws = np.moveaxis(w, axis, 0)
        idx = np.arange(G)
        lo = np.maximum(idx - 1, 0)
        hi = np.minimum(idx + 1, G - 1)
        ok_lo = ws[lo] & (lo != idx)[:, None]
        ok_hi = ws[hi] & (hi != idx)[:, None]
        im = np.where(ok_lo, lo[:, None], idx[:, None])
        ip = np.where(ok_hi, hi[:, None], idx[:, None])
        cols = np.arange(G)[None, :]
        den = (ip - im) * dx
        with np.errstate(invalid="ignore", divide="ignore"):
            d = np.where(den > 0, (fs[ip, cols] - fs[im, cols]) / np.where(den > 0, den, 1), 0.0)
        d = np.where(ws, d, 0.0)
        np.moveaxis(out[..., axis], axis, 0)[...] = d
    return out


def target_gradient(s: Scenario) -> np.ndarray:
    """(G, G, 2) ∇ρ* by the grid derivative [S-2] (numpy.gradient: central inside, one-sided at
    the edges; on a plan, one-sided at the walls too: :func:`masked_gradient`)."""
    rho = target_density(s)
    if s.geometry.is_plan:
        return masked_gradient(rho, layout(s).mask, 1.0 / s.grid)
    return np.stack(np.gradient(rho, 1.0 / s.grid), axis=-1)


def rbf_basis(s: Scenario) -> np.ndarray:
    """(M, G, G) φ_m on the grid [S-19]: Gaussians of width w on the L×L lattice, m = p L + q."""
    L, w = s.gains.rbf_lattice, s.gains.rbf_width
    c = cell_centers(s.grid)
    X, Y = np.meshgrid(c, c, indexing="ij")
    cent = (np.arange(L) + 0.5) / L
    return np.stack([np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * w**2))
                     for cx in cent for cy in cent])


def rbf_factors(s: Scenario) -> np.ndarray:
    """(L, G) e[p, i] = exp(-(x_i - c_p)²/(2w²)): the Gaussians are separable, so
    φ_{pL+q}(x_i, y_k) = e[p, i] e[q, k] (the same lattice in x and y; see :func:`rbf_basis`)."""
    L, w = s.gains.rbf_lattice, s.gains.rbf_width
    c = cell_centers(s.grid)
    cent = (np.arange(L) + 0.5) / L
    return np.exp(-((c[None, :] - cent[:, None]) ** 2) / (2 * w**2))


def gradU_table(s: Scenario) -> np.ndarray:
    """(2G-1, 2G-1, 2) ∇U(ξ) at the offsets ξ = ((di, dk) - (G-1)) Δx, ∇U(0) = 0 [S-17]."""
    G, hp = s.grid, s.human
    off = (np.arange(2 * G - 1) - (G - 1)) / G
    DX, DY = np.meshgrid(off, off, indexing="ij")
    r = np.hypot(DX, DY)
    with np.errstate(divide="ignore", invalid="ignore"):
        dU = (-(hp.C_r / hp.sigma_r) * np.exp(-r / hp.sigma_r)
              + (hp.C_a / hp.sigma_a) * np.exp(-r / hp.sigma_a))  # U'(r)
        t = np.stack([dU * DX / r, dU * DY / r], axis=-1)
    t[G - 1, G - 1] = 0.0
    return t
