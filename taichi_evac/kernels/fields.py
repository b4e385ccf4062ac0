"""Macro-states on the grid: KDE density and kernel velocity field, grid derivatives, ∇U∗ρ and
integrals (eq:KDE; SPEC §1, §7).

The Gaussian KDE factorises in x and y: exp(-|x_a - x_j|²/2h²) = wx[j, i] wy[j, k], so the weights
are two rows of G numbers per human and the grid sum is a small product per cell (a gather).

The simulator uses :func:`kde_kernel` (one launch, one thread per run): the weights are stored as
flat rows of N_pad numbers, N_pad = N rounded up to PAD with padding humans far away (exact zero
weights), so that every cell's sum over humans is a contiguous, store-free inner loop that LLVM
vectorises; the exponentials are :func:`exp_neg`.
:func:`kde_weights_kernel` and :func:`kde_fields_kernel` are the plain (B, N, G) version of the same
sums (libm exp, scalar), kept as the Taichi-side reference.
"""
import math

import taichi as ti
from taichi.lang import impl

from .. import runtime as rt
from ..model import KDE
from .launch import kernel


vec2 = ti.math.vec2


def _f64() -> bool:
    """Whether kernels compile for float64 (Taichi's default float, set by runtime.ensure)."""
    return impl.get_runtime().default_fp == ti.f64


# e^x = 2^n e^r, n = round(x log2 e), |r| <= ln2/2; Taylor terms to the working precision
_LOG2E = 1.4426950408889634
_LN2_HI = 0.693145751953125  # 15 significant bits: n * _LN2_HI is exact for |n| < 2^9
_LN2_LO = 1.4286068203094173e-06  # ln 2 - _LN2_HI
_EXP_DEG = {False: 7, True: 13}  # remainder |r|^(d+1)/(d+1)! <= 5e-9 (f32), 4e-18 (f64)
_EXP_MIN = {False: -87.0, True: -708.0}  # below: 0 (the true value is under the least normal)


@ti.func
def exp_neg(x):
    """e^x for x <= 0 in straight-line arithmetic, so that loops calling it vectorise (a libm
    call does not). Not in the paper: a numerical device.

    Error bound (tested in tests/test_fft.py::test_exp_neg_bound): for x_min <= x <= 0,
    |exp_neg(x) - e^x| <= (4 + 2|x|) u e^x, u the unit roundoff (6e-8 in f32, 1.1e-16 in f64),
    hence an absolute error <= 4.3 u for every x <= 0. The |x| u term is the rounding of the
    reduced argument (fast-math folds the two-part ln 2), the same size as the effect of rounding x
    itself. Below x_min (-87 in f32, -708 in f64) it returns 0, an absolute error under 1.7e-38
    (f32) or 3.4e-308 (f64).
    """
    f64 = ti.static(_f64())
    # one comparison serves the clamp and the underflow (ti.max would add LLVM's NaN handling:
    # three instructions a vector, not one); a NaN x stays NaN
    low = x < ti.static(_EXP_MIN[f64])
    xc = ti.select(low, ti.static(_EXP_MIN[f64]), x)
    n = ti.floor(xc * _LOG2E + 0.5)
    r = xc - n * _LN2_HI - n * _LN2_LO
    q = ti.static(1.0 / math.factorial(_EXP_DEG[f64])) * 1.0
    for d in ti.static(range(_EXP_DEG[f64] - 1, -1, -1)):
        q = q * r + ti.static(1.0 / math.factorial(d))
    ni = ti.cast(n, ti.i32)
    s = 0.0
    if ti.static(f64):
        s = ti.bit_cast(ti.cast(ni + 1023, ti.i64) << 52, ti.f64)
    else:
        s = ti.bit_cast((ni + 127) << 23, ti.f32)
    return ti.select(low, 0.0, q * s)


@kernel
def exp_neg_kernel(
    x: ti.types.ndarray(ndim=1),  # (K,) arguments <= 0
    # outputs
    y: ti.types.ndarray(ndim=1),  # (K,) e^x
):
    ti.loop_config(serialize=rt.SERIAL)
    for i in range(x.shape[0]):
        y[i] = exp_neg(x[i])


@ti.func
def gaussian_1d(d, h):
    """One factor of the Gaussian kernel H((x - x_j)/h) (eq:KDE), without its normalisation."""
    return ti.exp(-0.5 * (d / h) * (d / h))


@kernel
def kde_weights_kernel(
    human_pos: ti.types.ndarray(ndim=3),  # (B, N, 2)
    h: float,
    # outputs
    wx: ti.types.ndarray(ndim=3),  # (B, N, G)
    wy: ti.types.ndarray(ndim=3),  # (B, N, G)
):
    G = wx.shape[2]
    ti.loop_config(serialize=rt.SERIAL)
    for b, j, i in ti.ndrange(human_pos.shape[0], human_pos.shape[1], G):
        xc = (i + 0.5) / G
        wx[b, j, i] = gaussian_1d(xc - human_pos[b, j, 0], h)
        wy[b, j, i] = gaussian_1d(xc - human_pos[b, j, 1], h)


@kernel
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
    ti.loop_config(serialize=rt.SERIAL)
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


FAR = 1.0e6  # where padding humans j >= N sit: their KDE weights and pair forces are exactly 0


@ti.func
def soa_row(src: ti.template(), dst_x: ti.template(), dst_y: ti.template(), pad, b, Np):
    """Structure-of-arrays copy of run b's two components of src (B, N, 2) into its flat rows
    dst[b N_pad, (b+1) N_pad) (dst (B·N_pad,)), entries j >= N set to `pad`. Positions are padded
    with FAR (humans at rest far away), so loops over humans run over N_pad (a multiple of the
    vector width) with no scalar remainder and no bounds test: every term of a padding human is
    an exact 0 (exp_neg returns 0 below its x_min). Called by the run's own thread, inside the
    loop over runs: no extra parallel loop (a thread hand-off) and no serial section."""
    N = src.shape[1]
    for j in range(Np):
        inside = j < N
        jj = ti.min(j, N - 1)
        dst_x[b * Np + j] = ti.select(inside, src[b, jj, 0], pad)
        dst_y[b * Np + j] = ti.select(inside, src[b, jj, 1], pad)


# Flat rows. The heavy loops read their arrays as 1-D rows with the row's start computed outside
# the loop: with an index [b, i, j] into a (B, G, N_pad) array of run-time shape, LLVM does not see
# consecutive addresses in j and does not vectorise (measured: the KDE sums 100 µs a run with
# [b, i, j], 51 with flat rows; N = 250, f32, one core).
KDE_CHUNK = 16  # humans per weight chunk (AVX-512's f32 lanes)
KDE_TILE = (1, 3)  # cells per tile of the density sums: 9 accumulators (2 × 3's 18 accumulators
# spill AVX2's 16 vector registers: 113 µs a run against 51)
PAD = 32  # N_pad is a multiple of this: of KDE_CHUNK and of humans.PAIR_BLOCK


def kde_padded(N: int) -> int:
    """N_pad: N rounded up to a multiple of PAD (the length of the weight rows and of the
    structure-of-arrays copies)."""
    return -(-N // PAD) * PAD


@ti.func
def walkable_mass(cell_mask: ti.template(), mask_rows: ti.template(), wx: ti.template(),
                  wy: ti.template(), b, G, Np, h):
    """Scale run b's weight rows so that each human's kernel has mass 1 on the walkable cells:
    M_j = Σ_i wx[i, j] t_i[j], t_i[j] = Σ_{walkable (i, k)} wy[k, j] (times Δx² / (2π h²)), and
    wx[·, j] /= M_j. The mass that would fall on walls and obstacles is given back to the human's
    walkable cells (so that Σ ρ Δx² = 1 over them); far from walls M_j = 1 up to the grid's
    quadrature error. t_i depends on row i of the mask alone, and a plan's mask has few distinct
    rows: the rows come grouped by mask row (mask_rows (2, G): row indices, then each one's group,
    geometry.Layout.mask_rows) and t is computed once a group. A chunk of humans at a time, in
    local vectors (vectorised like the weights)."""
    C = ti.static(KDE_CHUNK)
    scale = (1.0 / G) * (1.0 / G) / (2.0 * math.pi * h * h)
    for c in range(Np // C):
        z = ti.Vector.zero(float, C)
        t = ti.Vector.zero(float, C)
        for p in range(G):
            i = mask_rows[0, p]
            new = p == 0
            if p > 0:
                new = mask_rows[1, p] != mask_rows[1, p - 1]
            if new:
                t = ti.Vector.zero(float, C)
                for k in range(G):
                    m = cell_mask[i * G + k]
                    rk = (b * G + k) * Np + c * C
                    for jj in range(C):
                        t[jj] += m * wy[rk + jj]
            ri = (b * G + i) * Np + c * C
            for jj in range(C):
                z[jj] += wx[ri + jj] * t[jj]
        inv = ti.Vector.zero(float, C)
        for jj in range(C):
            inv[jj] = ti.select(z[jj] > 0.0, 1.0 / (scale * z[jj]), 0.0)
        for i in range(G):
            ri = (b * G + i) * Np + c * C
            for jj in ti.static(range(C)):
                wx[ri + jj] *= inv[jj]


_nd = ti.types.ndarray
#: kde_kernel's arrays, one pack per part (kernels/launch.py fills each pack's slots once)
KDE_MODEL = ti.types.argpack(
    kde_par=_nd(ndim=2),  # (B, 2) each run's bandwidth h and ε (model.KDE)
    rho_star_flat=_nd(ndim=1),  # (B·G·G,) each run's ρ*, flat
    cell_mask=_nd(ndim=1),  # (G·G,) 1 on walkable cells (read when masked)
    mask_rows=_nd(ndim=2))  # (2, G) int32 the rows grouped by mask row (masked)
KDE_STATE = ti.types.argpack(human_pos=_nd(ndim=3), human_vel=_nd(ndim=3))  # (B, N, 2)
KDE_SCRATCH = ti.types.argpack(
    # (B·N_pad,) positions and velocities as structure of arrays (soa_row)
    human_x=_nd(ndim=1), human_y=_nd(ndim=1), human_vx=_nd(ndim=1), human_vy=_nd(ndim=1),
    kde_wx=_nd(ndim=1),  # (B·G·N_pad,) e^{-(x_i - x_j)²/2h²} at [(b G + i) N_pad + j]
    kde_wy=_nd(ndim=1))  # (B·G·N_pad,) e^{-(y_k - y_j)²/2h²}; 0 for the padding
KDE_OUTPUTS = ti.types.argpack(
    rho=_nd(ndim=3),  # (B, G, G) eq:KDE
    u=_nd(ndim=4),  # (B, G, G, 2) [S-15]
    l2=_nd(ndim=2))  # (B, K+1) ‖ρ̃‖_{L²} per iteration (SPEC §10)


def _make_kde_kernel(masked: bool):
    # on a plan, LLVM compiled the serial twin of the masked kernel into other roundings than the
    # parallel one (ρ an ulp apart on some cells, a run alone unlike the same run in a batch):
    # the masked kernel has one compilation for every batch size
    @kernel(serial_twin=not masked)
    def kde_kernel(
        m: KDE_MODEL, st: KDE_STATE,
        it: int,  # iteration whose ‖ρ - ρ*‖ goes to l2[:, it]; -1: none
        # outputs
        sc: KDE_SCRATCH, out: KDE_OUTPUTS,
    ):
        B, N = st.human_pos.shape[0], st.human_pos.shape[1]
        G = out.rho.shape[1]
        Np = sc.human_x.shape[0] // B
        TI = ti.static(KDE_TILE[0])
        TK = ti.static(KDE_TILE[1])
        C = ti.static(KDE_CHUNK)
        # one thread per run: its weight rows (2 G N_pad numbers) stay in the core's cache between
        # the two phases
        ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
        for b in range(B):
            soa_row(st.human_pos, sc.human_x, sc.human_y, FAR, b, Np)
            soa_row(st.human_vel, sc.human_vx, sc.human_vy, 0.0, b, Np)
            h, eps = m.kde_par[b, KDE.bandwidth], m.kde_par[b, KDE.eps]
            norm = 1.0 / (N * h * h * 2.0 * math.pi)  # 1/(N h²) and H's 1/(2π)
            c2 = -0.5 / (h * h)  # once a run: a division in the loop costs as much as the rest
            vb = b * Np
            # 1-D weights, a chunk of humans at a time: computed into local vectors (a loop that
            # vectorises: loads only), then stored (unrolled stores: a store loop does not vectorise);
            # the padding humans sit at FAR, so their weights are exactly 0
            for i in range(G):
                xc = (i + 0.5) / G
                rb = (b * G + i) * Np
                for c in range(Np // C):
                    cx = ti.Vector.zero(float, C)
                    cy = ti.Vector.zero(float, C)
                    for jj in range(C):
                        dx = xc - sc.human_x[vb + c * C + jj]
                        dy = xc - sc.human_y[vb + c * C + jj]
                        cx[jj] = exp_neg(c2 * dx * dx)  # gaussian_1d, eq:KDE
                        cy[jj] = exp_neg(c2 * dy * dy)
                    for jj in ti.static(range(C)):
                        sc.kde_wx[rb + c * C + jj] = cx[jj]
                    for jj in ti.static(range(C)):
                        sc.kde_wy[rb + c * C + jj] = cy[jj]
            if ti.static(masked):
                walkable_mass(m.cell_mask, m.mask_rows, sc.kde_wx, sc.kde_wy, b, G, Np, h)
            # the sums, a tile of KDE_TILE[0] × KDE_TILE[1] cells at a time: each weight row loaded
            # serves several cells (register reuse, as in a matrix product); the sum over humans is a
            # contiguous, store-free loop that vectorises; the padding adds exact zeros. The momentum
            # sums reuse the product wx·wy: Σ_j (wx wy) v_j
            for ti_, tk in ti.ndrange((G + TI - 1) // TI, (G + TK - 1) // TK):
                r = ti.Matrix.zero(float, TI, TK)
                m0 = ti.Matrix.zero(float, TI, TK)
                m1 = ti.Matrix.zero(float, TI, TK)
                rows = ti.Vector([(b * G + ti.min(ti_ * TI + a, G - 1)) * Np
                                  for a in ti.static(range(TI))])
                cols = ti.Vector([(b * G + ti.min(tk * TK + c, G - 1)) * Np
                                  for c in ti.static(range(TK))])
                for j in range(Np):
                    vx, vy = sc.human_vx[vb + j], sc.human_vy[vb + j]
                    for a in ti.static(range(TI)):
                        x = sc.kde_wx[rows[a] + j]
                        for c in ti.static(range(TK)):
                            w = x * sc.kde_wy[cols[c] + j]
                            r[a, c] += w
                            m0[a, c] += w * vx
                            m1[a, c] += w * vy
                for a in ti.static(range(TI)):
                    for c in ti.static(range(TK)):
                        i, k = ti_ * TI + a, tk * TK + c
                        if i < G and k < G:  # edge tiles repeat the last row/column: not stored
                            rr = norm * r[a, c]
                            mx = norm * m0[a, c]
                            my = norm * m1[a, c]
                            if ti.static(masked):  # 0 off the walkable cells
                                w = m.cell_mask[i * G + k]
                                rr *= w
                                mx *= w
                                my *= w
                            out.rho[b, i, k] = rr  # eq:KDE, not renormalised [S-14]
                            d = rr + eps
                            # Nadaraya-Watson u = m/(ρ + ε) [S-15]
                            out.u[b, i, k, 0] = mx / d
                            out.u[b, i, k, 1] = my / d
            if it >= 0:
                l2_error_run(out.rho, m.rho_star_flat, b, it, out.l2)



    return kde_kernel


#: the KDE kernel on the unit square (the paper's) and on a plan's walkable cells
_kde_kernels = {False: _make_kde_kernel(False), True: _make_kde_kernel(True)}
kde_kernel = _kde_kernels[False]


@ti.func
def row_neighbours(i, G, dx):
    """[S-2] neighbours and divisor of the grid derivative along an axis at index i: central
    inside, one-sided at the edges (numpy.gradient), so d = (f[ip] - f[im]) / den in both cases
    (den = dx or 2 dx exactly). Branch-free, so loops over cells that use it vectorise."""
    im = ti.max(i - 1, 0)
    ip = ti.min(i + 1, G - 1)
    return im, ip, (ip - im) * dx


@ti.func
def grid_diff_scalar(f: ti.template(), b, i, k, axis: ti.template(), G, dx):
    """[S-2] ∂f/∂x_axis at cell (i, k) of a scalar field f (B, G, G)."""
    d = 0.0
    if ti.static(axis == 0):
        im, ip, den = row_neighbours(i, G, dx)
        d = (f[b, ip, k] - f[b, im, k]) / den
    else:
        km, kp, den = row_neighbours(k, G, dx)
        d = (f[b, i, kp] - f[b, i, km]) / den
    return d


@kernel
def gradient_kernel(
    f: ti.types.ndarray(ndim=3),  # (B, G, G)
    # outputs
    grad: ti.types.ndarray(ndim=4),  # (B, G, G, 2)
):
    G = f.shape[1]
    dx = 1.0 / G
    ti.loop_config(serialize=rt.SERIAL)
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


@kernel
def conv_gradU_kernel(
    rho: ti.types.ndarray(ndim=3),  # (B, G, G)
    tab: ti.types.ndarray(ndim=3),  # (2G-1, 2G-1, 2) ∇U at cell offsets
    # outputs
    out: ti.types.ndarray(ndim=4),  # (B, G, G, 2)
):
    G = rho.shape[1]
    dx = 1.0 / G
    ti.loop_config(serialize=rt.SERIAL)
    for b, i, k in ti.ndrange(rho.shape[0], G, G):
        c = conv_gradU_at(rho, tab, b, i, k, G, dx)
        out[b, i, k, 0] = c[0]
        out[b, i, k, 1] = c[1]


@ti.func
def l2_error_run(rho: ti.template(), rho_star: ti.template(), b, it, l2: ti.template()):
    """l2[b, it] = ‖ρ - ρ*‖_{L²(Ω)} of run b (SPEC §10), ρ* flat (B·G·G,)."""
    G = rho.shape[1]
    dx = 1.0 / G
    s = 0.0
    for i, k in ti.ndrange(G, G):
        # ρ* read at ρ's own linear offset: one index computation serves both loads (a second
        # one, for a (B, G, G) table, halves the interleave of the vectorised sum, which then
        # adds in another order)
        d = rho[b, i, k] - rho_star[(b * rho.shape[1] + i) * rho.shape[2] + k]
        s += d * d
    l2[b, it] = ti.sqrt(s * dx * dx)


def estimate(bt, m, st, sc, out, it: int = -1) -> None:
    """Launcher: ρ and u of the humans of state ``st`` into ``out.rho``, ``out.u`` (eq:KDE,
    [S-15]); with it >= 0, also ‖ρ - ρ*‖_{L²} into ``out.l2[:, it]``. ``bt``: the batch
    (model.Batch), ``m``: its ModelArrays, ``sc``: the scratch. On a plan, ρ and u live on the
    walkable cells and each human's kernel keeps its mass there (walkable_mass)."""
    _kde_kernels[bt.masked](m, st, int(it), sc, out)
