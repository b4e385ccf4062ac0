"""The paper's direction controller (SPEC §8) and its non-adaptive variant (Theorem 2)."""
from __future__ import annotations

from .. import tables
from ..model import GAINS
from ..kernels import control as K
from ..kernels import fft as kfft
from .base import Controller, register


@register("paper", order=30)
class Paper(Controller):
    """Density feedback, adaptive compensation of G, backstepping: per iteration (order [S-18])
    ρ̃ → u_d (eq:ud) → ũ → ŵ (eq:update law) → F_d (eq:Fd) → A, B, D_i, β_i → η (eq:direction
    controller), clipped at η_max [S-21]."""

    adaptive = True
    needs_velocity = True

    def setup(self, sim):
        ws = sim.ws
        B, G = ws.batch, self.scenario.grid
        # on a plan the grid work covers the walkable cells (walls: one-sided derivatives)
        self.masked = bool(self.scenario.geometry.is_plan)
        for name in ("grad_rt", "ud", "dt_ud", "Fd", "Ft", "conv", "nav_F", "nav_S"):
            ws.alloc(name, (B, G, G, 2))
        for name in ("a_row", "b_row"):
            ws.alloc(name, (B, G))
        # flat rows (kernels/control.py reads them so): ũ and φᵀŵ at [(b 2 + c) G² + i G + k]
        ws.alloc("ut_flat", (B * 2 * G * G,))
        L = self.scenario.gains.rbf_lattice
        ws.alloc("g_est", (B * 2 * G * G,))  # stays 0 without adaptation (ŵ ≡ 0)
        # (B, L, G) flat: φ is separable; one table per run (gains.rbf_width is per run)
        ws.put("rbf_e", tables.per_run(tables.rbf_factors, sim.run_scenarios).reshape(-1))
        ws.alloc("rbf_t", (B, 2, G, L))
        ws.alloc("rbf_v", (B, 2, L, G))
        ws.alloc("robot_D", (B, self.scenario.robots))
        ws.alloc("robot_active", (B, self.scenario.robots), int_=True)
        # ∇U∗ρ by FFT (kernels/fft.py): each run's spectrum of ∇U and scratch, once per simulator
        kfft.alloc(ws, tables.per_run(tables.gradU_table, sim.run_scenarios), G)
        ws.put(GAINS.name, GAINS.table(sim.run_scenarios))  # per-run gains, named columns

    def update(self, sim, first):
        s, ws = self.scenario, sim.ws
        g = s.gains  # rbf_lattice is the batch's; gains and K̄ are per run (ws.ctrl_gains, nav_par)
        kfft.conv_gradU_fft(ws.rho, ws.conv_khat, ws.conv_tw, ws.conv_work, ws.conv)  # [S-17]
        # the rest in one launch (kernels/control.py: paper_controller_kernel); the stage kernels
        # it fuses (desired_velocity_kernel, ...) stay for tests and benchmarks
        K.paper_controller_kernel(
            ws.rho, ws.u, ws.grad_rho_star, ws.rbf_e, ws.conv,
            ws.robot_pos, ws.robot_vel, ws.robot_theta, self.adaptive, g.rbf_lattice,
            ws.ctrl_gains, ws.nav_par, s.dt, int(first),
            ws.ud, ws.w_hat, ws.Fd, ws.eta_max_raw,
            ws.grad_rt, ws.dt_ud, ws.ut_flat, ws.rbf_t, ws.rbf_v, ws.g_est, ws.robot_e, ws.nav_F,
            ws.nav_S, ws.Ft, ws.a_row, ws.b_row, ws.robot_D, ws.robot_active, ws.robot_eta,
            self.masked, ws.cell_mask)

    def update_staged(self, sim, first):
        """The same update as five launches, one per stage (for tests and benchmarks)."""
        s, ws = self.scenario, sim.ws
        g, rp = s.gains, s.robot
        f = int(first)
        K.desired_velocity_kernel(ws.rho, ws.u, ws.grad_rho_star, g.k_rho, g.grad_floor, s.dt, f,
                                  ws.grad_rt, ws.ud, ws.dt_ud, ws.ut_flat, self.masked,
                                  ws.cell_mask)
        if self.adaptive:
            K.update_weights_kernel(ws.ut_flat, ws.rbf_e, g.rbf_lattice, g.Gamma, g.k_w, s.dt,
                                    ws.rbf_t, ws.rbf_v, ws.w_hat, ws.g_est)
        kfft.conv_gradU_fft(ws.rho, ws.conv_khat, ws.conv_tw, ws.conv_work, ws.conv)  # [S-17]
        K.desired_force_kernel(ws.rho, ws.u, ws.ut_flat, ws.grad_rt, ws.dt_ud, ws.g_est,
                               ws.conv, ws.robot_pos, ws.robot_vel, ws.robot_theta,
                               g.k_u, rp.K_amplitude, rp.K_width, rp.K_radius, s.dt, f,
                               ws.robot_e, ws.nav_F, ws.nav_S, ws.Fd, ws.Ft,
                               ws.a_row, ws.b_row, self.masked, ws.cell_mask)
        K.direction_rates_kernel(ws.Ft, ws.a_row, ws.b_row, ws.robot_pos, ws.robot_theta,
                                 rp.K_amplitude, rp.K_width, rp.K_radius, g.k_eta, g.active_tol,
                                 g.eta_max, ws.robot_D, ws.robot_active, ws.robot_eta,
                                 ws.eta_max_raw, self.masked, ws.cell_mask)


@register("paper-nonadaptive", order=31)
class PaperNonAdaptive(Paper):
    """Theorem 2's controller: the same with ŵ ≡ 0."""

    adaptive = False
