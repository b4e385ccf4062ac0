"""The paper's direction controller (SPEC §8) and its non-adaptive variant (Theorem 2)."""
from __future__ import annotations

from ..kernels import control as K
from ..kernels.fields import conv_gradU_kernel
from . import register
from .base import Controller


@register("paper")
class Paper(Controller):
    """Density feedback, adaptive compensation of G, backstepping: per iteration (order [S-18])
    ρ̃ → u_d (eq:ud) → ũ → ŵ (eq:update law) → F_d (eq:Fd) → A, B, D_i, β_i → η (eq:direction
    controller), clipped at η_max [S-21]."""

    adaptive = True
    needs_velocity = True

    def setup(self, sim):
        ws = sim.ws
        B, G = ws.batch, self.scenario.grid
        for name in ("grad_rt", "ud", "dt_ud", "ut", "Fd", "Ft", "conv"):
            ws.alloc(name, (B, G, G, 2))
        for name in ("a_int", "b_int"):
            ws.alloc(name, (B, G, G))
        ws.alloc("robot_D", (B, self.scenario.robots))
        ws.alloc("robot_active", (B, self.scenario.robots), int_=True)

    def update(self, sim, first):
        s, ws = self.scenario, sim.ws
        g, rp = s.gains, s.robot
        f = int(first)
        K.desired_velocity_kernel(ws.rho, ws.u, ws.grad_rho_star, g.k_rho, g.grad_floor, s.dt, f,
                                  ws.grad_rt, ws.ud, ws.dt_ud, ws.ut)
        if self.adaptive:
            K.update_weights_kernel(ws.ut, ws.phi, g.Gamma, g.k_w, s.dt, ws.w_hat)
        conv_gradU_kernel(ws.rho, ws.gradU_tab, ws.conv)
        K.desired_force_kernel(ws.rho, ws.u, ws.ut, ws.grad_rt, ws.dt_ud, ws.w_hat, ws.phi,
                               ws.gradU_tab, ws.conv, 0, ws.robot_pos, ws.robot_vel, ws.robot_theta,
                               g.k_u, rp.K_amplitude, rp.K_width, rp.K_radius, s.dt, f,
                               ws.Fd, ws.Ft, ws.a_int, ws.b_int)
        K.direction_rates_kernel(ws.Ft, ws.a_int, ws.b_int, ws.robot_pos, ws.robot_theta,
                                 rp.K_amplitude, rp.K_width, rp.K_radius, g.k_eta, g.active_tol,
                                 g.eta_max, ws.robot_D, ws.robot_active, ws.robot_eta,
                                 ws.eta_max_raw)


@register("paper-nonadaptive")
class PaperNonAdaptive(Paper):
    """Theorem 2's controller: the same with ŵ ≡ 0."""

    adaptive = False
