"""Plain NumPy reference of the direction controllers (SPEC §8, §9).

"paper" / "paper-nonadaptive": eq:ud, eq:ANN, eq:update law, eq:Fd, eq:controllability,
eq:direction controller, in the order of [S-18]. "naive": arrows at the nearest safe location
(not in the paper). Integrals are Σ_a f(x_a) Δx² [S-1].

:data:`REFERENCE_CONTROLLERS` maps every controller's name to its reference class; a class
joins it with :func:`reference` (a plugin's in its own module, e.g. reference/herd.py: the
package imports every module of its folder).
"""
from __future__ import annotations

from typing import Callable, Dict, Type

import numpy as np

from ..geometry import layout
from ..params import Scenario
from .fields import (conv_gradU, convective, grid_gradient, grid_points, integrate,
                     rbf_basis)
from .model import kbar, kbar_grad
from .walls import route_target


def paper_direction(rho, u, rho_star, robot_pos, robot_theta, robot_vel, w_hat,
                    ud_prev, Fd_prev, scenario: Scenario, adaptive: bool = True,
                    mask=None) -> dict:
    """One iteration of the paper's direction controller (SPEC §8).

    Inputs at time t: rho (G, G), u (G, G, 2), rho_star (G, G), robot_pos (n, 2),
    robot_theta (n,), robot_vel (n, 2), w_hat (2, M) = ŵ(t), ud_prev / Fd_prev (G, G, 2) the
    values of the previous iteration or None at the first one [S-3].
    Returns eta (n,) clipped [S-21], eta_raw (n,), w_hat (2, M) = ŵ(t+dt), ud, Fd (G, G, 2),
    A, B (scalars), D (n,), active (n,) bool, rho_tilde (G, G), u_tilde (G, G, 2).
    With adaptive=False, ŵ ≡ 0 (Theorem 2, "paper-nonadaptive"). With a walkable-cell mask
    (G, G) (a plan), the derivatives are one-sided at walls (tables.masked_gradient), u_d and F_d
    are 0 off the walkable cells and every integral covers the walkable cells only.
    """
    rho = np.asarray(rho)
    ft = rho.dtype
    u = np.asarray(u, dtype=ft)
    rho_star = np.asarray(rho_star, dtype=ft)
    r = np.asarray(robot_pos, dtype=ft)
    th = np.asarray(robot_theta, dtype=ft)
    rv = np.asarray(robot_vel, dtype=ft)
    g, rp, hp = scenario.gains, scenario.robot, scenario.human
    G = rho.shape[0]
    dx = 1.0 / G
    dt = scenario.dt
    dA = dx * dx  # [S-1]

    # ρ̃ = ρ - ρ*, u_d = -k_ρ ∇ρ̃ with k_ρ = k_rho / max(|∇ρ̃|, floor) pointwise
    rho_tilde = rho - rho_star
    if mask is None:
        grad_rt = grid_gradient(rho_tilde, dx)  # [S-2]
        mk = np.ones((G, G), ft)
    else:
        from ..tables import masked_gradient

        mk = np.asarray(mask, ft)
        grad_rt = masked_gradient(rho_tilde, mask, dx).astype(ft)  # [S-2], walls one-sided
    gnorm = np.sqrt(np.sum(grad_rt * grad_rt, axis=-1))
    k_rho = g.k_rho / np.maximum(gnorm, g.grad_floor)
    ud = -k_rho[..., None] * grad_rt  # eq:ud
    u_tilde = u - ud

    # ŵ(t+dt) = ŵ + dt Γ (∫ φ ũ dx - k_w ŵ), explicit Euler; row c = force component c
    phi = rbf_basis(G, g.rbf_lattice, g.rbf_width, ft)  # (M, G, G) [S-19]
    w = np.asarray(w_hat, dtype=ft)
    if adaptive:
        phi_u = np.einsum("mik,ikc->cm", phi, u_tilde) * dA  # ∫ φ ũ dx, (2, M)
        w_new = w + dt * g.Gamma * (phi_u - g.k_w * w)  # eq:update law
    else:
        w_new = np.zeros_like(w)  # Theorem 2: ŵ ≡ 0
    phiT_w = np.einsum("cm,mik->ikc", w_new, phi)  # φᵀŵ (G, G, 2), eq:ANN

    dud_dt = np.zeros_like(ud) if ud_prev is None else (ud - np.asarray(ud_prev, ft)) / dt  # [S-3]
    Fd = mk[..., None] * (-g.k_u * u_tilde - rho[..., None] * grad_rt + convective(u, dx, mask)
                          + conv_gradU(rho, hp, G) - phiT_w + dud_dt)  # eq:Fd
    dFd_dt = np.zeros_like(Fd) if Fd_prev is None else (Fd - np.asarray(Fd_prev, ft)) / dt  # [S-3]

    # per-robot fields on the grid
    X = grid_points(G, ft)  # (G, G, 2)
    xi = X[None, :, :, :] - r[:, None, None, :]  # (n, G, G, 2) x_a - r_i
    Kb = kbar(xi, rp)  # (n, G, G)
    cos, sin = np.cos(th), np.sin(th)
    e = np.stack([cos, sin], axis=-1)  # (n, 2)
    F = np.einsum("nik,nc->ikc", Kb, e)  # eq:navigation force at the cell centres
    F_theta = Kb[..., None] * np.stack([-sin, cos], axis=-1)[:, None, None, :]  # F_θ^i (n,G,G,2)
    gK = kbar_grad(xi, rp)  # (n, G, G, 2)
    gK_rdot = np.einsum("nikc,nc->nik", gK, rv)  # ∇K̄(x - r_k)·ṙ_k
    Fxi_rdot = np.einsum("nik,nc->ikc", gK_rdot, e)  # Σ_k F_ξ^k ṙ_k (eq:navigation force dynamics)

    F_tilde = F - Fd
    A = integrate(mk * np.sum(F_tilde * (u_tilde - dFd_dt - Fxi_rdot), axis=-1), G)  # eq:direction controller
    B = integrate(mk * np.sum(F_tilde * F_tilde, axis=-1), G)  # eq:direction controller (k_η term)
    in_omega = (np.sum(xi * xi, axis=-1) < rp.K_radius ** 2) & (mk > 0)  # Ω_i (n, G, G)
    D = np.sum(np.where(in_omega, np.sum(F_tilde[None] * F_theta, axis=-1), 0), axis=(1, 2)) * dA
    # [S-20] eq:controllability: |D_i| > tol ‖F̃‖_{L²(Ω_i)} ‖F_θ^i‖_{L²}
    nF_i = np.sqrt(np.sum(np.where(in_omega, np.sum(F_tilde * F_tilde, axis=-1)[None], 0),
                          axis=(1, 2)) * dA)
    nFth = np.sqrt(np.sum(np.where(in_omega[..., None], F_theta * F_theta, 0), axis=(1, 2, 3)) * dA)
    active = np.abs(D) > g.active_tol * nF_i * nFth  # [S-20]
    n_active = int(np.count_nonzero(active))
    beta = np.where(active, 1.0 / max(n_active, 1), 0).astype(ft)  # β_i = 1/n'
    safe_D = np.where(active, D, 1)
    eta_raw = np.where(active, -(beta * A + g.k_eta * B) / safe_D, 0).astype(ft)  # eq:direction controller
    eta = np.clip(eta_raw, -g.eta_max, g.eta_max).astype(ft)  # [S-21] not in the paper: clip
    return dict(eta=eta, eta_raw=eta_raw, w_hat=w_new, ud=ud, Fd=Fd, A=A, B=B, D=D,
                active=active, rho_tilde=rho_tilde, u_tilde=u_tilde)


def naive_theta(robot_pos, safe_locations, route=None) -> np.ndarray:
    """Not in the paper (SPEC §9 "naive"): θ_i = atan2(μ - r_i) toward the nearest safe
    location μ, wrapped to [0, 2π); with a route table (G, G, 4) (a plan whose paths bend,
    geometry.Layout.route), toward the next waypoint of the shortest walkable path instead.
    (n, 2) -> (n,)."""
    r = np.asarray(robot_pos)
    if route is not None:
        w, _, _ = route_target(r, safe_locations, route, True)
        v = w - r
        return wrap_angle(np.arctan2(v[:, 1], v[:, 0]))
    mus = np.asarray(safe_locations, dtype=r.dtype).reshape(-1, 2)
    d = mus[None, :, :] - r[:, None, :]  # (n, S, 2)
    nearest = np.argmin(np.sum(d * d, axis=-1), axis=1)
    v = d[np.arange(len(r)), nearest]
    return wrap_angle(np.arctan2(v[:, 1], v[:, 0]))


def wrap_angle(theta):
    """θ into [0, 2π)."""
    th = np.asarray(theta)
    two_pi = 2 * np.pi
    out = np.mod(th, two_pi)
    return np.where(out >= two_pi, out - two_pi, out).astype(th.dtype, copy=False)  # mod can round up to 2π


# ----------------------------------------------------------------------------- the interface
#: every controller of taichi_evac.controllers, by the same name -> its reference class
REFERENCE_CONTROLLERS: Dict[str, Type["RefController"]] = {}


def reference(name: str) -> Callable:
    """Class decorator: the reference of controller ``name`` (a :class:`RefController`)."""

    def deco(cls):
        if not (isinstance(cls, type) and issubclass(cls, RefController)):
            raise TypeError("reference: a reference controller is a subclass of RefController")
        REFERENCE_CONTROLLERS[name] = cls
        return cls

    return deco


class RefController:
    """The reference's controller interface, the NumPy image of taichi_evac.controllers: one
    object per run, :meth:`update` called once per iteration before the forces. It returns the
    arrows used from this iteration on (theta), the angular rates (eta, and eta_raw before the
    clip), and the position command (cmd (n, 2), cover (n,)): τ_i = (c_i f_i + u_i - ν ṙ_i)/m."""

    navigation = True

    def __init__(self, scenario: Scenario):
        self.scenario = scenario

    def update(self, obs: dict) -> dict:
        """obs: t, first, rho, u, rho_star, human_pos, human_vel, robot_pos, robot_vel,
        robot_theta, w_hat (at time t)."""
        th = obs["robot_theta"]
        n = len(th)
        return dict(theta=th, eta=np.zeros_like(th), eta_raw=np.zeros_like(th),
                    cmd=np.zeros((n, 2), th.dtype), cover=np.ones(n, th.dtype), w_hat=obs["w_hat"])


@reference("none")
class RefNone(RefController):
    navigation = False


@reference("naive")
class RefNaive(RefController):
    def update(self, obs):
        out = super().update(obs)
        lay = layout(self.scenario)
        out["theta"] = naive_theta(obs["robot_pos"], lay.safe,
                                   lay.route if lay.routes else None).astype(
            obs["robot_theta"].dtype)
        return out


@reference("paper")
class RefPaper(RefController):
    adaptive = True

    def __init__(self, scenario):
        super().__init__(scenario)
        self.ud_prev = self.Fd_prev = None

    def update(self, obs):
        out = super().update(obs)
        mask = layout(self.scenario).mask if self.scenario.geometry.is_plan else None
        d = paper_direction(obs["rho"], obs["u"], obs["rho_star"], obs["robot_pos"],
                            obs["robot_theta"], obs["robot_vel"], obs["w_hat"], self.ud_prev,
                            self.Fd_prev, self.scenario, adaptive=self.adaptive, mask=mask)
        self.ud_prev, self.Fd_prev = d["ud"], d["Fd"]
        out.update(eta=d["eta"], eta_raw=d["eta_raw"], w_hat=d["w_hat"])
        return out


@reference("paper-nonadaptive")
class RefPaperNonAdaptive(RefPaper):
    adaptive = False
