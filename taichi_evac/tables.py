"""Constant grid tables of a scenario, computed once on the host: ρ*, ∇ρ*, the RBF basis φ and
∇U at every cell offset (SPEC §7-8). Small (G² or (2G-1)² entries) and outside the time loop."""
from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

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
    """(G, G) ρ*: equal-weight mixture of Gaussians of σ at the safe locations, each normalised to
    grid integral 1 [S-16] (the paper's printed 1/(2πσ) misses a square)."""
    G = s.grid
    c = cell_centers(G)
    X, Y = np.meshgrid(c, c, indexing="ij")
    sig = s.estimator.target_sigma
    out = np.zeros((G, G))
    for mx, my in s.safe_locations:
        g = np.exp(-((X - mx) ** 2 + (Y - my) ** 2) / (2 * sig**2))
        out += g / (g.sum() / G**2)
    return out / len(s.safe_locations)


def target_gradient(s: Scenario) -> np.ndarray:
    """(G, G, 2) ∇ρ* by the grid derivative [S-2] (numpy.gradient: central inside, one-sided at
    the edges)."""
    return np.stack(np.gradient(target_density(s), 1.0 / s.grid), axis=-1)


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
