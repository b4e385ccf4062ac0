"""∇U∗ρ on the grid by an exact FFT convolution ([S-17]; the ∇U∗ρ term of eq:Fd).

The sum (∇U∗ρ)(x_a) = Σ_b ∇U(x_a - x_b) ρ(x_b) Δx² is a *linear* 2-D convolution of ρ (G×G) with
the table of ∇U at the (2G-1)² cell offsets. Zero-padding ρ to P×P with P ≥ 2G-1 (P a power of two)
makes the circular convolution of size P equal to the linear one on the G×G outputs kept: the result
is the same sum, not an approximation; only the rounding differs. The two components are packed as
one complex kernel K = ∂₁U + i ∂₂U: ρ is real, so one inverse transform of FFT(ρ)·FFT(K) yields
(∂₁U∗ρ) + i (∂₂U∗ρ). FFT(K)·Δx²/P² is computed once on the host in float64
(:func:`gradU_spectrum`), once per distinct table (:func:`gradU_spectra`): run b is convolved
with its own ∇U.

Per run, three passes, all done by one thread (one launch, one parallel loop over scratch slots,
one per thread: runs w, w + NW, ... take slot w in turn, so it stays in cache; every scratch value
a run reads it has written first, so results do not depend on the slot, the thread count or the
batch; no atomics). Each pass transforms LANES = 8 lines at once, the lanes innermost and
contiguous in flat planar (re, im) buffers, so every butterfly is one 8-wide vector operation:

1. columns of ρ, lanes = columns, two per complex line: one FFT along i of z = ρ[:, k] + iρ[:, k+8]
   gives both zero-padded column spectra (ρ real, Hermitian in u), kept for u < P/2, with the real
   X[P/2] in the (zero) imaginary slot of X[0];
2. rows u < P/2 of the spectrum, lanes = rows (row P/2 rides in lane 0 with row 0, both real
   along k): forward FFT along k; then twice, for row u and its mirror P - u (Y[P-u, v] =
   conj Y[u, -v], ρ real): × FFT(K), inverse FFT along v, columns k < P/2 kept;
3. columns k < G, lanes = columns: inverse FFT along u, rows < G kept; real part = x-component,
   imaginary = y-component.

That is ⌈G/16⌉ + P/16 forward and P/8 + ⌈G/8⌉ inverse 8-line transforms (2 + 4 + 8 + 4 at G = 30,
the 142 single lines of a line-at-a-time scheme with 10 lanes of padding): forward transforms do not
read their zero upper half, inverse ones compute only the half of their outputs kept.

Each length-P transform is a two-level Cooley–Tukey split P = R1·R2 (8·8 for G = 30): R2 DFTs of
length R1, twiddles W_P^{n2 k1}, R1 DFTs of length R2, the short DFTs being fully unrolled radix-2
"codelets" with compile-time twiddles (±1, ±i exact). Only the distinct spectra FFT(K) are stored
(`khat`, with `kidx` mapping each run to its own), in the lanes' layout, rows u and their mirrors.

Code generation (Taichi 1.7.4, LLVM 15 on the CPU): the lane loops vectorise when they touch only
local buffers, or load from ndarrays before any store (a store, even to a local buffer, makes LLVM
reload an ndarray's base pointer and keeps those loads scalar); stores into ndarrays stay scalar,
so the transposes between passes are scalar stores into `work`.

Error bound, tested in tests/test_fft.py against the direct sum
(:func:`taichi_evac.kernels.fields.conv_gradU_kernel`) and the reference: a radix-2 FFT of length
P in floating point with unit roundoff u has a normwise relative error ≤ c·u·log₂P, c a small
constant (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., §24.1). Chained through
the forward and inverse 2-D transforms and the pointwise product, and the Δx² scaling,

    max_a |conv_fft(x_a) - conv_exact(x_a)| ≤ c' · u · log₂(P²) · ‖ρ‖₂ · max|FFT(K)| · Δx²/P,

with c' ≈ 3. For a non-negative density (no cancellation in ‖ρ‖₂ against the output) this is below
1e-13 · max_a |∇U∗ρ| in float64 and 1e-5 · max_a |∇U∗ρ| in float32 at G = 30; measured values are
~2e-15 and ~3e-7, at most a few times the rounding of the direct sum itself.
"""
import math
import os
from functools import lru_cache

import numpy as np
import taichi as ti

from .. import runtime as rt
from .launch import kernel


def fft_size(G: int) -> int:
    """P: the smallest power of two ≥ 2G - 1 (linear convolution without wrap-around)."""
    P = 1
    while P < 2 * G - 1:
        P *= 2
    return max(P, 2)


def fft_split(P: int) -> tuple:
    """(R1, R2) with R1·R2 = P, R1 ≥ R2, both powers of two (the two-level split)."""
    L = P.bit_length() - 1
    R1 = 1 << ((L + 1) // 2)
    return R1, P // R1


@lru_cache(maxsize=None)
def _bitrev(R: int) -> tuple:
    bits = R.bit_length() - 1
    return tuple(int(format(n, f"0{bits}b")[::-1], 2) if bits else 0 for n in range(R))


def gradU_spectrum(gradU_tab: np.ndarray, G: int) -> np.ndarray:
    """(P, P, 2) FFT of the wrapped complex kernel K = ∂₁U + i ∂₂U, times Δx²/P² (the inverse
    transform's normalisation); [..., 0] real, [..., 1] imaginary part. Computed in float64.

    gradU_tab (2G-1, 2G-1, 2) holds ∇U at the cell offsets (di, dk) - (G-1) [S-17]; offset d sits at
    index d mod P of the wrapped kernel.
    """
    P = fft_size(G)
    tab = np.asarray(gradU_tab, dtype=np.float64)
    wrapped = np.zeros((P, P), np.complex128)
    idx = np.arange(-(G - 1), G) % P
    wrapped[np.ix_(idx, idx)] = tab[..., 0] + 1j * tab[..., 1]
    spec = np.fft.fft2(wrapped) * ((1.0 / G) ** 2 / P ** 2)
    return np.stack([spec.real, spec.imag], axis=-1)


def twiddles(P: int) -> np.ndarray:
    """(P, 2) cos, sin of 2πm/P, m = 0..P-1 (float64; cast to the working precision by the caller)."""
    m = np.arange(P)
    return np.stack([np.cos(2 * np.pi * m / P), np.sin(2 * np.pi * m / P)], axis=-1)


# --------------------------------------------------------------------------- layouts
LANES = 8  # lines transformed together: one butterfly is one LANES-wide operation


def _up(n: int, m: int) -> int:
    return -(-n // m) * m


def layout(G: int, P: int) -> dict:
    """The per-run sizes of the flat planar arrays (see the module docstring): KP columns of ρ in
    pass 1 (pairs of lane groups), W1 spectrum rows u < P/2 a lane group's width, WT the width of
    the column results, and the per-run sizes of `work` and of one spectrum in `khat`."""
    L = LANES
    KP, W1 = _up(G, 2 * L), _up(P // 2, L)
    WT = max(P // 2, L)  # = max(P/2, L·⌈G/L⌉), as G ≤ P/2
    return dict(KP=KP, W1=W1, WT=WT, WS=2 * P * WT + 2 * KP * W1, KS=4 * P * W1)


def _sizes(G: int, P: int) -> tuple:
    d = layout(G, P)
    return d["KP"], d["W1"], d["WT"], d["WS"], d["KS"]


#: PaperArrays' shapes (Dims' names: F = P), the same as :func:`khat_shape` / :func:`work_shape`
KHAT_SHAPE = "B*4*F*(8*((F//2+7)//8))"
WORK_SHAPE = "B*(2*F*(F//2 + (8 - F//2)*(F < 16)) + 2*16*((G+15)//16)*8*((F//2+7)//8))"


def khat_shape(B: int, P: int) -> tuple:
    """Room for B distinct spectra (flat)."""
    return (B * 4 * P * _up(P // 2, LANES),)


def work_shape(B: int, G: int, P: int) -> tuple:
    return (B * layout(G, P)["WS"],)


def pack_spectrum(spec: np.ndarray) -> np.ndarray:
    """(P, P, 2) spectrum -> the kernel's flat planar tables of one spectrum: [t, c, v, u] for
    lane rows u < W1, t = 0: K̂[u, v] (the rows u < P/2 computed directly), t = 1: K̂[P - u, v]
    (their Hermitian mirrors), K̂[P/2, v] at u = 0 (row P/2 rides in lane 0 with row 0); c = re, im.
    Lanes u ≥ P/2 (P < 16) are zero."""
    P = spec.shape[0]
    H, W1 = P // 2, _up(P // 2, LANES)
    out = np.zeros((2, 2, P, W1))
    u = np.arange(H)
    mirror = np.where(u == 0, H, (P - u) % P)
    for t, rows in enumerate((u, mirror)):
        for c in range(2):
            out[t, c, :, :H] = spec[rows, :, c].T
    return out.reshape(-1)


def gradU_spectra(gradU_tabs, G: int):
    """(khat, kidx): the distinct spectra (:func:`gradU_spectrum`) of the runs' tables
    gradU_tabs[b] (2G-1, 2G-1, 2), packed (:func:`pack_spectrum`) one after another in a flat
    array with room for one per run (:func:`khat_shape`), and kidx (B,) int32, run b's spectrum.
    Equal tables are transformed and stored once: runs sharing ∇U read one table (less memory
    traffic), and run b's result does not depend on which others share it."""
    done: dict = {}
    packed, kidx = [], []
    for tab in gradU_tabs:
        tab = np.asarray(tab, dtype=np.float64)
        key = tab.tobytes()
        if key not in done:
            done[key] = len(packed)
            packed.append(pack_spectrum(gradU_spectrum(tab, G)))
        kidx.append(done[key])
    B, P = len(kidx), fft_size(G)
    khat = np.zeros(khat_shape(B, P))
    khat[:sum(p.size for p in packed)] = np.concatenate(packed)
    return khat, np.asarray(kidx, np.int32)


# --------------------------------------------------------------------------- transforms of LANES lines
@ti.func
def _twiddle_static(xr, xi, j: ti.template(), m: ti.template(), sign: ti.template()):
    """(xr + i xi) e^{sign 2πi j/m}, compile-time angle: ±1 and ±i exactly, the odd multiples
    of π/4 with two multiplies."""
    q = ti.static(8.0 * (j % m) / m)  # the angle in eighths of a turn
    rr, ri = xr, xi
    if ti.static(abs(q - 0.0) < 1e-12):
        rr, ri = xr, xi
    elif ti.static(abs(q - 2.0) < 1e-12):  # sign i
        rr, ri = -sign * xi, sign * xr
    elif ti.static(abs(q - 4.0) < 1e-12):
        rr, ri = -xr, -xi
    elif ti.static(abs(q - 6.0) < 1e-12):  # -sign i
        rr, ri = sign * xi, -sign * xr
    elif ti.static(abs(q - round(q)) < 1e-12 and int(round(q)) % 2 == 1):
        c = ti.static(math.sqrt(0.5))
        sr = ti.static(1.0 if int(round(q)) in (1, 7) else -1.0)  # sign of cos
        si = ti.static(sign * (1.0 if int(round(q)) in (1, 3) else -1.0))  # sign of sin
        # (xr + i xi)(sr + i si) c
        rr, ri = c * (sr * xr - si * xi), c * (sr * xi + si * xr)
    else:
        wr = ti.static(math.cos(2 * math.pi * j / m))
        wi = ti.static(sign * math.sin(2 * math.pi * j / m))
        rr, ri = xr * wr - xi * wi, xr * wi + xi * wr
    return rr, ri


@ti.func
def codelet(vr, vi, R: ti.template(), sign: ti.template()):
    """X[k] = Σ_n x[n] e^{sign·2πi kn/R} for a short power-of-two R, natural order in and out:
    radix-2 decimation in time, fully unrolled, compile-time twiddles (exact for ±1, ±i)."""
    perm = ti.static(_bitrev(R))
    ar = ti.Vector([vr[perm[n]] for n in ti.static(range(R))])
    ai = ti.Vector([vi[perm[n]] for n in ti.static(range(R))])
    for st in ti.static(range(R.bit_length() - 1)):
        h = ti.static(1 << st)
        for blk in ti.static(range(0, R, 2 * h)):
            for j in ti.static(range(h)):
                a = ti.static(blk + j)
                c = ti.static(blk + j + h)
                tr, tq = _twiddle_static(ar[c], ai[c], j, 2 * h, sign)
                xr, xq = ar[a], ai[a]
                ar[a] = xr + tr
                ai[a] = xq + tq
                ar[c] = xr - tr
                ai[c] = xq - tq
    return ar, ai


@ti.func
def fft_lanes(xr: ti.template(), xi: ti.template(), mr: ti.template(), mi: ti.template(),
              tw: ti.template(), P: ti.template(), R1: ti.template(), R2: ti.template(),
              sign: ti.template(), half_in: ti.template(), half_out: ti.template()):
    """LANES unnormalised DFTs of length P = R1·R2 in place on the local planar buffers xr, xi
    (element n of lane l at n·LANES + l), through mr, mi: n = R2 n1 + n2, k = k1 + R1 k2,
    X[k] = Σ_{n2} W_{R2}^{n2 k2} W_P^{n2 k1} Σ_{n1} W_{R1}^{n1 k1} x[n]. The innermost loop runs
    over the lanes (contiguous, the same arithmetic: one vector operation per butterfly).
    half_in: x[n] = 0 for n ≥ P/2 (not read: zero-padded input, n1 < R1/2); half_out: only X[k],
    k < P/2, is wanted (k2 < R2/2; the rest is neither computed nor stored)."""
    L = ti.static(LANES)
    for n2 in range(R2):
        # the twiddles W_P^{n2 k1} into locals first: the lane loop then touches only local
        # buffers, which LLVM vectorises (a load from an ndarray in it keeps it scalar)
        twr = ti.Vector([tw[n2 * k1, 0] for k1 in ti.static(range(R1))])
        twi = ti.Vector([sign * tw[n2 * k1, 1] for k1 in ti.static(range(R1))])
        for l in range(L):
            ar = ti.Vector([xr[(R2 * n1 + n2) * L + l] if ti.static(not half_in or n1 < R1 // 2) else 0.0
                            for n1 in ti.static(range(R1))])
            ai = ti.Vector([xi[(R2 * n1 + n2) * L + l] if ti.static(not half_in or n1 < R1 // 2) else 0.0
                            for n1 in ti.static(range(R1))])
            ar, ai = codelet(ar, ai, R1, sign)
            for k1 in ti.static(range(R1)):
                base = (n2 + R2 * k1) * L
                if ti.static(k1 == 0):
                    mr[base + l] = ar[k1]
                    mi[base + l] = ai[k1]
                else:
                    wr, wi = twr[k1], twi[k1]
                    mr[base + l] = ar[k1] * wr - ai[k1] * wi
                    mi[base + l] = ar[k1] * wi + ai[k1] * wr
    for k1 in range(R1):
        for l in range(L):
            base = R2 * k1 * L + l
            br = ti.Vector([mr[base + n2 * L] for n2 in ti.static(range(R2))])
            bi = ti.Vector([mi[base + n2 * L] for n2 in ti.static(range(R2))])
            br, bi = codelet(br, bi, R2, sign)
            for k2 in ti.static(range(R2)):
                if ti.static(not half_out or R2 == 1 or k2 < R2 // 2):
                    xr[(k1 + R1 * k2) * L + l] = br[k2]
                    xi[(k1 + R1 * k2) * L + l] = bi[k2]


@ti.func
def _passes(rho: ti.template(), khat: ti.template(), tw: ti.template(), G: ti.template(),
            P: ti.template(), R1: ti.template(), R2: ti.template(), sc: ti.template(), wo, ko,
            out: ti.template(), b):
    L = ti.static(LANES)
    H = ti.static(P // 2)
    KP, W1, WT, WS, KS = ti.static(_sizes(G, P))
    t_re = wo  # T[u, k]: the column results, pass 2 -> pass 3
    t_im = wo + P * WT
    s_re = wo + 2 * P * WT  # S1[k, u]: the column spectra, pass 1 -> pass 2
    s_im = s_re + KP * W1
    xr = ti.Vector.zero(float, P * L)
    xi = ti.Vector.zero(float, P * L)
    mr = ti.Vector.zero(float, P * L)
    mi = ti.Vector.zero(float, P * L)
    yr = ti.Vector.zero(float, P * L)
    yi = ti.Vector.zero(float, P * L)
    # 1. columns of ρ in pairs, lanes = columns: z = ρ[:, k] + i ρ[:, k + L] (both real), one
    #    transform along i gives both column spectra, X_k[u] = (Z[u] + conj Z[-u])/2 and
    #    X_{k+L}[u] = (Z[u] - conj Z[-u])/2i, kept for u < P/2 (Hermitian), X[P/2] (real) in the
    #    imaginary slot of u = 0 (X[0] is real too)
    for g in range(KP // (2 * L)):
        for n in range(H):
            row = ti.min(n, G - 1)
            for l in ti.static(range(L)):  # straight-line: SLP-vectorised
                ka = 2 * L * g + l
                kb = ka + L
                va = rho[b, row, ti.min(ka, G - 1)]
                vb = rho[b, row, ti.min(kb, G - 1)]
                xr[n * L + l] = va if n < G and ka < G else 0.0
                xi[n * L + l] = vb if n < G and kb < G else 0.0
        fft_lanes(xr, xi, mr, mi, tw, P, R1, R2, -1, True, False)
        for l in range(L):
            ka = 2 * L * g + l
            kb = ka + L
            sc[s_re + ka * W1] = xr[l]
            sc[s_im + ka * W1] = xr[H * L + l]
            sc[s_re + kb * W1] = xi[l]
            sc[s_im + kb * W1] = xi[H * L + l]
        for u in range(1, H):
            for l in range(L):
                ka = 2 * L * g + l
                kb = ka + L
                zr, zi = xr[u * L + l], xi[u * L + l]
                cr, ci = xr[(P - u) * L + l], xi[(P - u) * L + l]
                sc[s_re + ka * W1 + u] = 0.5 * (zr + cr)
                sc[s_im + ka * W1 + u] = 0.5 * (zi - ci)
                sc[s_re + kb * W1 + u] = 0.5 * (zi + ci)
                sc[s_im + kb * W1 + u] = 0.5 * (cr - zr)
    # 2. rows u < P/2 of the spectrum, lanes = rows (row P/2 rides in lane 0 with row 0, both
    #    real along k): forward transform along k (k ≥ G zero), then twice: × FFT(K) and inverse
    #    transform along v, k < P/2 kept: side 0 row u itself, side 1 its mirror P - u,
    #    Y[P-u, v] = conj Y[u, -v] (ρ real)
    for g in range(W1 // L):
        u0 = g * L
        for n in range(H):
            row = ti.min(n, G - 1)
            for l in ti.static(range(L)):  # straight-line: SLP-vectorised
                vr = sc[s_re + row * W1 + u0 + l]
                vi = sc[s_im + row * W1 + u0 + l]
                yr[n * L + l] = vr if n < G else 0.0
                yi[n * L + l] = vi if n < G else 0.0
        fft_lanes(yr, yi, mr, mi, tw, P, R1, R2, -1, True, False)
        for side in range(2):
            kt = ko + side * 2 * P * W1
            sg = 1.0 - 2.0 * side
            for v in range(P):
                m = v if side == 0 else (P - v) % P
                # the table's lanes into locals before any store: a store (even to a local
                # buffer) makes LLVM reload an ndarray's base pointer, which keeps the loads scalar
                kr = ti.Vector([khat[kt + v * W1 + u0 + l] for l in ti.static(range(L))])
                ki = ti.Vector([khat[kt + P * W1 + v * W1 + u0 + l] for l in ti.static(range(L))])
                for l in ti.static(range(L)):  # straight-line: SLP-vectorised
                    ar, ai = yr[m * L + l], sg * yi[m * L + l]
                    xr[v * L + l] = ar * kr[l] - ai * ki[l]
                    xi[v * L + l] = ar * ki[l] + ai * kr[l]
            if g == 0:  # lane 0 holds rows 0 and P/2: Y0 = (Z + C)/2, Y_{P/2} = (Z - C)/2i, C = conj Z[-v]
                for v in range(P):
                    w = (P - v) % P
                    zr, zi, cr, ci = yr[v * L], yi[v * L], yr[w * L], -yi[w * L]
                    ar, ai = 0.5 * (zr + cr), 0.5 * (zi + ci)
                    if side == 1:
                        ar, ai = 0.5 * (zi - ci), 0.5 * (cr - zr)
                    br = khat[kt + v * W1]
                    bi = khat[kt + P * W1 + v * W1]
                    xr[v * L] = ar * br - ai * bi
                    xi[v * L] = ar * bi + ai * br
            fft_lanes(xr, xi, mr, mi, tw, P, R1, R2, 1, False, True)
            for l in range(L):
                u = u0 + l
                if H % L == 0 or u < H:
                    r = u
                    if side == 1:
                        r = P - u if u > 0 else H
                    for k in range(H if R2 > 1 else P):
                        if k < WT:
                            sc[t_re + r * WT + k] = xr[k * L + l]
                            sc[t_im + r * WT + k] = xi[k * L + l]
    # 3. columns k < G, lanes = columns: inverse transform along u, rows a < G kept;
    #    (∂₁U∗ρ) + i(∂₂U∗ρ)
    for g in range((G + L - 1) // L):
        k0 = g * L
        for n in range(P):
            for l in ti.static(range(L)):  # straight-line: SLP-vectorised
                xr[n * L + l] = sc[t_re + n * WT + k0 + l]
                xi[n * L + l] = sc[t_im + n * WT + k0 + l]
        fft_lanes(xr, xi, mr, mi, tw, P, R1, R2, 1, False, True)
        ob = b * 2 * G * G + k0  # planar flat rows: component c of (a, k) at (2b + c) G² + a G + k
        for a in range(G):
            for l in range(L):
                if k0 + l < G:
                    out[ob + a * G + l] = xr[a * L + l]
                    out[ob + G * G + a * G + l] = xi[a * L + l]


@ti.func
def conv_gradU_fft_run(rho: ti.template(), khat: ti.template(), kidx: ti.template(),
                       tw: ti.template(), G: ti.template(), P: ti.template(), R1: ti.template(),
                       R2: ti.template(), work: ti.template(), out: ti.template(), b, slot):
    """∇U∗ρ of run b [S-17]: three passes over scratch slot `slot`, LANES lines at a time.
    Every scratch value a run reads it has written before (the junk lanes of P < 16 aside,
    never stored), so the result does not depend on the slot or on the runs before it."""
    KP, W1, WT, WS, KS = ti.static(_sizes(G, P))
    _passes(rho, khat, tw, G, P, R1, R2, work, slot * WS, kidx[b] * KS, out, b)


@kernel
def conv_gradU_fft_kernel(
    rho: ti.types.ndarray(ndim=3),  # (B, G, G)
    khat: ti.types.ndarray(ndim=1),  # the distinct FFT(∂₁U + i∂₂U) Δx²/P², packed (gradU_spectra)
    kidx: ti.types.ndarray(ndim=1),  # (B,) int32: run b's spectrum
    tw: ti.types.ndarray(ndim=2),  # (P, 2) cos, sin of 2πm/P
    G: ti.template(),
    P: ti.template(),
    R1: ti.template(),
    R2: ti.template(),
    NW: ti.i32,  # scratch slots in use: runs w, w + NW, ... take slot w in turn
    # outputs
    work: ti.types.ndarray(ndim=1),  # (B·WS,) flat planar scratch (layout), NW slots used
    out: ti.types.ndarray(ndim=1),  # (B·2·G·G,) ∇U∗ρ [S-17], planar flat rows
):
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for w in range(NW):  # one thread per slot; its runs in turn, so the slot stays in cache
        for j in range((rho.shape[0] - w + NW - 1) // NW):
            conv_gradU_fft_run(rho, khat, kidx, tw, G, P, R1, R2, work, out, w + j * NW, w)


def conv_gradU_fft(rho, khat, tw, work, out, kidx) -> None:
    """Launcher: ∇U∗ρ of every run into `out` (B·2·G·G,), planar flat rows (component c of cell
    (a, k) of run b at (2b + c) G² + a G + k; controllers.paper.cells views it as (B, G, G, 2)).
    `khat`, `kidx` from
    :func:`gradU_spectra`, `tw` (P, 2) from :func:`twiddles`, `work` a :func:`work_shape`
    scratch array, all allocated once."""
    B, G = int(rho.shape[0]), int(rho.shape[1])
    P = fft_size(G)
    R1, R2 = fft_split(P)
    cfg = rt.current()
    if cfg is not None and cfg.arch == "cpu":  # a slot per thread: the scratch stays in cache
        nw = min(B, cfg.threads or os.cpu_count() or 1)
    else:
        nw = B
    conv_gradU_fft_kernel(rho, khat, kidx, tw, G, P, R1, R2, nw, work, out)


def conv_gradU(out, pa) -> None:
    """Launcher: ∇U∗ρ of ``out.rho`` into ``pa.conv`` [S-17], with the spectra, twiddles and
    scratch of ``pa`` (controllers/paper.py PaperArrays: conv_khat, conv_kidx, conv_tw, conv_work)."""
    conv_gradU_fft(out.rho, pa.conv_khat, pa.conv_tw, pa.conv_work, pa.conv, pa.conv_kidx)
