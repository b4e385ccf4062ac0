"""The paper's direction controller (SPEC §8) and its non-adaptive variant (Theorem 2)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import tables
from ..model import GAINS, Arrays
from ..kernels import control as K
from ..kernels import fft as kfft
from .base import Controller, register


@dataclass
class PaperArrays(Arrays):
    """The paper controller's arrays (``ws.paper``): its per-run gains, RBF factors, FFT tables
    and the stages' grid fields. The two-component grids are planar flat rows (kernels/control.py
    reads them so), component c of cell (i, k) at [(b 2 + c) G² + i G + k] (:func:`cells` views
    one as (B, G, G, 2)); φ is separable, R factors a run at [(b R + p) G + i]."""

    ctrl_gains: object  # each run's gains (model.GAINS)
    rbf_e: object  # each run's RBF factors (gains.rbf_width is per run)
    ud: object  # u_d, kept for ∂t u_d
    dt_ud: object  # ∂t u_d [S-3]
    Fd: object  # F_d, kept for ∂t F_d
    Ft: object  # F̃ = F - F_d
    conv: object  # ∇U∗ρ [S-17]
    a_row: object  # row sums of the integrand of A
    b_row: object  # ... and of B
    ut_flat: object  # ũ
    g_est: object  # φᵀŵ (stays 0 without adaptation: ŵ ≡ 0)
    rbf_t: object  # Σ_k e[q,k] ũ_c[i,k]
    rbf_v: object  # Σ_q ŵ_c[p,q] e[q,k]
    robot_D: object  # D_i = ∫_{Ω_i} F̃·F_θ^i
    robot_active: object  # whether robot i's D_i counts
    nav_k: object  # K̄'s 1-D factors on each robot's support box (kernels/control.py)
    grid_in: object  # ρ, u_x, u_y as planar flat rows, copied once a step
    conv_khat: object  # the distinct spectra of ∇U (kernels/fft.py gradU_spectra)
    conv_kidx: object  # each run's spectrum in conv_khat
    conv_tw: object  # the FFT's twiddles
    conv_work: object  # the FFT's scratch

    SHAPES = {"ctrl_gains": f"B, {len(GAINS)}", "rbf_e": "B*R*G",
              **dict.fromkeys(("ud", "dt_ud", "Fd", "Ft", "conv"), "B*2*G*G"),
              "grid_in": "B*3*G*G",
              "a_row": "B, G", "b_row": "B, G", "ut_flat": "B*2*G*G", "g_est": "B*2*G*G",
              "rbf_t": "B*2*G*R", "rbf_v": "B*2*R*G", "robot_D": "B, n",
              "robot_active": "B, n", "nav_k": "B*n*2*G",
              "conv_khat": kfft.KHAT_SHAPE, "conv_kidx": "B", "conv_tw": "F, 2",
              "conv_work": kfft.WORK_SHAPE}
    INT = ("robot_active", "conv_kidx")
    ROWS = (GAINS,)


def cells(planar, G: int):
    """A planar flat grid (B·2·G·G,) of PaperArrays on the host as (B, G, G, 2), [..., c] the
    component c (a view where it can be)."""
    return np.asarray(planar).reshape(-1, 2, G, G).transpose(0, 2, 3, 1)


@register("paper", parts={"paper": PaperArrays}, order=30)
class Paper(Controller):
    """Density feedback, adaptive compensation of G, backstepping: per iteration (order [S-18])
    ρ̃ → u_d (eq:ud) → ũ → ŵ (eq:update law) → F_d (eq:Fd) → A, B, D_i, β_i → η (eq:direction
    controller), clipped at η_max [S-21]."""

    adaptive = True
    needs_velocity = True

    def setup(self, sim):
        ws, pa = sim.ws, sim.ws.paper
        ws.upload(pa.rbf_e, tables.per_run(tables.rbf_factors, sim.run_scenarios).reshape(-1))
        # ∇U∗ρ by FFT (kernels/fft.py): each run's spectrum of ∇U, once per simulator
        G = ws.info.dims.G
        khat, kidx = kfft.gradU_spectra(tables.per_run(tables.gradU_table, sim.run_scenarios), G)
        ws.upload(pa.conv_khat, khat)
        ws.upload(pa.conv_kidx, kidx)
        ws.upload(pa.conv_tw, kfft.twiddles(ws.info.dims.F))

    def update(self, sim, first):
        ws = sim.ws
        bt, m, st, c, out, sc, pa = (ws.info, ws.model, ws.state, ws.control, ws.outputs,
                                     ws.scratch, ws.paper)
        # rbf_lattice is the batch's; gains and K̄ are per run (pa.ctrl_gains, m.nav_par)
        kfft.conv_gradU(out, pa)  # [S-17]
        # the rest in one launch (kernels/control.py: paper_controller_kernel); the stage kernels
        # it fuses (desired_velocity_kernel, ...) stay for tests and benchmarks
        K.paper_controller(bt, m, st, c, out, sc, pa, self.adaptive, first)

    def update_staged(self, sim, first):
        """The same update as five launches, one per stage (for tests and benchmarks)."""
        ws = sim.ws
        bt, m, st, c, out, sc, pa = (ws.info, ws.model, ws.state, ws.control, ws.outputs,
                                     ws.scratch, ws.paper)
        f = int(first)
        K.desired_velocity_kernel(m, out, pa, bt.dt, f, bt.masked)
        if self.adaptive:
            K.update_weights_kernel(st, pa, bt.dims.R, bt.dt)
        kfft.conv_gradU(out, pa)  # [S-17]
        K.desired_force_kernel(m, st, out, sc, pa, bt.dt, f, bt.masked)
        K.direction_rates_kernel(m, st, c, out, pa, bt.masked)


@register("paper-nonadaptive", order=31)
class PaperNonAdaptive(Paper):
    """Theorem 2's controller: the same with ŵ ≡ 0."""

    adaptive = False
