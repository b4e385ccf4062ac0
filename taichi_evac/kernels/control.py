"""The paper's direction controller on the grid (eq:ud, eq:update law, eq:Fd, eq:controllability,
eq:direction controller; SPEC §8), and the naive baseline's arrows (SPEC §9).

Each stage is a function of one run b (``*_run(..., b)``): a stage kernel loops over the runs with
it, and :func:`paper_controller_kernel` chains the stages inside one loop over the runs, so that a
step of the controller is one launch and one parallel loop, and a run's grids stay in cache from
stage to stage. Within a run the grid work goes row by row. On the unit square a row's cells are
computed into local rows by a loop that stores only to them, which LLVM vectorises, and then
stored: a store to an array makes Taichi's CPU code read every array's address again, so a loop
that stores to the grids as it goes stays scalar. ∇ρ̃ is computed where it is used, not stored.
"""
import math

import taichi as ti

from .. import runtime as rt
from ..model import GAINS, NAV
from .launch import kernel
from .fields import exp_neg, row_neighbours
from .walls import route_target
from .robots import robot_arrows

vec2 = ti.math.vec2
ROW = 32  # cells of a local row (f32: four AVX2 vectors); longer grid rows go in segments


@ti.func
def support_box(rx, ry, radius, G):
    """Cell index ranges [i0, i1] × [k0, k1] holding every cell centre within `radius` of (rx, ry)
    (one cell of margin), clipped to the grid: the support Ω_i of K̄ around a robot."""
    i0 = ti.max(0, ti.cast(ti.floor((rx - radius) * G - 0.5), ti.i32) - 1)
    i1 = ti.min(G - 1, ti.cast(ti.ceil((rx + radius) * G - 0.5), ti.i32) + 1)
    k0 = ti.max(0, ti.cast(ti.floor((ry - radius) * G - 0.5), ti.i32) - 1)
    k1 = ti.min(G - 1, ti.cast(ti.ceil((ry + radius) * G - 0.5), ti.i32) + 1)
    return i0, i1, k0, k1


@ti.func
def desired_velocity(g, k_rho, grad_floor):
    """u_d = -k_ρ ∇ρ̃ with k_ρ = k'/max(|∇ρ̃|, floor) (eq:ud, unit-speed density feedback), for
    g = ∇ρ̃."""
    return -(k_rho / ti.max(g.norm(), grad_floor)) * g


_nd = ti.types.ndarray
#: the controller's arrays (paper_controller_kernel and its stage kernels), one pack per part
#: (kernels/launch.py fills each pack's slots once): the model's, the state's, the control's,
#: the outputs', the scratch's
PAPER_MODEL = ti.types.argpack(
    grad_rho_star=_nd(ndim=1),  # (B·2·G·G,) each run's ∇ρ*, planar
    nav_par=_nd(ndim=2),  # (B, 3) each run's K̄ amplitude, width, radius
    cell_mask=_nd(ndim=1))  # (G·G,) 1 on walkable cells
PAPER_STATE = ti.types.argpack(
    robot_pos=_nd(ndim=3), robot_vel=_nd(ndim=3),  # (B, n, 2)
    robot_theta=_nd(ndim=2),  # (B, n)
    w_hat=_nd(ndim=3))  # (B, 2, L*L), updated in place
PAPER_CONTROL = ti.types.argpack(robot_eta=_nd(ndim=2))  # (B, n) η
PAPER_OUTPUTS = ti.types.argpack(
    rho=_nd(ndim=3), u=_nd(ndim=4),  # (B, G, G), (B, G, G, 2)
    eta_max_raw=_nd(ndim=1))  # (B,)
PAPER_SCRATCH = ti.types.argpack(robot_e=_nd(ndim=3))  # (B, n, 2)
#: ... and the paper controller's own (controllers/paper.py PaperArrays), as in the stages below
PAPER_OWN = ti.types.argpack(
    ctrl_gains=_nd(ndim=2),  # (B, 8) each run's gains, model.GAINS' columns
    rbf_e=_nd(ndim=1),  # (B·L·G,) each run's RBF factors, flat (update_weights_run)
    conv=_nd(ndim=1),  # (B·2·G·G,) ∇U∗ρ [S-17] (fft.conv_gradU, before)
    # the grids below are planar flat rows (B·2·G·G,): component c of cell (i, k) of run b at
    # (b 2 + c) G² + i G + k (a loop over k then reads consecutive numbers)
    ud=_nd(ndim=1), Fd=_nd(ndim=1),  # u_d(t - dt) → u_d(t), F_d(t - dt) → F_d(t)
    dt_ud=_nd(ndim=1), ut_flat=_nd(ndim=1), rbf_t=_nd(ndim=1), rbf_v=_nd(ndim=1),
    g_est=_nd(ndim=1), Ft=_nd(ndim=1), a_row=_nd(ndim=2), b_row=_nd(ndim=2), robot_D=_nd(ndim=2),
    robot_active=_nd(ndim=2), nav_k=_nd(ndim=1),
    grid_in=_nd(ndim=1))  # (B·3·G·G,) ρ, u_x, u_y of the step as planar flat rows


@ti.func
def grad_rho_tilde(gin: ti.template(), grad_rho_star: ti.template(), q, r, GG, a, a_im, a_ip,
                   inv_i, a_km, a_kp, inv_k, w):
    """∇ρ̃ = ∇ρ - ∇ρ* at cell a: the grid derivative [S-2] is linear, ∇ρ* is precomputed (run
    b's). Cell a = i G + k and its neighbours a_* are offsets into run b's planes: ρ, u at q
    (grid_in), the two-component grids at r; inv_i, inv_k the reciprocals of the derivatives'
    divisors (row_neighbours or walkable_neighbours). w = 1, or on a plan the cell's walkable
    mask (0 off the walkable area). Computed where it is used, not stored: a store costs more
    than the six loads."""
    return w * vec2((gin[q + a_ip] - gin[q + a_im]) * inv_i - grad_rho_star[r + a],
                    (gin[q + a_kp] - gin[q + a_km]) * inv_k - grad_rho_star[r + GG + a])


@ti.func
def ud_values(gin: ti.template(), grad_rho_star: ti.template(), ud: ti.template(), k_rho,
              grad_floor, dt, first, q, r, GG, a, a_im, a_ip, inv_i, a_km, a_kp, inv_k, w):
    """∂t u_d, u_d and ũ at cell a (eq:ud), loads only (offsets as in grad_rho_tilde)."""
    g = grad_rho_tilde(gin, grad_rho_star, q, r, GG, a, a_im, a_ip, inv_i, a_km, a_kp, inv_k, w)
    d = desired_velocity(g, k_rho, grad_floor)  # eq:ud
    d_old = vec2(ud[r + a], ud[r + GG + a])
    dtd = ti.select(first != 0, vec2(0.0, 0.0), (d - d_old) * (1.0 / dt))  # [S-3]
    ut = vec2(gin[q + GG + a], gin[q + 2 * GG + a]) - d  # ũ
    return dtd, d, ut


@ti.func
def ud_cell(gin: ti.template(), grad_rho_star: ti.template(), k_rho, grad_floor, dt, first,
            ud: ti.template(), dt_ud: ti.template(), ut_flat: ti.template(), q, r, GG, a, a_im,
            a_ip, inv_i, a_km, a_kp, inv_k, w):
    """ud_values stored at cell a."""
    dtd, d, ut = ud_values(gin, grad_rho_star, ud, k_rho, grad_floor, dt, first, q, r, GG, a, a_im,
                       a_ip, inv_i, a_km, a_kp, inv_k, w)
    for c in ti.static(range(2)):
        o = r + c * GG + a
        dt_ud[o] = dtd[c]
        ud[o] = d[c]
        ut_flat[o] = ut[c]


@ti.func
def walkable_neighbours(cell_mask: ti.template(), i, k, axis: ti.template(), G, dx):
    """[S-2] on a plan: the neighbours of cell (i, k) along an axis and the divisor, central
    where both are walkable, one-sided where one is (the zero-flux wall of eq:BC, as at the
    domain's edge), none where neither is (the derivative is then 0: equal indices, divisor dx).
    tables.masked_gradient is the same derivative on the host."""
    a = k
    step = 1
    if ti.static(axis == 0):
        a = i
        step = G
    c = i * G + k
    lo_ok = a > 0
    hi_ok = a < G - 1
    if lo_ok:
        lo_ok = cell_mask[c - step] > 0.0
    if hi_ok:
        hi_ok = cell_mask[c + step] > 0.0
    am = ti.select(lo_ok, a - 1, a)
    ap = ti.select(hi_ok, a + 1, a)
    den = ti.select(ap > am, (ap - am) * dx, dx)
    return am, ap, den


@ti.func
def grid_inputs(rho: ti.template(), u: ti.template(), gin: ti.template(), b, G):
    """ρ and u of run b into its planes of grid_in (planar flat rows), read by every stage."""
    GG = G * G
    q = b * 3 * GG
    for i, k in ti.ndrange(G, G):
        a = i * G + k
        gin[q + a] = rho[b, i, k]
        gin[q + GG + a] = u[b, i, k, 0]
        gin[q + 2 * GG + a] = u[b, i, k, 1]


@ti.func
def desired_velocity_run(rho: ti.template(), u: ti.template(), grad_rho_star: ti.template(), k_rho,
                         grad_floor, dt, first, gin: ti.template(), ud: ti.template(),
                         dt_ud: ti.template(), ut_flat: ti.template(), masked: ti.template(),
                         cell_mask: ti.template(), b):
    """ρ, u into grid_in, then u_d, ∂t u_d and ũ of run b (eq:ud). Row by row: the interior of a
    row is a branch-free loop with affine neighbours, its two edge cells are peeled off; a row's
    cells go to local rows first (a loop that stores only to locals vectorises), then to the
    grids (scalar stores: each one reloads the arrays' addresses), a row longer than ROW in
    segments of ROW cells. On a plan (masked), cell by cell with walkable_neighbours, and 0 off
    the walkable cells."""
    G = rho.shape[1]
    GG = G * G
    dx = 1.0 / G
    grid_inputs(rho, u, gin, b, G)
    q, r = b * 3 * GG, b * 2 * GG
    if ti.static(masked):
        for i, k in ti.ndrange(G, G):
            im, ip, den_i = walkable_neighbours(cell_mask, i, k, 0, G, dx)
            km, kp, den_k = walkable_neighbours(cell_mask, i, k, 1, G, dx)
            ud_cell(gin, grad_rho_star, k_rho, grad_floor, dt, first, ud, dt_ud, ut_flat, q, r,
                    GG, i * G + k, im * G + k, ip * G + k, 1.0 / den_i, i * G + km, i * G + kp,
                    1.0 / den_k, cell_mask[i * G + k])
    else:
        C = ti.static(ROW)
        # ∂t u_d, u_d and ũ, x then y: a local row each (the rows of one local matrix would
        # make LLVM check their overlap at run time, and not vectorise)
        v0 = ti.Vector.zero(float, C)
        v1 = ti.Vector.zero(float, C)
        v2 = ti.Vector.zero(float, C)
        v3 = ti.Vector.zero(float, C)
        v4 = ti.Vector.zero(float, C)
        v5 = ti.Vector.zero(float, C)
        for i in range(G):
            im, ip, den_i = row_neighbours(i, G, dx)
            inv_i = 1.0 / den_i  # a division a row, not a cell
            for sg in range((G + C - 1) // C):
                k_lo = sg * C
                k_hi = ti.min(k_lo + C, G)
                for k in range(ti.max(k_lo, 1), ti.min(k_hi, G - 1)):  # affine neighbours
                    a = i * G + k
                    dtd, d, ut = ud_values(gin, grad_rho_star, ud, k_rho, grad_floor, dt,
                                           first, q, r, GG, a, im * G + k, ip * G + k, inv_i,
                                           a - 1, a + 1, 0.5 * G, 1.0)
                    l = k - k_lo
                    v0[l], v1[l], v2[l], v3[l] = dtd[0], dtd[1], d[0], d[1]
                    v4[l], v5[l] = ut[0], ut[1]
                for e in range(2):  # the row's two edge cells, one-sided along k
                    k = e * (G - 1)
                    if k >= k_lo and k < k_hi:
                        km, kp, den_k = row_neighbours(k, G, dx)
                        dtd, d, ut = ud_values(gin, grad_rho_star, ud, k_rho, grad_floor, dt,
                                               first, q, r, GG, i * G + k, im * G + k,
                                               ip * G + k, inv_i, i * G + km, i * G + kp,
                                               1.0 / den_k, 1.0)
                        l = k - k_lo
                        v0[l], v1[l], v2[l], v3[l] = dtd[0], dtd[1], d[0], d[1]
                        v4[l], v5[l] = ut[0], ut[1]
                o = r + i * G + k_lo
                for l in range(k_hi - k_lo):
                    dt_ud[o + l] = v0[l]
                    dt_ud[o + GG + l] = v1[l]
                    ud[o + l] = v2[l]
                    ud[o + GG + l] = v3[l]
                    ut_flat[o + l] = v4[l]
                    ut_flat[o + GG + l] = v5[l]


@kernel
def desired_velocity_kernel(m: PAPER_MODEL, out: PAPER_OUTPUTS, pa: PAPER_OWN, dt: float,
                            first: int, masked: ti.template()):
    """u_d, ∂t u_d into ``pa`` (desired_velocity_run), with each run's gains."""
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for b in range(out.rho.shape[0]):  # one thread per run (see paper_controller_kernel)
        k_rho, grad_floor = pa.ctrl_gains[b, GAINS.k_rho], pa.ctrl_gains[b, GAINS.grad_floor]
        desired_velocity_run(out.rho, out.u, m.grad_rho_star, k_rho, grad_floor, dt, first,
                             pa.grid_in, pa.ud, pa.dt_ud, pa.ut_flat, masked, m.cell_mask, b)


@ti.func
def update_weights_run(ut_flat: ti.template(), rbf_e: ti.template(), L: ti.template(), Gamma, k_w,
                       dt, rbf_t: ti.template(), rbf_v: ti.template(), w_hat: ti.template(),
                       g_est: ti.template(), b):
    """ŵ of run b one step on (eq:update law), then φᵀŵ on the grid (eq:ANN). The Gaussian RBFs
    factorise in x and y, so both grid sums ∫ φ_m ũ and φᵀŵ are two short 1-D contractions
    (L G² + L² G products each instead of L² G²). ũ, φᵀŵ and the factors are read as flat rows:
    the first contraction's loop over k then vectorises (loads only, L accumulators)."""
    G = rbf_e.shape[0] // (w_hat.shape[0] * L)
    GG = G * G
    dx2 = 1.0 / GG
    eb = b * L * G  # run b's factors e[b, q, k] at eb + q G + k
    for c, i in ti.ndrange(2, G):
        ub = (b * 2 + c) * GG + i * G
        acc = ti.Vector.zero(float, L)
        for k in range(G):
            x = ut_flat[ub + k]
            for q in ti.static(range(L)):
                acc[q] += rbf_e[eb + q * G + k] * x
        for q in ti.static(range(L)):
            rbf_t[((b * 2 + c) * G + i) * L + q] = acc[q]
    for c in range(2):
        for p, q in ti.static(ti.ndrange(L, L)):
            s = 0.0  # ∫ φ_m ũ_c dx, m = p L + q
            for i in range(G):
                s += rbf_e[eb + p * G + i] * rbf_t[((b * 2 + c) * G + i) * L + q]
            w = w_hat[b, c, p * L + q]
            # eq:update law, explicit Euler
            w_hat[b, c, p * L + q] = w + dt * Gamma * (s * dx2 - k_w * w)
        # the loops below store as they go, so what they reuse is held in locals first (a store
        # makes every array's address be read again)
        for p in ti.static(range(L)):
            wp = ti.Vector([w_hat[b, c, p * L + q] for q in ti.static(range(L))])
            for k in range(G):
                v = 0.0
                for q in ti.static(range(L)):
                    v += wp[q] * rbf_e[eb + q * G + k]
                rbf_v[((b * 2 + c) * L + p) * G + k] = v
    for c, i in ti.ndrange(2, G):
        gb = (b * 2 + c) * GG + i * G
        ei = ti.Vector([rbf_e[eb + p * G + i] for p in ti.static(range(L))])
        for k in range(G):
            g = 0.0  # φᵀŵ (eq:ANN)
            for p in ti.static(range(L)):
                g += ei[p] * rbf_v[((b * 2 + c) * L + p) * G + k]
            g_est[gb + k] = g


@kernel
def update_weights_kernel(st: PAPER_STATE, pa: PAPER_OWN, L: ti.template(), dt: float):
    """ŵ one step on and φᵀŵ on the grid (update_weights_run), with each run's gains."""
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for b in range(st.w_hat.shape[0]):
        Gamma, k_w = pa.ctrl_gains[b, GAINS.Gamma], pa.ctrl_gains[b, GAINS.k_w]
        update_weights_run(pa.ut_flat, pa.rbf_e, L, Gamma, k_w, dt, pa.rbf_t, pa.rbf_v,
                           st.w_hat, pa.g_est, b)


@ti.func
def fd_values(gin: ti.template(), grad_rho_star: ti.template(), ut_flat: ti.template(),
              dt_ud: ti.template(), g_est: ti.template(), conv: ti.template(), k_u, dt, first,
              F, S, Fd: ti.template(), q, r, GG, a, a_im, a_ip, inv_i, a_km, a_kp, inv_k, w):
    """F_d, F̃ at cell a = i G + k (eq:Fd) and the integrands of A and B there, loads only; F and S
    are the navigation force and Σ_k F_ξ^k ṙ_k at the cell (desired_force_run). w = 1, or on a
    plan the cell's walkable mask: F_d and the integrands are 0 off the walkable area. Offsets
    as in grad_rho_tilde."""
    qx, qy = q + GG, q + 2 * GG  # u's planes in grid_in
    uu = vec2(gin[qx + a], gin[qy + a])
    # (u·∇)u, component-wise with the grid derivatives [S-2]
    adv = vec2(0.0, 0.0)
    for c in ti.static(range(2)):
        qc = q + (c + 1) * GG
        adv[c] = (uu[0] * (gin[qc + a_ip] - gin[qc + a_im]) * inv_i
                  + uu[1] * (gin[qc + a_kp] - gin[qc + a_km]) * inv_k)
    cv = vec2(conv[r + a], conv[r + GG + a])  # ∇U∗ρ [S-17]
    r0, r1 = r + a, r + GG + a
    g_hat = vec2(g_est[r0], g_est[r1])  # φᵀŵ (eq:ANN)
    utv = vec2(ut_flat[r0], ut_flat[r1])
    grt = grad_rho_tilde(gin, grad_rho_star, q, r, GG, a, a_im, a_ip, inv_i, a_km, a_kp, inv_k, w)
    # eq:Fd: F_d = -k_u ũ - ρ∇ρ̃ + (u·∇)u + ∇U∗ρ - φᵀŵ + ∂t u_d
    fd = w * (-k_u * utv - gin[q + a] * grt + adv + cv - g_hat + vec2(dt_ud[r0], dt_ud[r1]))
    fd_prev = vec2(Fd[r0], Fd[r1])
    dt_fd = ti.select(first != 0, 0.0, (fd - fd_prev) * (1.0 / dt))  # [S-3]
    ft = F - fd
    # integrands of A (eq:direction controller) and of B = ‖F̃‖²
    return fd, ft, w * ft.dot(utv - dt_fd - S), w * ft.dot(ft)


@ti.func
def kbar_factors(rx, ry, K_width, i0, i1, k0, k1, G, nav_k: ti.template(), base):
    """K̄'s Gaussian factorises: exp(-|ξ|²/w) = exp(-ξ₁²/w) exp(-ξ₂²/w), so a robot's K̄ on
    its support box is amp · kx[i] · ky[k] (inside Ω_i), two rows of factors instead of an
    exponential a cell. Stored at nav_k[base + i] (x) and nav_k[base + G + k] (y), read by
    desired_force_run and direction_rates_run. exp_neg's error (4.3 u a factor) is the
    rounding of the exponential it replaces, twice."""
    dx = 1.0 / G
    c = -1.0 / K_width
    for i in range(i0, i1 + 1):
        x = (i + 0.5) * dx - rx
        nav_k[base + i] = exp_neg(c * x * x)
    for k in range(k0, k1 + 1):
        y = (k + 0.5) * dx - ry
        nav_k[base + G + k] = exp_neg(c * y * y)


@ti.func
def desired_force_run(gin: ti.template(), grad_rho_star: ti.template(),
                      ut_flat: ti.template(), dt_ud: ti.template(), g_est: ti.template(),
                      conv: ti.template(), robot_pos: ti.template(), robot_vel: ti.template(),
                      robot_theta: ti.template(), k_u, K_amp, K_width, K_radius, dt, first,
                      robot_e: ti.template(), Fd: ti.template(), Ft: ti.template(),
                      a_row: ti.template(), b_row: ti.template(), nav_k: ti.template(),
                      masked: ti.template(), cell_mask: ti.template(), b):
    """F_d and F̃ of run b on the grid (eq:Fd), and the row sums of the integrands of A and B
    (on a plan: cell by cell with walkable_neighbours, the integrals over the walkable cells);
    each robot's K̄ factors into nav_k (kbar_factors). Reads ρ and u from grid_in
    (desired_velocity_run wrote them).

    Row by row, in local rows (a loop that stores only to locals vectorises; the grids' stores
    are scalar, each one reloads the arrays' addresses): first F (eq:navigation force) and
    Σ_k F_ξ^k ṙ_k on the row, ∇K̄ = -(2ξ/w) K̄, from each robot whose support box holds the
    row, adding in robot order (every cell gets the same sequence of additions as a gather over
    all robots: no atomics); then F_d and F̃, stored once the row is done."""
    G = a_row.shape[1]
    GG = G * G
    dx = 1.0 / G
    q, r = b * 3 * GG, b * 2 * GG
    n_rob = robot_pos.shape[1]
    for j in range(n_rob):
        robot_arrows(robot_theta, robot_e, b, j)
    for j in range(n_rob):
        rx, ry = robot_pos[b, j, 0], robot_pos[b, j, 1]
        i0, i1, k0, k1 = support_box(rx, ry, K_radius, G)
        kbar_factors(rx, ry, K_width, i0, i1, k0, k1, G, nav_k, (b * n_rob + j) * 2 * G)
    R2 = K_radius * K_radius
    C = ti.static(ROW)
    F0 = ti.Vector.zero(float, C)  # F and S on the row's segment, x then y
    F1 = ti.Vector.zero(float, C)
    S0 = ti.Vector.zero(float, C)
    S1 = ti.Vector.zero(float, C)
    ky = ti.Vector.zero(float, C)  # a robot's K̄ factors along the segment
    f0 = ti.Vector.zero(float, C)  # F_d and F̃ on the segment (unit square)
    f1 = ti.Vector.zero(float, C)
    t0 = ti.Vector.zero(float, C)
    t1 = ti.Vector.zero(float, C)
    for i in range(G):
        sa = 0.0
        sb = 0.0
        im, ip, den_i = row_neighbours(i, G, dx)
        inv_i = 1.0 / den_i  # a division a row, not a cell
        for sg in range((G + C - 1) // C):
            k_lo = sg * C
            k_hi = ti.min(k_lo + C, G)
            for l in range(C):
                F0[l], F1[l], S0[l], S1[l] = 0.0, 0.0, 0.0, 0.0
            for j in range(n_rob):
                rx, ry = robot_pos[b, j, 0], robot_pos[b, j, 1]
                i0, i1, k0, k1 = support_box(rx, ry, K_radius, G)
                if i >= i0 and i <= i1 and k0 < k_hi and k1 >= k_lo:
                    e = vec2(robot_e[b, j, 0], robot_e[b, j, 1])
                    rv = vec2(robot_vel[b, j, 0], robot_vel[b, j, 1])
                    base = (b * n_rob + j) * 2 * G
                    ax = K_amp * nav_k[base + i]
                    for k in range(ti.max(k0, k_lo), ti.min(k1 + 1, k_hi)):
                        ky[k - k_lo] = nav_k[base + G + k]
                    # the whole segment at once (a fixed count: no scalar remainder): a cell
                    # off Ω_i adds 0, which changes no sum (every cell of Ω_i lies in the box
                    # whose factors ky holds, with a cell of margin)
                    for l in range(C):
                        xi = vec2((i + 0.5) * dx - rx, (k_lo + l + 0.5) * dx - ry)
                        kb = ti.select(xi.dot(xi) < R2, ax * ky[l], 0.0)  # K̄
                        f = kb * e
                        sv = ((-2.0 / K_width) * kb * xi).dot(rv) * e
                        F0[l] += f[0]
                        F1[l] += f[1]
                        S0[l] += sv[0]
                        S1[l] += sv[1]
            if ti.static(masked):
                for k in range(k_lo, k_hi):
                    jm, jp, den_j = walkable_neighbours(cell_mask, i, k, 0, G, dx)
                    km, kp, den_k = walkable_neighbours(cell_mask, i, k, 1, G, dx)
                    a = i * G + k
                    l = k - k_lo
                    fd, ft, ca, cb = fd_values(gin, grad_rho_star, ut_flat, dt_ud, g_est, conv, k_u,
                                               dt, first, vec2(F0[l], F1[l]),
                                               vec2(S0[l], S1[l]), Fd, q, r, GG, a, jm * G + k,
                                               jp * G + k, 1.0 / den_j, i * G + km, i * G + kp,
                                               1.0 / den_k, cell_mask[a])
                    Fd[r + a], Fd[r + GG + a] = fd[0], fd[1]
                    Ft[r + a], Ft[r + GG + a] = ft[0], ft[1]
                    sa += ca
                    sb += cb
            else:
                for k in range(ti.max(k_lo, 1), ti.min(k_hi, G - 1)):  # affine neighbours
                    a = i * G + k
                    l = k - k_lo
                    fd, ft, ca, cb = fd_values(gin, grad_rho_star, ut_flat, dt_ud, g_est, conv, k_u,
                                               dt, first, vec2(F0[l], F1[l]),
                                               vec2(S0[l], S1[l]), Fd, q, r, GG, a, im * G + k,
                                               ip * G + k, inv_i, a - 1, a + 1, 0.5 * G, 1.0)
                    f0[l], f1[l], t0[l], t1[l] = fd[0], fd[1], ft[0], ft[1]
                    sa += ca
                    sb += cb
                for e in range(2):  # the row's two edge cells, one-sided along k
                    k = e * (G - 1)
                    if k >= k_lo and k < k_hi:
                        km, kp, den_k = row_neighbours(k, G, dx)
                        l = k - k_lo
                        fd, ft, ca, cb = fd_values(gin, grad_rho_star, ut_flat, dt_ud, g_est, conv,
                                                   k_u, dt, first, vec2(F0[l], F1[l]),
                                                   vec2(S0[l], S1[l]), Fd, q, r, GG, i * G + k,
                                                   im * G + k, ip * G + k, inv_i, i * G + km,
                                                   i * G + kp, 1.0 / den_k, 1.0)
                        f0[l], f1[l], t0[l], t1[l] = fd[0], fd[1], ft[0], ft[1]
                        sa += ca
                        sb += cb
                o = r + i * G + k_lo
                for l in range(k_hi - k_lo):
                    Fd[o + l] = f0[l]
                    Fd[o + GG + l] = f1[l]
                    Ft[o + l] = t0[l]
                    Ft[o + GG + l] = t1[l]
        a_row[b, i] = sa
        b_row[b, i] = sb


@kernel
def desired_force_kernel(m: PAPER_MODEL, st: PAPER_STATE, out: PAPER_OUTPUTS, sc: PAPER_SCRATCH,
                         pa: PAPER_OWN, dt: float, first: int, masked: ti.template()):
    """F_d, F̃ and the row sums of A's and B's integrands into ``pa`` (desired_force_run), after
    ∇U∗ρ (``pa.conv``) and φᵀŵ (``pa.g_est``, 0 if ŵ ≡ 0), with each run's gains and K̄."""
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for b in range(out.rho.shape[0]):
        k_u = pa.ctrl_gains[b, GAINS.k_u]
        K_amp, K_width = m.nav_par[b, NAV.amplitude], m.nav_par[b, NAV.width]
        K_radius = m.nav_par[b, NAV.radius]
        desired_force_run(pa.grid_in, m.grad_rho_star, pa.ut_flat, pa.dt_ud, pa.g_est, pa.conv,
                          st.robot_pos, st.robot_vel, st.robot_theta, k_u, K_amp, K_width,
                          K_radius, dt, first, sc.robot_e, pa.Fd, pa.Ft, pa.a_row, pa.b_row,
                          pa.nav_k, masked, m.cell_mask, b)


@ti.func
def direction_rates_run(Ft: ti.template(), a_row: ti.template(), b_row: ti.template(),
                        robot_pos: ti.template(), robot_theta: ti.template(), K_amp, K_width,
                        K_radius, k_eta, active_tol, eta_max, robot_D: ti.template(),
                        robot_active: ti.template(), robot_eta: ti.template(),
                        eta_max_raw: ti.template(), nav_k: ti.template(), masked: ti.template(),
                        cell_mask: ti.template(), b):
    """A, B, D_i, the controllable robots and η of run b (eq:controllability,
    eq:direction controller); on a plan the integrals over Ω_i cover its walkable cells."""
    G = a_row.shape[1]
    dx = 1.0 / G
    dx2 = dx * dx
    n_rob = robot_pos.shape[1]
    A = 0.0
    Bv = 0.0
    for i in range(G):
        A += a_row[b, i]
        Bv += b_row[b, i]
    A *= dx2
    Bv *= dx2
    n_act = 0
    for r in range(n_rob):
        rx, ry = robot_pos[b, r, 0], robot_pos[b, r, 1]
        th = robot_theta[b, r]
        e_th = vec2(-ti.sin(th), ti.cos(th))
        # only cells near the robot can lie in the support Ω_i: skipping exact zeros keeps
        # the sum bit-identical to the full-grid sum
        i0, i1, k0, k1 = support_box(rx, ry, K_radius, G)
        base = (b * n_rob + r) * 2 * G  # K̄'s factors (kbar_factors, by desired_force_run)
        D = 0.0
        nf2 = 0.0
        nk2 = 0.0
        for i in range(i0, i1 + 1):
            ax = K_amp * nav_k[base + i]
            for k in range(k0, k1 + 1):
                xi = vec2((i + 0.5) * dx - rx, (k + 0.5) * dx - ry)
                inside = xi.dot(xi) < K_radius * K_radius  # x_a in Ω_i
                if ti.static(masked):
                    inside = inside and cell_mask[i * G + k] > 0.0
                if inside:
                    kb = ax * nav_k[base + G + k]  # kbar
                    o = b * 2 * G * G + i * G + k
                    ft = vec2(Ft[o], Ft[o + G * G])
                    D += kb * ft.dot(e_th)
                    nf2 += ft.dot(ft)
                    nk2 += kb * kb
        D *= dx2
        robot_D[b, r] = D
        # [S-20] controllable when |D_i| > tol ‖F̃‖_{L²(Ω_i)} ‖F_θ^i‖_{L²} (eq:controllability)
        act = 0
        if ti.abs(D) > active_tol * ti.sqrt(nf2 * dx2) * ti.sqrt(nk2 * dx2) and D != 0.0:
            act = 1
        robot_active[b, r] = act
        n_act += act
    m = eta_max_raw[b]
    for r in range(n_rob):
        eta = 0.0
        if robot_active[b, r] != 0:
            beta = 1.0 / n_act
            raw = -(beta * A + k_eta * Bv) / robot_D[b, r]  # eq:direction controller
            if ti.abs(raw) > m or raw != raw:
                m = ti.abs(raw)
            eta = ti.math.clamp(raw, -eta_max, eta_max)  # [S-21] not in the paper
        robot_eta[b, r] = eta
    eta_max_raw[b] = m


@kernel
def direction_rates_kernel(m: PAPER_MODEL, st: PAPER_STATE, c: PAPER_CONTROL, out: PAPER_OUTPUTS,
                           pa: PAPER_OWN, masked: ti.template()):
    """D_i, the controllable robots and η into ``c.robot_eta`` (direction_rates_run), from F̃
    and the row sums in ``pa``, with each run's gains and K̄."""
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for b in range(out.rho.shape[0]):
        k_eta, active_tol = pa.ctrl_gains[b, GAINS.k_eta], pa.ctrl_gains[b, GAINS.active_tol]
        eta_max = pa.ctrl_gains[b, GAINS.eta_max]
        K_amp, K_width = m.nav_par[b, NAV.amplitude], m.nav_par[b, NAV.width]
        K_radius = m.nav_par[b, NAV.radius]
        direction_rates_run(pa.Ft, pa.a_row, pa.b_row, st.robot_pos, st.robot_theta, K_amp,
                            K_width, K_radius, k_eta, active_tol, eta_max, pa.robot_D,
                            pa.robot_active, c.robot_eta, out.eta_max_raw, pa.nav_k, masked,
                            m.cell_mask, b)


@kernel
def paper_controller_kernel(
    m: PAPER_MODEL, st: PAPER_STATE, c: PAPER_CONTROL, out: PAPER_OUTPUTS, sc: PAPER_SCRATCH,
    pa: PAPER_OWN,
    adaptive: ti.template(),  # update ŵ (paper) or keep ŵ ≡ 0 (paper-nonadaptive)
    L: ti.template(),
    dt: float,
    first: int,
    masked: ti.template(),  # a plan: the walkable cells only
):
    """The direction controller after ∇U∗ρ (order [S-18]) in one launch: one thread per run does
    desired_velocity_run → update_weights_run → desired_force_run → direction_rates_run, the same
    functions the stage kernels above call, so the results are the same bit for bit. One parallel
    loop instead of four (a thread-pool hand-off each), and a run's grids stay in the core's
    cache from one stage to the next. ∇U∗ρ, which needs only ρ, is a kernel of its own: its
    unrolled transforms take most of the compile time, and the stage path shares it."""
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for b in range(out.rho.shape[0]):
        k_rho, grad_floor = pa.ctrl_gains[b, GAINS.k_rho], pa.ctrl_gains[b, GAINS.grad_floor]
        Gamma, k_w, k_u = (pa.ctrl_gains[b, GAINS.Gamma], pa.ctrl_gains[b, GAINS.k_w],
                           pa.ctrl_gains[b, GAINS.k_u])
        k_eta, active_tol = pa.ctrl_gains[b, GAINS.k_eta], pa.ctrl_gains[b, GAINS.active_tol]
        eta_max = pa.ctrl_gains[b, GAINS.eta_max]
        K_amp, K_width = m.nav_par[b, NAV.amplitude], m.nav_par[b, NAV.width]
        K_radius = m.nav_par[b, NAV.radius]
        desired_velocity_run(out.rho, out.u, m.grad_rho_star, k_rho, grad_floor, dt, first,
                             pa.grid_in, pa.ud, pa.dt_ud, pa.ut_flat, masked, m.cell_mask, b)
        if ti.static(adaptive):
            update_weights_run(pa.ut_flat, pa.rbf_e, L, Gamma, k_w, dt, pa.rbf_t,
                               pa.rbf_v, st.w_hat, pa.g_est, b)
        desired_force_run(pa.grid_in, m.grad_rho_star, pa.ut_flat, pa.dt_ud, pa.g_est, pa.conv,
                          st.robot_pos, st.robot_vel, st.robot_theta, k_u, K_amp, K_width,
                          K_radius, dt, first, sc.robot_e, pa.Fd, pa.Ft, pa.a_row, pa.b_row,
                          pa.nav_k, masked, m.cell_mask, b)
        direction_rates_run(pa.Ft, pa.a_row, pa.b_row, st.robot_pos, st.robot_theta, K_amp,
                            K_width, K_radius, k_eta, active_tol, eta_max, pa.robot_D,
                            pa.robot_active, c.robot_eta, out.eta_max_raw, pa.nav_k, masked,
                            m.cell_mask, b)


@kernel
def naive_theta_kernel(
    robot_pos: ti.types.ndarray(ndim=3),  # (B, n, 2)
    safe: ti.types.ndarray(ndim=2),  # (S, 2)
    route: ti.types.ndarray(ndim=3),  # (G, G, 4) geometry.Layout.route
    route_on: int,  # whether routes bend (walls.route_target)
    # outputs
    robot_theta: ti.types.ndarray(ndim=2),  # (B, n)
    robot_eta: ti.types.ndarray(ndim=2),  # (B, n), zeroed
):
    two_pi = 2.0 * math.pi
    ti.loop_config(serialize=rt.SERIAL_SMALL)
    for b, r in ti.ndrange(robot_pos.shape[0], robot_pos.shape[1]):
        p = vec2(robot_pos[b, r, 0], robot_pos[b, r, 1])
        w, _d, _mu = route_target(p, safe, route, route_on)
        best = w - p
        # SPEC §9: point at the nearest safe location, along the shortest walkable path
        th = ti.atan2(best[1], best[0])
        if th < 0.0:
            th += two_pi
        robot_theta[b, r] = th
        robot_eta[b, r] = 0.0


def paper_controller(bt, m, st, c, out, sc, pa, adaptive: bool, first: bool) -> None:
    """Launcher: the direction controller after ∇U∗ρ (:func:`paper_controller_kernel`): η into
    ``c.robot_eta``, from the batch ``bt`` (model.Batch) and its model, state, control, outputs
    and scratch parts, and ``pa`` the paper controller's (controllers/paper.py PaperArrays: its
    gains row, RBF factors, ∇U∗ρ and grid fields). ``adaptive``: update ŵ or keep ŵ ≡ 0."""
    paper_controller_kernel(m, st, c, out, sc, pa, bool(adaptive), bt.dims.R, bt.dt, int(first),
                            bt.masked)


def naive_theta(bt, m, st, c) -> None:
    """Launcher: the naive baseline's arrows into ``st.robot_theta`` (η zeroed in ``c``), toward
    the safe locations of model ``m`` along its routes where ``bt.route_on``."""
    naive_theta_kernel(st.robot_pos, m.safe, m.route, bt.route_on, st.robot_theta, c.robot_eta)
