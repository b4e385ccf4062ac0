"""``taichi-evac bench``: kernel microbenchmarks, Taichi against the NumPy reference, side by side.

Every line times one piece of the step on the same inputs twice, in the same process: the batched
Taichi kernel over B runs, and the NumPy reference (:mod:`taichi_evac.reference`) one run at a time,
its per-run time multiplied by B. Both are timed after a warm-up, as the median and the
interquartile range (IQR) of at least 5 repeats; the Taichi kernels' JIT compile time (or
offline-cache load) is the first call minus the median, reported separately.

Pieces ("kernel"): ``pair_forces`` (-(1/N) Σ_k ∇U, all pairs), ``kde_velocity`` (ρ by eq:KDE and the
kernel velocity field u [S-15], computed in one pass), ``conv_gradU`` (∇U∗ρ [S-17]; the Taichi side
is the FFT convolution, ``conv_gradU_direct`` the direct sum it replaced), ``direction_controller``
(the paper's controller, SPEC §8, ∇U∗ρ included), ``robot_controller`` (eq:position controller) and
``step`` (one whole iteration of the paper scenario, setup "none").

Precision is process-wide in Taichi, so each precision runs in its own spawned process.
``--json FILE`` writes a list: one ``record: "machine"`` entry (CPU, cores, threads, versions, load
average), then one ``record: "timing"`` entry per line with kernel, impl (taichi | numpy), N, n, B,
precision, median_s, iqr_s (seconds per call for the whole batch), per_run_s and, for the Taichi
side, compile_s (null after the first size of a process).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from typing import List, Optional, Sequence

FULL = dict(humans=(50, 250, 1000, 5000), runs=(1, 128), repeats=5, numpy_runs=3)
QUICK = dict(humans=(50, 250), runs=(1, 128), repeats=5, numpy_runs=1)
ROBOTS = 16
KERNELS = ("pair_forces", "kde_velocity", "conv_gradU", "conv_gradU_direct",
           "direction_controller", "robot_controller", "step")
# NumPy's all-pairs temporaries are (N, N, 2) arrays: above this N they take gigabytes
NUMPY_MAX_PAIRS_N = 2000
MIN_REPEAT_S = 2e-3  # a repeat runs the call enough times to last this long (at most 200 calls)


# ----------------------------------------------------------------------------- command line
def add_commands(subparsers) -> None:
    """Register ``bench`` on the main CLI's subparsers (taichi_evac.cli calls this)."""
    p = subparsers.add_parser(
        "bench", help="time every kernel against the NumPy reference",
        description="Time each kernel (pair forces, KDE and velocity field, ∇U∗ρ, direction and "
                    "robot controllers, the whole step) in Taichi and in the NumPy reference on the "
                    "same inputs; print a table, optionally write JSON records.")
    p.add_argument("--quick", action="store_true",
                   help=f"N in {QUICK['humans']}, B in {QUICK['runs']} (under a minute)")
    p.add_argument("--json", metavar="FILE", default=None, help="write the records to FILE")
    p.add_argument("--arch", choices=("cpu", "cuda"), default="cpu",
                   help="where the Taichi side runs (default cpu)")
    p.add_argument("--threads", type=int, default=None, metavar="K",
                   help="CPU threads for Taichi (default: all cores)")
    p.add_argument("--humans", type=int, nargs="+", default=None, metavar="N",
                   help="override the sizes N")
    p.add_argument("--runs", type=int, nargs="+", default=None, metavar="B",
                   help="override the batch sizes B")
    p.add_argument("--precision", nargs="+", choices=("f32", "f64"), default=None,
                   help="precisions (default: f32 f64)")
    p.add_argument("--kernels", nargs="+", choices=KERNELS, default=None, metavar="K",
                   help=f"only these pieces (of: {', '.join(KERNELS)})")
    p.add_argument("--repeats", type=int, default=None, metavar="R",
                   help="timed repeats per line (default 5)")
    p.add_argument("--no-numpy", action="store_true", help="skip the NumPy reference")
    p.add_argument("--cold-compile", action="store_true",
                   help="compile into an empty offline cache, so compile_s is the JIT compile "
                        "time (default: Taichi's offline cache, which may only load)")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    plan = dict(QUICK if args.quick else FULL)
    if args.humans:
        plan["humans"] = tuple(args.humans)
    if args.runs:
        plan["runs"] = tuple(args.runs)
    if args.repeats is not None:
        plan["repeats"] = args.repeats
    for key, lo in (("humans", 2), ("runs", 1)):
        bad = [v for v in plan[key] if v < lo]
        if bad:
            raise ValueError(f"--{key}: must be integers >= {lo}, got {bad[0]}")
    if plan["repeats"] < 1:
        raise ValueError(f"--repeats: must be >= 1, got {plan['repeats']}")
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads: must be a positive integer, got {args.threads}")
    kernels = tuple(args.kernels) if args.kernels else tuple(
        k for k in KERNELS if not (args.quick and k == "conv_gradU_direct"))
    precisions = tuple(args.precision) if args.precision else ("f32", "f64")
    if args.arch == "cuda":  # one line here rather than Taichi's fallback warnings later
        import ctypes

        for lib in ("libcuda.so.1", "libcuda.so"):
            try:
                ctypes.CDLL(lib)
                break
            except OSError:
                continue
        else:
            raise RuntimeError("--arch cuda: no CUDA driver (libcuda) on this machine")
    if args.json:  # fail before minutes of timing, not after
        d = os.path.dirname(os.path.abspath(args.json))
        if not os.path.isdir(d):
            raise OSError(f"--json: directory {d} does not exist")
    records: List[dict] = [machine_record(args.arch, args.threads)]
    for prec in precisions:
        cfg = dict(plan, precision=prec, arch=args.arch, threads=args.threads, kernels=kernels,
                   numpy=not args.no_numpy, quick=args.quick, cold=args.cold_compile)
        recs = _in_spawned_process(cfg)
        records.extend(recs)
        print_table([r for r in recs if r["record"] == "timing"], prec)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(records, f, indent=1)
        print(f"wrote {len(records)} records to {args.json}")
    return 0


def _in_spawned_process(cfg: dict) -> List[dict]:
    """measure(cfg) in a fresh process (Taichi's precision is per process)."""
    import concurrent.futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        try:
            return ex.submit(measure, cfg).result()
        except concurrent.futures.process.BrokenProcessPool as e:
            raise RuntimeError(f"the {cfg['precision']} benchmark process died ({e})") from None
        except Exception as e:  # noqa: BLE001 - one line for the CLI
            msg = str(e).strip().splitlines()
            raise RuntimeError(f"{cfg['precision']}: {msg[-1] if msg else type(e).__name__}") from None


# ----------------------------------------------------------------------------- records
def machine_record(arch: str, threads: Optional[int]) -> dict:
    import numpy
    import scipy

    from . import __version__

    from .runtime import cpu_model

    cpu = cpu_model()
    try:
        from importlib.metadata import version

        ti_version = version("taichi")
    except Exception:  # noqa: BLE001
        ti_version = None
    return {
        "record": "machine", "cpu": cpu, "cores": os.cpu_count(),
        "threads": threads or os.cpu_count(), "arch": arch, "platform": platform.platform(),
        "python": platform.python_version(), "numpy": numpy.__version__,
        "scipy": scipy.__version__, "taichi": ti_version, "taichi_evac": __version__,
        "loadavg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _stats(samples: Sequence[float]) -> tuple:
    import numpy as np

    a = np.asarray(samples, float)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return float(med), float(q3 - q1)


def _time(fn, repeats: int, sync=None, calls: Optional[int] = None) -> dict:
    """Time fn() after one warm-up call: `repeats` samples of `calls` calls each (chosen so that a
    sample lasts >= MIN_REPEAT_S). Returns median_s, iqr_s per call, and first_s (the first call)."""
    def run():
        fn()
        if sync is not None:
            sync()

    t0 = time.perf_counter()
    run()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    run()  # warm-up
    one = time.perf_counter() - t0
    if calls is None:
        calls = int(min(200, max(1, MIN_REPEAT_S // max(one, 1e-9))))
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            run()
        samples.append((time.perf_counter() - t0) / calls)
    med, iqr = _stats(samples)
    return dict(median_s=med, iqr_s=iqr, first_s=first, calls_per_repeat=calls, repeats=repeats)


# ----------------------------------------------------------------------------- measurement
def measure(cfg: dict) -> List[dict]:
    """All lines of one precision (runs in the spawned process)."""
    import numpy as np

    from . import reference as ref
    from . import runtime
    from .kernels import fft as kfft
    from .kernels import fields as kf
    from .kernels import humans as kh
    from .kernels import robots as kr
    from .params import Scenario
    from .simulation import Simulator

    prec, arch, threads = cfg["precision"], cfg["arch"], cfg["threads"]
    if cfg.get("cold"):
        import tempfile

        os.environ["TAICHI_EVAC_CACHE"] = tempfile.mkdtemp(prefix="taichi-evac-bench-cache-")
    runtime.ensure(arch, prec, threads)
    sync = None
    if arch != "cpu":
        import taichi as ti
        from taichi.lang import impl

        if impl.current_cfg().arch != getattr(ti, arch):
            raise RuntimeError(f"--arch {arch}: no {arch} device here (Taichi fell back to the CPU)")
        sync = ti.sync
    n_threads = (threads or os.cpu_count()) if arch == "cpu" else None
    compiled = set()
    out: List[dict] = []
    cache = "empty" if cfg.get("cold") else "default"
    first_step = {}  # the first step of the process compiles every kernel of the step

    def rec(kernel, impl_, N, B, t, **extra):
        r = {"record": "timing", "kernel": kernel, "impl": impl_, "N": N, "n": ROBOTS, "B": B,
             "precision": prec, "arch": arch if impl_ == "taichi" else "cpu",
             "threads": n_threads if impl_ == "taichi" else 1,
             "median_s": t["median_s"], "iqr_s": t["iqr_s"], "per_run_s": t["median_s"] / B,
             "repeats": t["repeats"], "calls_per_repeat": t["calls_per_repeat"]}
        if impl_ == "taichi":
            first_time = kernel not in compiled
            compiled.add(kernel)
            c = None
            if first_time and kernel == "step":
                c = max(0.0, first_step["s"] - t["median_s"])
            elif first_time and kernel in ("pair_forces", "conv_gradU_direct"):
                c = max(0.0, t["first_s"] - t["median_s"])  # kernels of their own
            r["compile_s"] = c  # None: after the first size, or compiled within the first step
            r["compile_cache"] = cache
        r.update(extra)
        out.append(r)
        return r

    for N in cfg["humans"]:
        for B in cfg["runs"]:
            s = Scenario(humans=N, robots=ROBOTS, setup="none", controller="paper",
                         precision=prec, arch=arch, T=200.0)
            sim = Simulator(s, runs=B, seed=0, threads=threads)
            t0 = time.perf_counter()
            sim.step(1)
            first_step.setdefault("s", time.perf_counter() - t0)
            sim.step(1)  # a state that has moved: ∂t terms, ŵ, velocities non-zero
            ws, hp, G = sim.ws, s.human, s.grid
            host = {k: ws.get(k) for k in ("human_pos", "human_vel", "robot_pos", "robot_vel",
                                           "robot_theta", "w_hat", "obs_center0", "obs_dir")}
            dt = host["human_pos"].dtype
            nb = max(1, min(B, cfg["numpy_runs"]))  # NumPy runs timed per repeat, times B / nb
            pair_out = ws.alloc("bench_pair", (B, N, 2))
            conv_out = ws.alloc("bench_conv", (B, G, G, 2))

            def numpy_line(kernel, fn_b):
                """fn_b(b) = one run's reference call; per-run median times B."""
                t = _time(lambda: [fn_b(b) for b in range(nb)], cfg["repeats"], calls=1)
                t = dict(t, median_s=t["median_s"] * B / nb, iqr_s=t["iqr_s"] * B / nb)
                return rec(kernel, "numpy", N, B, t, numpy_runs_timed=nb)

            def pair(taichi_rec):
                taichi_rec["pairs_per_s"] = B * N * N / taichi_rec["median_s"]
                if n_threads:
                    taichi_rec["pairs_per_s_per_core"] = taichi_rec["pairs_per_s"] / min(
                        n_threads, os.cpu_count() or n_threads)

            ks = cfg["kernels"]
            np_ok = cfg["numpy"]
            if "pair_forces" in ks:
                r = rec("pair_forces", "taichi", N, B, _time(lambda: kh.pair_accel(s, ws, pair_out),
                                                               cfg["repeats"], sync))
                pair(r)
                if np_ok and N <= NUMPY_MAX_PAIRS_N:
                    numpy_line("pair_forces", lambda b: ref.pair_accel(host["human_pos"][b], hp))
            if "kde_velocity" in ks:
                rec("kde_velocity", "taichi", N, B, _time(lambda: kf.estimate(s, ws),
                                                          cfg["repeats"], sync))
                est = s.estimator
                if np_ok:
                    numpy_line("kde_velocity", lambda b: ref.kde(
                        host["human_pos"][b], host["human_vel"][b], G, est.bandwidth,
                        est.velocity_eps))
            kf.estimate(s, ws)
            rho, u = ws.get("rho"), ws.get("u")
            if "conv_gradU" in ks:
                rec("conv_gradU", "taichi", N, B, _time(
                    lambda: kfft.conv_gradU_fft(ws.rho, ws.conv_khat, ws.conv_tw, ws.conv_work,
                                                conv_out), cfg["repeats"], sync), method="fft")
                if np_ok:
                    numpy_line("conv_gradU", lambda b: ref.conv_gradU(rho[b], hp, G))
            if "conv_gradU_direct" in ks:
                rec("conv_gradU_direct", "taichi", N, B, _time(
                    lambda: kf.conv_gradU_kernel(ws.rho, ws.gradU_tab, conv_out), cfg["repeats"],
                    sync), method="direct sum")
            if "direction_controller" in ks:
                ud_prev, Fd_prev = ws.get("ud"), ws.get("Fd")
                rec("direction_controller", "taichi", N, B, _time(
                    lambda: sim.controller.update(sim, False), cfg["repeats"], sync))
                rs = ws.rho_star_np.astype(dt)
                if np_ok:
                    numpy_line("direction_controller", lambda b: ref.paper_direction(
                        rho[b], u[b], rs, host["robot_pos"][b], host["robot_theta"][b],
                        host["robot_vel"][b], host["w_hat"][b], ud_prev[b], Fd_prev[b], s))
            if "robot_controller" in ks:
                rec("robot_controller", "taichi", N, B, _time(lambda: kr.robot_accel(s, ws),
                                                              cfg["repeats"], sync))
                none = np.zeros((0, 2), dt)
                if np_ok:
                    numpy_line("robot_controller", lambda b: ref.robot_accel(
                        host["robot_pos"][b], host["robot_vel"][b], none, s.robot,
                        s.obstacle.side))
            if "step" in ks:
                r = rec("step", "taichi", N, B, _time(lambda: sim.step(1), cfg["repeats"], sync))
                r["per_run_iteration_s"] = r["median_s"] / B
                if np_ok and N <= NUMPY_MAX_PAIRS_N:
                    it = sim.iteration
                    sts = [{k: host[k][b] for k in ref.STATE_KEYS} for b in range(nb)]
                    numpy_line("step", lambda b: ref.step(sts[b], it, s, {}))
            del sim, ws
    return out


# ----------------------------------------------------------------------------- table
def print_table(recs: List[dict], precision: str) -> None:
    """One line per (kernel, N, B): Taichi and NumPy medians ± IQR, per run, speedup."""
    by = {}
    for r in recs:
        by.setdefault((r["kernel"], r["N"], r["B"]), {})[r["impl"]] = r
    head = (f"{'kernel':22s} {'N':>5s} {'B':>4s}  {'taichi ms':>10s} {'± IQR':>8s} "
            f"{'µs/run':>9s}  {'numpy ms':>10s} {'µs/run':>9s} {'speedup':>8s} {'compile s':>9s}")
    print(f"\n{precision}  (median ± IQR per call for the whole batch; numpy = one run at a time × B)")
    print(head)
    print("-" * len(head))
    for (k, N, B), d in by.items():
        t, n = d.get("taichi"), d.get("numpy")
        line = f"{k:22s} {N:5d} {B:4d}  "
        if t:
            line += f"{t['median_s'] * 1e3:10.3f} {t['iqr_s'] * 1e3:8.3f} {t['per_run_s'] * 1e6:9.2f}  "
        else:
            line += " " * 31
        if n:
            line += f"{n['median_s'] * 1e3:10.3f} {n['per_run_s'] * 1e6:9.2f} "
            line += f"{n['median_s'] / t['median_s']:7.1f}x" if t else " " * 8
        else:
            line += f"{'-':>10s} {'-':>9s} {'-':>8s}"
        c = t.get("compile_s") if t else None
        line += f" {c:9.2f}" if c is not None else f" {'':>9s}"
        extra = ""
        if t and "pairs_per_s" in t:
            extra = f"  {t['pairs_per_s'] / 1e6:.0f} M pairs/s"
            if "pairs_per_s_per_core" in t:
                extra += f" ({t['pairs_per_s_per_core'] / 1e6:.0f} M/s per core)"
        print(line + extra)
    sys.stdout.flush()


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m taichi_evac.bench``: the same as ``taichi-evac bench``."""
    from .cli import main as cli_main

    return cli_main(["bench", *(argv if argv is not None else sys.argv[1:])])


if __name__ == "__main__":
    sys.exit(main())
