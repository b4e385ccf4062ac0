"""Roofline: every Taichi line also carries flops and bytes per run-iteration, counted from the
code (:data:`COUNTS`, one function a line, the convention above it), the achieved gflops and gbs,
their fractions frac_flops and frac_bw of the machine's peaks and bound ("compute" or "memory":
the arithmetic intensity ai against the ridge point). The peaks are measured on the spot, once a
bench run, on the benchmark's threads (:func:`measure_peaks`: an FMA loop in f32 and f64, a
streaming copy; and on one thread, the peaks of the one-run lines, whose kernels run serial)
and recorded in the machine record (peak_gflops_f32, peak_gflops_f64, peak_gbs, and their
``_1thread`` twins); the printed table and ``--compare`` show them. ``--roofline`` prints them as
a table of their own (:func:`print_roofline`) and adds one ``record: "roofline"`` a Taichi line
(:func:`roofline_records`: the counts, the rates, the peaks of its precision, the fractions and
the bound), which ``--compare`` shows old -> new; :func:`count_flops_bytes` gives a kernel's
counts from (N, n, G, B) and states the counting convention.
"""
from __future__ import annotations

import functools
import math
import os
import sys
import time
from typing import List, Optional

from .machine import simd_width
from .tables import peaks_line
from .timing import ROBOTS


# Every Taichi line carries its work, counted from the code (the count functions below, one per
# line, each naming the kernel code it counts), and the fraction of the machine's peak it reaches.
# flops: the arithmetic the kernel does as written: +, -, × 1 each (an FMA a·b + c counts 2),
#   ÷ and √ 1 each, a libm exp/sin/cos 1; comparisons, min/max, selects, floor, casts and integer
#   work 0; fields.exp_neg its polynomial: 7 + 2·degree (21 in f32, 33 in f64). Lanes a kernel
#   computes and then masks (padding humans, masked pair lanes) count: they are computed.
# bytes: the minimum traffic: each array argument read once and each written once (read and
#   written: twice) at its dtype's size; scratch arrays (written and read back within the launch,
#   the kernels' "scratch" arguments) do not count: they need not leave the cache.
# Both are per call over the batch; the records give them per run-iteration (÷ B).
PEAK_FMA_VECTORS = 8  # independent accumulators per thread, in SIMD vectors (FMA latency × ports)
PEAK_MIN_S = 0.2  # each peak sample runs at least this long
PEAK_COPY_BYTES = 1 << 28  # the copy's source array: 256 MiB, far beyond any cache


def exp_neg_flops(f64: bool) -> int:
    """fields.exp_neg: x·log2e + 0.5 (2), r = x - n·ln2_hi - n·ln2_lo (4), Horner (2 a degree),
    q·2^n (1)."""
    return 7 + 2 * (13 if f64 else 7)


def roofline_dims(scenario, B: int) -> dict:
    """The sizes the counts depend on, for a batch of B runs of ``scenario``."""
    from ..kernels.fft import fft_size
    from ..kernels.fields import kde_padded
    from ..geometry import layout

    s = scenario
    G = s.grid
    box = min(G, math.ceil(2 * s.robot.K_radius * G) + 3)  # control.support_box's side, cells
    lay = layout(s)
    return dict(B=B, N=s.humans, Np=kde_padded(s.humans), n=s.robots, G=G, P=fft_size(G),
                L=s.gains.rbf_lattice, E=len(lay.walls), Lo=s.n_obstacles,
                f64=s.precision == "f64", one_exp=bool(s.human.one_exponential), box=box,
                w=8 if s.precision == "f64" else 4)


def count_pair_forces(d: dict) -> tuple:
    """humans.pair_accel_fast_kernel: pair_sums_run's blocks of C = 32 lanes. Block J meets the
    J·C humans before it (a lane: dx, dy 2, r² 3, social_coef, four multiply-adds 8) and its own
    min(C, N - J·C) humans (the same less the two sums 4), then 2 subtractions per earlier human;
    social_coef: √ 1, -r/σ_a 1, exp_neg, e_r = e_a² 1 (or a second exp_neg and product), the
    coefficient 4; then 2 divisions a human. Bytes: human_pos, pair_par read, out written."""
    C = 32
    B, N, nb, w = d["B"], d["N"], d["Np"] // C, d["w"]
    e = exp_neg_flops(d["f64"])
    coef = 7 + e if d["one_exp"] else 7 + 2 * e
    earlier = C * C * nb * (nb - 1) // 2  # lanes against earlier blocks
    own = N * C  # lanes within each block
    flops = earlier * (13 + coef) + own * (9 + coef) + 2 * C * nb * (nb - 1) // 2 + 2 * N
    return B * flops, B * w * (2 * N + 4 + 2 * N)


def count_kde(d: dict, l2: bool = False) -> tuple:
    """fields.kde_kernel (unit square): weights, G·N_pad of each axis (dx 1, c2·dx² 2, exp_neg),
    2 a row for the cell centre; the tile sums, G·⌈G/3⌉ tiles of 1 × 3 cells over N_pad humans
    (w 1, ρ 1, two momenta 4); per cell the scaling 3, ρ + ε 1, two divisions 2; with ``l2`` (the
    step), ‖ρ - ρ*‖: 3 a cell. Bytes: positions, velocities, kde_par read; ρ, u written (ρ* read
    too with l2, the error row written)."""
    B, N, Np, G, w = d["B"], d["N"], d["Np"], d["G"], d["w"]
    e = exp_neg_flops(d["f64"])
    tiles = G * (-(-G // 3))
    flops = 2 * G * Np * (3 + e) + 2 * G + tiles * 3 * Np * 6 + 6 * G * G + 8
    byts = 4 * N + 2 + 3 * G * G
    if l2:
        flops += 3 * G * G + 3
        byts += G * G + 1
    return B * flops, B * w * byts


def fft_line_flops(P: int) -> int:
    """fft.fft_line of length P = R1·R2: R2 codelets of length R1, the twiddles (sign·tw 1 and a
    complex product 6 per point), R1 codelets of length R2; a codelet of length R: R/2
    butterflies (4) a stage and a complex product (6) for each twiddle j ≠ 0."""
    from ..kernels.fft import fft_split

    def codelet(R):
        f, h = 0, 1
        while h < R:
            f += (R // 2) * 4 + (R // (2 * h)) * (h - 1) * 6
            h *= 2
        return f

    R1, R2 = fft_split(P)
    return R2 * codelet(R1) + 7 * P + R1 * codelet(R2)


def count_conv(d: dict) -> tuple:
    """fft.conv_gradU_fft_run, a length-P transform (fft_line_flops) per lane line: pass 1 KP/2
    lines (two columns of ρ each), pass 2 W1 rows × 3 (a forward transform, then the product and
    an inverse for the row and for its mirror), pass 3 ⌈G/8⌉·8 columns (fft.layout's KP, W1). The
    transforms' pruned halves (a zero half of the input, a half of the output not kept) count as
    written: the same count per line as the full transform. The column-pair split (8 a point of
    W1 rows) and the product with FFT(K) (6 a point, both sides). Bytes: ρ read, each distinct
    FFT(K) read once a call (the benchmark's runs share one), the twiddles; ∇U∗ρ written."""
    from ..kernels.fft import LANES, layout

    B, G, P, w = d["B"], d["G"], d["P"], d["w"]
    lay = layout(G, P)
    KP, W1 = lay["KP"], lay["W1"]
    lines = KP // 2 + 3 * W1 + -(-G // LANES) * LANES
    flops = lines * fft_line_flops(P) + 8 * (KP // 2) * W1 + 6 * 2 * P * W1
    return B * flops, w * (B * (G * G + 2 * G * G) + lay["KS"] + 2 * P)


def count_conv_direct(d: dict) -> tuple:
    """fields.conv_gradU_kernel: per cell G² terms (2 multiply-adds 4), then Δx² 4. Bytes: ρ and
    the (2G-1)² table read; ∇U∗ρ written."""
    B, G, w = d["B"], d["G"], d["w"]
    return B * G * G * (4 * G * G + 4), w * (B * 3 * G * G + 2 * (2 * G - 1) ** 2)


def count_robot_controller(d: dict) -> tuple:
    """robots.robot_accel_at: each other robot's coverage_repulsion (ξ 2, |ξ| 4, d³ 2, k ξ / d³
    4, the sum 2), each wall's (nearest_on_segment 12, the same 14), τ 10 (moving obstacles: none
    in the benchmark's scenario). Bytes: robot state, the walls, parameter rows read; τ written."""
    B, n, E, Lo, w = d["B"], d["n"], d["E"], d["Lo"], d["w"]
    flops = n * (14 * (n - 1) + 26 * E + 10)
    return B * flops, w * (B * (n * 7 + 5 + Lo * 13) + 8 * E) + w * B * 2 * n


def count_direction_controller(d: dict) -> tuple:
    """controllers/paper.py's update: count_conv, then control.paper_controller_kernel: per cell
    ud_values 21 and fd_values 58 (∇ρ̃ again, 8, and 50); update_weights_run's contractions
    8 G² L + 8 G L² and the update
    12 L²; per robot its support box (box² cells, each at the full cost: K̄ and its gradient in
    desired_force_run 27, D_i and the norms in direction_rates_run 27; an upper bound, cells off
    the disc skip part of it), 15 more a robot. Bytes: ρ, u, ∇ρ*, the RBF rows, ∇U∗ρ, robots,
    gains read; u_d, ŵ, F_d, the clip's max read and written; η, D_i, the active flags
    written."""
    B, G, L, n, box, w = d["B"], d["G"], d["L"], d["n"], d["box"], d["w"]
    cf, cb = count_conv(d)
    flops = (79 * G * G + 8 * G * G * L + 8 * G * L * L + 12 * L * L + n * (54 * box * box + 15)
             + 2 * G)
    read = 7 * G * G + L * G + 5 * n + 11
    rw = 2 * (4 * G * G + 2 * L * L + 1)
    return cf + B * flops, cb + w * B * (read + rw + 2 * n) + 4 * B * n


def count_step(d: dict) -> tuple:
    """Simulator.step: count_kde (with ‖ρ̃‖), count_direction_controller, then
    humans.human_accel_kernel (count_pair_forces, and per human G1 3, the sum 4, friction 4 and
    each robot's K̄ (ξ 2, r² 3, exp, amplitude, width 3, the sum 4), an upper bound: K̄ is skipped
    outside its radius), integrate's moves (per agent the Euler update 8 and the crossing test
    against each wall edge, ~20 a wall) and count_robot_controller. Bytes: the sum of the
    launches' (each launch's arrays at least once)."""
    N, n, E, B, w = d["N"], d["n"], d["E"], d["B"], d["w"]
    parts = [count_kde(d, l2=True), count_direction_controller(d), count_pair_forces(d),
             count_robot_controller(d)]
    flops = sum(f for f, _ in parts) + B * (N * (11 + 12 * n) + 2 * n + (N + n) * (8 + 20 * E))
    byts = sum(b for _, b in parts) + w * B * (N * 2 + 8 * (N + n)) + 4 * B * 2 * (N + n)
    return flops, byts


#: the counts of each line's Taichi kernels, per call over the batch
COUNTS = {"pair_forces": count_pair_forces, "kde_velocity": count_kde, "conv_gradU": count_conv,
          "conv_gradU_direct": count_conv_direct,
          "direction_controller": count_direction_controller,
          "robot_controller": count_robot_controller, "step": count_step}


def count_flops_bytes(kernel: str, N: int, n: int = ROBOTS, G: int = 30, B: int = 1,
                      precision: str = "f32", **scenario) -> tuple:
    """(flops, bytes) of one call of ``kernel`` (a key of :data:`COUNTS`) over a batch of B runs
    of N humans, n robots and the G × G grid (``scenario``: more Scenario fields), counted from
    the code by the count_* function beside each kernel.

    Convention. flops: the arithmetic the kernel does as written: +, -, × one each (a fused a·b + c
    counts 2), ÷ and √ one each, a libm exp / sin / cos one each; comparisons, min/max, selects,
    floor, casts and integer work none; fields.exp_neg its polynomial (:func:`exp_neg_flops`:
    21 in f32, 33 in f64). Lanes a kernel computes and then masks (the KDE's padding humans,
    masked pair lanes) count: they are computed. bytes: the minimum traffic: every array argument
    read once and every one written once (read and written: twice) at its dtype's size (int32
    flags 4 bytes); scratch written and read back within a launch does not count. A batch's flops
    are B runs'; tables the runs share (FFT twiddles, the walls, ∇U's table) are read once a call.
    The records give both per run-iteration (÷ B)."""
    from ..params import Scenario

    if kernel not in COUNTS:
        raise ValueError(f"kernel: unknown value {kernel!r}; allowed: {', '.join(COUNTS)}")
    s = Scenario(humans=N, robots=n, grid=G, precision=precision, **scenario)
    return COUNTS[kernel](roofline_dims(s, B))


def roofline_records(recs: List[dict], peaks: Optional[dict]) -> List[dict]:
    """One ``record: "roofline"`` a Taichi line that carries its counts: kernel, its
    configuration, flops and bytes per run-iteration, ai, gflops, gbs, the peaks of its
    precision (peak_gflops, peak_gbs), frac_flops, frac_bw and bound."""
    out = []
    for r in recs:
        if r.get("record") != "timing" or r.get("impl") != "taichi" or not r.get("flops"):
            continue
        out.append({
            "record": "roofline", **{k: r.get(k) for k in (
                "kernel", "impl", "N", "n", "B", "precision", "arch", "threads", "setup",
                "controller", "median_s", "flops", "bytes", "ai", "gflops", "gbs")},
            "peak_gflops": r.get("peak_gflops",
                                 (peaks or {}).get(f"peak_gflops_{r['precision']}")),
            "peak_gbs": r.get("peak_gbs", (peaks or {}).get("peak_gbs")),
            "peak_threads": r.get("peak_threads", (peaks or {}).get("peak_threads")),
            **{k: r.get(k) for k in ("frac_flops", "frac_bw", "bound")}})
    return out


def print_roofline(recs: List[dict], precision: str, peaks: Optional[dict] = None) -> None:
    """The roofline records of one precision: counts, achieved rates, fractions, bound."""
    if not recs:
        return
    print(f"\nroofline {precision}: per run-iteration (count_flops_bytes' convention), achieved "
          f"over the median time; {peaks_line(peaks)}")
    head = (f"{'kernel':22s} {'N':>5s} {'B':>4s}  {'Mflop':>10s} {'MB':>9s} {'flop/B':>7s}  "
            f"{'GFLOP/s':>8s} {'GB/s':>7s} {'peak GF/s':>9s} {'peak GB/s':>9s} {'%peakF':>6s} "
            f"{'%peakB':>6s} {'bound':>7s}")
    print(head)
    print("-" * len(head))

    def f(v, fmt, scale=1.0):
        return format(v * scale, fmt) if isinstance(v, (int, float)) else "-"

    for r in recs:
        print(f"{r['kernel']:22s} {r['N']:5d} {r['B']:4d}  {f(r['flops'], '.4f', 1e-6):>10s} "
              f"{f(r['bytes'], '.4f', 1e-6):>9s} {f(r['ai'], '.2f'):>7s}  "
              f"{f(r['gflops'], '.2f'):>8s} {f(r['gbs'], '.2f'):>7s} "
              f"{f(r['peak_gflops'], '.1f'):>9s} {f(r['peak_gbs'], '.2f'):>9s} "
              f"{f(r['frac_flops'], '.1f', 100):>6s} {f(r['frac_bw'], '.1f', 100):>6s} "
              f"{str(r.get('bound') or '-'):>7s}")
    sys.stdout.flush()


def roofline_fields(kernel: str, dims: dict, median_s: float, peaks: Optional[dict],
                    serial: bool = False) -> dict:
    """flops, bytes per run-iteration; gflops, gbs achieved; ai (flops/byte); frac_flops,
    frac_bw of the measured peaks of the record's precision (peak_gflops, peak_gbs; with
    ``serial``, a one-run line on the serial compilation, the one-thread peaks: peak_threads
    says which) and bound ("compute" when ai is at or above the ridge point
    peak_gflops/peak_gbs, else "memory"); None where there is no count or no peak."""
    fn = COUNTS.get(kernel)
    if fn is None:
        return {}
    flops, byts = fn(dims)
    B = dims["B"]
    out = {"flops": flops / B, "bytes": byts / B, "ai": flops / byts if byts else None,
           "gflops": flops / median_s / 1e9 if median_s > 0 else None,
           "gbs": byts / median_s / 1e9 if median_s > 0 else None,
           "frac_flops": None, "frac_bw": None, "bound": None}
    prec = "f64" if dims["f64"] else "f32"
    one = serial and (peaks or {}).get(f"peak_gflops_{prec}_1thread") is not None
    suffix = "_1thread" if one else ""
    pf = (peaks or {}).get(f"peak_gflops_{prec}{suffix}")
    pb = (peaks or {}).get(f"peak_gbs{suffix}")
    out.update(peak_gflops=pf, peak_gbs=pb,
               peak_threads=1 if one else (peaks or {}).get("peak_threads"))
    if pf and pb and out["gflops"] is not None:
        out["frac_flops"] = out["gflops"] / pf
        out["frac_bw"] = out["gbs"] / pb
        out["bound"] = "compute" if out["ai"] >= pf / pb else "memory"
    return out


@functools.lru_cache(maxsize=None)
def _peak_kernels(lanes: int):
    """The peak kernels (compiled once a process): an FMA loop per precision, over T items (the
    threads share them), each item holding PEAK_FMA_VECTORS SIMD vectors of independent
    accumulators in a local vector, and a streaming copy."""
    import taichi as ti

    # the annotations are set by hand: this module's `from __future__ import annotations`
    # would hand Taichi strings
    def fma(dt, V, W):
        def fma_loop(out, iters, a, c):
            for t in range(out.shape[0]):
                acc = ti.Matrix([[ti.cast(t + v * W + k, dt) * ti.cast(1e-6, dt)
                                  for k in ti.static(range(W))] for v in ti.static(range(V))],
                                dt=dt)
                for _ in range(iters):
                    acc = acc * a + c  # V·W independent FMAs
                s = ti.cast(0.0, dt)
                for v in ti.static(range(V)):
                    for k in ti.static(range(W)):
                        s += acc[v, k]
                out[t] = s

        fma_loop.__annotations__ = {"out": ti.types.ndarray(dtype=dt, ndim=1), "iters": ti.i32,
                                    "a": dt, "c": dt}
        return ti.kernel(fma_loop)

    def copy(src, dst):
        for i in range(src.shape[0]):
            dst[i] = src[i]

    copy.__annotations__ = {"src": ti.types.ndarray(ndim=1), "dst": ti.types.ndarray(ndim=1)}
    copy = ti.kernel(copy)

    V = PEAK_FMA_VECTORS
    return {"f32": (fma(ti.f32, V, lanes), V * lanes),
            "f64": (fma(ti.f64, V, max(1, lanes // 2)), V * max(1, lanes // 2)), "copy": copy}


def fma_reference(T: int, K: int, iters: int, a: float, c: float, dtype) -> "np.ndarray":
    """NumPy reference of the FMA loop: out[t] = Σ_k acc_k (k in order) after ``iters`` steps
    acc ← a·acc + c from acc_k = (t + k)·1e-6."""
    import numpy as np

    acc = ((np.arange(T)[:, None] + np.arange(K)[None, :]) * dtype(1e-6)).astype(dtype)
    a, c = dtype(a), dtype(c)
    for _ in range(iters):
        acc = acc * a + c
    out = np.zeros(T, dtype)
    for k in range(K):
        out = out + acc[:, k]
    return out


def measure_peaks(threads: Optional[int], repeats: int = 5, min_s: float = PEAK_MIN_S,
                  copy_bytes: int = PEAK_COPY_BYTES) -> dict:
    """The machine's peaks, measured now (Taichi initialised by the caller, CPU): GFLOP/s of the
    FMA loop in f32 and f64 over every thread (2 flops an FMA), and GB/s of the streaming copy
    of a ``copy_bytes`` f32 array (bytes read + bytes written): the better of Taichi's copy
    kernel and NumPy's copy over the threads (both recorded, peak_gbs_taichi_copy and
    peak_gbs_numpy_copy); each the best of ``repeats`` samples of >= ``min_s`` (the defaults:
    samples long enough, an array far beyond any cache; smaller only for a quick check). The same
    on one thread (``*_1thread``: the FMA loop over one item, NumPy's copy alone), the peaks of a
    one-run line, which runs the serial compilation (kernels/launch.py)."""
    import numpy as np

    lanes = simd_width()[0] or 8
    ks = _peak_kernels(lanes)
    n_thr = threads or os.cpu_count() or 1
    T = 64 * n_thr  # items: enough to keep every thread busy to the end
    out = {"peak_threads": n_thr, "peak_fma_items": T}

    def fma_rate(fn, K, items, dt):
        buf = np.zeros(items, dt)
        fn(buf, 8, 0.999999, 1e-6)  # compile
        iters = 256
        while True:
            t0 = time.perf_counter()
            fn(buf, iters, 0.999999, 1e-6)
            el = time.perf_counter() - t0
            if el >= min_s / 4 or iters > 1 << 26:
                break
            iters *= 2
        iters = max(iters, int(iters * min_s / max(el, 1e-9)))
        best = 0.0
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(buf, iters, 0.999999, 1e-6)
            best = max(best, 2.0 * K * items * iters / (time.perf_counter() - t0))
        if not np.isfinite(buf).all():
            raise RuntimeError("peak: the FMA loop's result is not finite")
        return best / 1e9

    for prec, dt in (("f32", np.float32), ("f64", np.float64)):
        fn, K = ks[prec]
        out[f"peak_gflops_{prec}"] = fma_rate(fn, K, T, dt)
        out[f"peak_gflops_{prec}_1thread"] = fma_rate(fn, K, 1, dt)  # one item: one thread
        out[f"peak_fma_accumulators_{prec}"] = K
    src = np.arange(copy_bytes // 4, dtype=np.float32)
    dst = np.empty_like(src)
    ks["copy"](src, dst)  # compile, and fault the pages in
    # Taichi's element loop reaches a fraction of memcpy's rate (measured 0.85 against 6.7 GB/s
    # on the 2-core VM): NumPy's copy, one slice a thread (it releases the GIL), is the stream
    # the machine can sustain; the peak is the better of the two
    import concurrent.futures

    edges = np.linspace(0, src.size, n_thr + 1).astype(np.int64)
    slices = [slice(int(edges[k]), int(edges[k + 1])) for k in range(n_thr)]
    with concurrent.futures.ThreadPoolExecutor(n_thr) as pool:
        copies = {"taichi": lambda: ks["copy"](src, dst),
                  "numpy": lambda: list(pool.map(lambda sl: np.copyto(dst[sl], src[sl]),
                                                 slices)),
                  "numpy_1thread": lambda: np.copyto(dst, src)}
        for name, fn in copies.items():
            dst[-1] = -1.0
            best = 0.0
            calls = 0
            t_end = time.perf_counter() + min_s * repeats
            while calls < repeats or (time.perf_counter() < t_end and calls < 50):
                t0 = time.perf_counter()
                fn()
                best = max(best, 2.0 * src.nbytes / (time.perf_counter() - t0))
                calls += 1
            if dst[-1] != src[-1]:
                raise RuntimeError(f"peak: the {name} copy did not copy")
            out[f"peak_gbs_{name}_copy"] = best / 1e9
    out["peak_gbs"] = max(out["peak_gbs_taichi_copy"], out["peak_gbs_numpy_copy"])
    out["peak_gbs_1thread"] = out.pop("peak_gbs_numpy_1thread_copy")
    out["peak_copy_bytes"] = int(src.nbytes)
    return out
