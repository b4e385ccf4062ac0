"""∇U∗ρ on the grid by an exact FFT convolution ([S-17]; the ∇U∗ρ term of eq:Fd).

The sum (∇U∗ρ)(x_a) = Σ_b ∇U(x_a - x_b) ρ(x_b) Δx² is a *linear* 2-D convolution of ρ (G×G) with
the table of ∇U at the (2G-1)² cell offsets. Zero-padding ρ to P×P with P ≥ 2G-1 (P a power of two)
makes the circular convolution of size P equal to the linear one on the G×G outputs kept: the result
is the same sum, not an approximation; only the rounding differs. The two components are packed as
one complex kernel K = ∂₁U + i ∂₂U: ρ is real, so one inverse transform of FFT(ρ)·FFT(K) yields
(∂₁U∗ρ) + i (∂₂U∗ρ). FFT(K)·Δx²/P² is computed once on the host in float64
(:func:`gradU_spectrum`), one per run (:func:`gradU_spectra`): run b is convolved with its own ∇U.

Per run, three passes, all done by the run's own thread (one launch, one parallel loop over the
runs: the run's (G, P) scratch stays in cache; no atomics, so results do not depend on thread count
or batch composition), each row or column of the spectrum computed serially and written once:

1. rows i < G, two at a time: ρ is real, so one complex FFT of ρ[i] + iρ[i+1] gives both zero-padded
   row spectra (rows ≥ G are zero, never stored); only columns v ≤ P/2 are kept;
2. columns v ≤ P/2: forward FFT; column P - v is its Hermitian mirror (ρ real); both × FFT(K),
   inverse FFT, rows a < G kept;
3. rows a < G: inverse FFT, columns < G kept; real part = x-component, imaginary = y-component.

The real-input packing and the mirror cut the length-P transforms per run from 2G + 2P to
⌈G/2⌉ + P/2 + 1 forward and P + G inverse ones (142 instead of 188 at G = 30): the same sums, only
the rounding differs.

Each length-P transform is a two-level Cooley–Tukey split P = R1·R2 (8·8 for G = 30): R2 DFTs of
length R1, twiddles W_P^{n2 k1}, R1 DFTs of length R2, the short DFTs being fully unrolled radix-2
"codelets" with compile-time twiddles. (A fully unrolled length-64 transform runs no faster and
takes ~100 s to compile.)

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


def gradU_spectra(gradU_tabs, G: int) -> np.ndarray:
    """(B, P, P, 2) :func:`gradU_spectrum` of each run's table gradU_tabs[b] (2G-1, 2G-1, 2);
    equal tables are transformed once."""
    done: dict = {}
    out = []
    for tab in gradU_tabs:
        tab = np.asarray(tab, dtype=np.float64)
        key = tab.tobytes()
        if key not in done:
            done[key] = gradU_spectrum(tab, G)
        out.append(done[key])
    return np.stack(out)


def twiddles(P: int) -> np.ndarray:
    """(P, 2) cos, sin of 2πm/P, m = 0..P-1 (float64; cast to the working precision by the caller)."""
    m = np.arange(P)
    return np.stack([np.cos(2 * np.pi * m / P), np.sin(2 * np.pi * m / P)], axis=-1)


# --------------------------------------------------------------------------- 1-D transforms
@ti.func
def dft_codelet(vr, vi, R: ti.template(), sign: ti.template()):
    """X[k] = Σ_n x[n] e^{sign·2πi kn/R} for a short power-of-two R, natural order in and out:
    radix-2 decimation in time, fully unrolled, twiddles rounded once from double."""
    perm = ti.static(_bitrev(R))
    ar = ti.Vector([vr[perm[n]] for n in ti.static(range(R))])
    ai = ti.Vector([vi[perm[n]] for n in ti.static(range(R))])
    for st in ti.static(range(R.bit_length() - 1)):
        h = ti.static(1 << st)
        for blk in ti.static(range(0, R, 2 * h)):
            for j in ti.static(range(h)):
                a = ti.static(blk + j)
                c = ti.static(blk + j + h)
                tr, tq = ar[c], ai[c]
                if ti.static(j != 0):
                    wr = ti.static(math.cos(2 * math.pi * j / (2 * h)))
                    wi = ti.static(sign * math.sin(2 * math.pi * j / (2 * h)))
                    tr, tq = ar[c] * wr - ai[c] * wi, ar[c] * wi + ai[c] * wr
                xr, xq = ar[a], ai[a]
                ar[a] = xr + tr
                ai[a] = xq + tq
                ar[c] = xr - tr
                ai[c] = xq - tq
    return ar, ai


@ti.func
def fft_line(xr, xi, tw: ti.template(), P: ti.template(), R1: ti.template(), R2: ti.template(),
             sign: ti.template()):
    """Unnormalised DFT of length P = R1·R2 (sign -1 forward, +1 inverse), natural order in and out:
    n = R2 n1 + n2, k = k1 + R1 k2, X[k] = Σ_{n2} W_{R2}^{n2 k2} W_P^{n2 k1} Σ_{n1} W_{R1}^{n1 k1} x[n].
    xr, xi are length-P local vectors; tw (P, 2) the cos/sin table of :func:`twiddles`."""
    yr = ti.Vector.zero(float, P)
    yi = ti.Vector.zero(float, P)
    for n2 in range(R2):
        vr = ti.Vector([xr[R2 * n1 + n2] for n1 in ti.static(range(R1))])
        vi = ti.Vector([xi[R2 * n1 + n2] for n1 in ti.static(range(R1))])
        vr, vi = dft_codelet(vr, vi, R1, sign)
        for k1 in ti.static(range(R1)):
            wr = tw[n2 * k1, 0]
            wi = sign * tw[n2 * k1, 1]
            yr[k1 + R1 * n2] = vr[k1] * wr - vi[k1] * wi
            yi[k1 + R1 * n2] = vr[k1] * wi + vi[k1] * wr
    for k1 in range(R1):
        vr = ti.Vector([yr[k1 + R1 * n2] for n2 in ti.static(range(R2))])
        vi = ti.Vector([yi[k1 + R1 * n2] for n2 in ti.static(range(R2))])
        vr, vi = dft_codelet(vr, vi, R2, sign)
        for k2 in ti.static(range(R2)):
            xr[k1 + R1 * k2] = vr[k2]
            xi[k1 + R1 * k2] = vi[k2]
    return xr, xi


@ti.func
def conv_gradU_fft_run(rho: ti.template(), khat: ti.template(), tw: ti.template(), G: ti.template(),
                       P: ti.template(), R1: ti.template(), R2: ti.template(),
                       work: ti.template(), out: ti.template(), b):
    """∇U∗ρ of run b [S-17]: three passes of length-P transforms over its (G, P) scratch."""
    H = P // 2
    # 1. rows i < G in pairs: one complex transform of z = ρ[i] + i ρ[i+1] (both real) yields both
    #    row spectra, X_i[v] = (Z[v] + conj Z[-v])/2 and X_{i+1}[v] = (Z[v] - conj Z[-v])/2i; only
    #    v ≤ P/2 is kept (ρ is real: the rest follows by Hermitian symmetry, used in pass 2)
    for i2 in range((G + 1) // 2):
        i = 2 * i2
        two = i + 1 < G  # an odd G leaves the last row alone (imaginary part 0)
        xr = ti.Vector.zero(float, P)
        xi = ti.Vector.zero(float, P)
        for n in range(G):
            xr[n] = rho[b, i, n]
            if two:
                xi[n] = rho[b, i + 1, n]
        xr, xi = fft_line(xr, xi, tw, P, R1, R2, -1)
        for v in range(H + 1):
            w = (P - v) % P
            zr, zi, cr, ci = xr[v], xi[v], xr[w], xi[w]
            work[b, i, v, 0] = 0.5 * (zr + cr)
            work[b, i, v, 1] = 0.5 * (zi - ci)
            if two:
                work[b, i + 1, v, 0] = 0.5 * (zi + ci)
                work[b, i + 1, v, 1] = -0.5 * (zr - cr)
    # 2. columns v ≤ P/2: forward transform (rows ≥ G are zero); column P - v of the spectrum of
    #    the real ρ is its mirror, Y[u, P-v] = conj Y[-u, v]; each column then × FFT(K), inverse
    #    transform, rows a < G kept. Column v's turn writes only columns v and P - v, which no
    #    later turn reads.
    for v in range(H + 1):
        yr = ti.Vector.zero(float, P)
        yi = ti.Vector.zero(float, P)
        for i in range(G):
            yr[i] = work[b, i, v, 0]
            yi[i] = work[b, i, v, 1]
        yr, yi = fft_line(yr, yi, tw, P, R1, R2, -1)
        for side in range(2):
            col = v if side == 0 else P - v
            if side == 0 or (v != 0 and v != H):
                xr = ti.Vector.zero(float, P)
                xi = ti.Vector.zero(float, P)
                for u in range(P):
                    ar, ai = yr[u], yi[u]
                    if side == 1:
                        m = (P - u) % P
                        ar, ai = yr[m], -yi[m]
                    br, bi = khat[b, u, col, 0], khat[b, u, col, 1]  # run b's FFT(K)
                    xr[u] = ar * br - ai * bi
                    xi[u] = ar * bi + ai * br
                xr, xi = fft_line(xr, xi, tw, P, R1, R2, 1)
                for a in range(G):
                    work[b, a, col, 0] = xr[a]
                    work[b, a, col, 1] = xi[a]
    # 3. rows a < G: inverse transform, k < G kept; (∂₁U∗ρ) + i(∂₂U∗ρ)
    for a in range(G):
        xr = ti.Vector.zero(float, P)
        xi = ti.Vector.zero(float, P)
        for v in range(P):
            xr[v] = work[b, a, v, 0]
            xi[v] = work[b, a, v, 1]
        xr, xi = fft_line(xr, xi, tw, P, R1, R2, 1)
        for k in range(G):
            out[b, a, k, 0] = xr[k]
            out[b, a, k, 1] = xi[k]


@kernel
def conv_gradU_fft_kernel(
    rho: ti.types.ndarray(ndim=3),  # (B, G, G)
    khat: ti.types.ndarray(ndim=4),  # (B, P, P, 2) run b's FFT(∂₁U + i∂₂U) Δx²/P² (gradU_spectra)
    tw: ti.types.ndarray(ndim=2),  # (P, 2) cos, sin of 2πm/P
    G: ti.template(),
    P: ti.template(),
    R1: ti.template(),
    R2: ti.template(),
    # outputs
    work: ti.types.ndarray(ndim=4),  # (B, G, P, 2) scratch: row spectra, then column results
    out: ti.types.ndarray(ndim=4),  # (B, G, G, 2) ∇U∗ρ [S-17]
):
    ti.loop_config(serialize=rt.SERIAL, block_dim=rt.RUN_BLOCK)
    for b in range(rho.shape[0]):  # one thread per run: its scratch stays in cache
        conv_gradU_fft_run(rho, khat, tw, G, P, R1, R2, work, out, b)


def conv_gradU_fft(rho, khat, tw, work, out) -> None:
    """Launcher: ∇U∗ρ of every run into `out` (B, G, G, 2). `khat` (B, P, P, 2) from
    :func:`gradU_spectra`, `tw` (P, 2) from :func:`twiddles`, `work` a (B, G, P, 2) scratch array,
    all allocated once (see :func:`alloc`)."""
    G, P = int(rho.shape[1]), int(khat.shape[1])
    R1, R2 = fft_split(P)
    conv_gradU_fft_kernel(rho, khat, tw, G, P, R1, R2, work, out)



def conv_gradU(out, pa) -> None:
    """Launcher: ∇U∗ρ of ``out.rho`` into ``pa.conv`` [S-17], with the spectra, twiddles and
    scratch of ``pa`` (controllers/paper.py PaperArrays: conv_khat, conv_tw, conv_work)."""
    conv_gradU_fft(out.rho, pa.conv_khat, pa.conv_tw, pa.conv_work, pa.conv)
