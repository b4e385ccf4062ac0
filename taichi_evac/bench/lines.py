"""The kernel lines and their scenarios: every line times one piece of the step on the same
inputs twice, in the same process: the batched Taichi kernel over B runs, and the NumPy
reference (:mod:`taichi_evac.reference`) one run at a time, its per-run time multiplied by B.
Both are timed by :mod:`.timing`; the Taichi kernels' JIT compile time (or offline-cache load)
is reported separately.

Pieces ("kernel"): ``pair_forces`` (-(1/N) Σ_k ∇U, all pairs; its ``pairs_per_s`` counts the
B N² force terms j ← k served, of which the third law computes half), ``kde_velocity`` (ρ by
eq:KDE and the kernel velocity field u [S-15], computed in one pass), ``conv_gradU`` (∇U∗ρ
[S-17]; the Taichi side is the FFT convolution, ``conv_gradU_direct`` the direct sum it
replaced), ``direction_controller`` (the paper's controller, SPEC §8, ∇U∗ρ included),
``robot_controller`` (eq:position controller) and ``step`` (one whole iteration of the paper
scenario, setup "none").

Precision is process-wide in Taichi, so each precision runs in its own spawned process
(:func:`_in_spawned_process` runs :func:`measure` there), which also measures the machine's peaks
(:mod:`.roofline`) and, with ``--peer``, taichi-evac's lines beside the peer's (:mod:`.peer`).
"""
from __future__ import annotations

import dataclasses
import os
import time
from typing import List

from .peer import measure_cosim, measure_walk
from .roofline import measure_peaks, roofline_dims, roofline_fields
from .timing import ROBOTS, _time


KERNELS = ("pair_forces", "kde_velocity", "conv_gradU", "conv_gradU_direct",
           "direction_controller", "robot_controller", "step")
# NumPy's all-pairs temporaries are (N, N, 2) arrays: above this N they take gigabytes
NUMPY_MAX_PAIRS_N = 2000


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


def measure(cfg: dict) -> List[dict]:
    """All lines of one precision (runs in the spawned process)."""
    import numpy as np

    from .. import reference as ref
    from .. import runtime
    from ..kernels import fft as kfft
    from ..kernels import fields as kf
    from ..kernels import humans as kh
    from ..kernels import robots as kr
    from ..params import Scenario
    from ..controllers.paper import cells
    from ..simulation import Simulator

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
    peaks = cfg.get("peaks")
    if cfg.get("measure_peaks") and arch == "cpu":  # before the timings, on the same threads
        peaks = measure_peaks(threads)
        out.append(dict(record="peaks", **peaks))
    dims = {}  # roofline_dims of the current (N, B)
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
            if extra.get("controller", "paper") == "paper" and dims:
                serial = B == 1 and arch == "cpu" and runtime.SERIAL_SMALL
                r.update(roofline_fields(kernel, dims, t["median_s"], peaks, serial))
        r.update(extra)
        out.append(r)
        return r

    for N in cfg["humans"]:
        for B in cfg["runs"]:
            s = Scenario(humans=N, robots=ROBOTS, setup="none", controller="paper",
                         precision=prec, arch=arch, T=200.0)
            sim = Simulator(s, runs=B, seed=0, threads=threads)
            dims = roofline_dims(s, B)
            t0 = time.perf_counter()
            sim.step(1)
            first_step.setdefault("s", time.perf_counter() - t0)
            sim.step(1)  # a state that has moved: ∂t terms, ŵ, velocities non-zero
            ws, hp, G = sim.ws, s.human, s.grid
            host = {k: ws.download(getattr(ws.state, k)) for k in (
                "human_pos", "human_vel", "robot_pos", "robot_vel", "robot_theta", "w_hat")}
            host.update({k: ws.download(getattr(ws.model, k)) for k in (
                "obs_center0", "obs_motion", "obs_edges")})
            dt = host["human_pos"].dtype
            nb = max(1, min(B, cfg["numpy_runs"]))  # NumPy runs timed per repeat, times B / nb
            pair_out = ws.new((B, N, 2))
            conv_out = ws.new((B * 2 * G * G,))  # planar flat rows (fft.conv_gradU_fft)
            direct_out = ws.new((B, G, G, 2))
            bt, m, st, ctl, wo, sc = (ws.info, ws.model, ws.state, ws.control, ws.outputs,
                                      ws.scratch)

            def numpy_line(kernel, fn_b, **extra):
                """fn_b(b) = one run's reference call; per-run median times B."""
                t = _time(lambda: [fn_b(b) for b in range(nb)], cfg["repeats"], calls=1)
                t = dict(t, median_s=t["median_s"] * B / nb, iqr_s=t["iqr_s"] * B / nb)
                return rec(kernel, "numpy", N, B, t, numpy_runs_timed=nb, **extra)

            def pair(taichi_rec):
                taichi_rec["pairs_per_s"] = B * N * N / taichi_rec["median_s"]
                if n_threads:
                    taichi_rec["pairs_per_s_per_core"] = taichi_rec["pairs_per_s"] / min(
                        n_threads, os.cpu_count() or n_threads)

            ks = cfg["kernels"]
            np_ok = cfg["numpy"]
            if "pair_forces" in ks:
                r = rec("pair_forces", "taichi", N, B, _time(lambda: kh.pair_accel(bt, m, st, sc, pair_out),
                                                               cfg["repeats"], sync))
                pair(r)
                if np_ok and N <= NUMPY_MAX_PAIRS_N:
                    numpy_line("pair_forces", lambda b: ref.pair_accel(host["human_pos"][b], hp))
            if "kde_velocity" in ks:
                rec("kde_velocity", "taichi", N, B, _time(lambda: kf.estimate(bt, m, st, sc, wo),
                                                          cfg["repeats"], sync))
                est = s.estimator
                if np_ok:
                    numpy_line("kde_velocity", lambda b: ref.kde(
                        host["human_pos"][b], host["human_vel"][b], G, est.bandwidth,
                        est.velocity_eps))
            kf.estimate(bt, m, st, sc, wo)
            rho, u = ws.download(ws.outputs.rho), ws.download(ws.outputs.u)
            if "conv_gradU" in ks:
                rec("conv_gradU", "taichi", N, B, _time(
                    lambda: kfft.conv_gradU_fft(ws.outputs.rho, ws.paper.conv_khat, ws.paper.conv_tw, ws.paper.conv_work,
                                                conv_out, ws.paper.conv_kidx), cfg["repeats"], sync), method="fft")
                if np_ok:
                    numpy_line("conv_gradU", lambda b: ref.conv_gradU(rho[b], hp, G))
            if "conv_gradU_direct" in ks:
                rec("conv_gradU_direct", "taichi", N, B, _time(
                    lambda: kf.conv_gradU_kernel(ws.outputs.rho, ws.model.gradU_tab, direct_out), cfg["repeats"],
                    sync), method="direct sum")
            if "direction_controller" in ks:
                ud_prev, Fd_prev = (cells(ws.download(ws.paper.ud), G),
                                    cells(ws.download(ws.paper.Fd), G))
                rec("direction_controller", "taichi", N, B, _time(
                    lambda: sim.controller.update(sim, False), cfg["repeats"], sync))
                rs = ws.rho_star_host.astype(dt)  # (B, G, G)
                if np_ok:
                    numpy_line("direction_controller", lambda b: ref.paper_direction(
                        rho[b], u[b], rs[b], host["robot_pos"][b], host["robot_theta"][b],
                        host["robot_vel"][b], host["w_hat"][b], ud_prev[b], Fd_prev[b], s))
            if "robot_controller" in ks:
                rec("robot_controller", "taichi", N, B, _time(lambda: kr.robot_accel(bt, m, st, ctl, wo),
                                                              cfg["repeats"], sync))
                if np_ok:
                    numpy_line("robot_controller", lambda b: ref.robot_accel(
                        host["robot_pos"][b], host["robot_vel"][b],
                        ref.obstacles_at({k: host[k][b] for k in ("obs_center0", "obs_motion",
                                                                  "obs_edges")}, 0.0, s), s.robot))
            for ctrl in cfg.get("controllers", ("paper",)) if "step" in ks else ():
                cs = dataclasses.replace(s, controller=ctrl)
                csim = sim if ctrl == "paper" else Simulator(cs, runs=B, seed=0, threads=threads)
                if csim is not sim:
                    csim.step(2)
                r = rec("step", "taichi", N, B, _time(lambda: csim.step(1), cfg["repeats"], sync),
                        controller=ctrl)
                r["per_run_iteration_s"] = r["median_s"] / B
                if np_ok and N <= NUMPY_MAX_PAIRS_N:
                    it = csim.iteration
                    sts = [{k: host[k][b] for k in ref.STATE_KEYS} for b in range(nb)]
                    numpy_line("step", lambda b: ref.step(sts[b], it, cs, {}), controller=ctrl)
                del csim
            del sim, ws
    # --peer: the whole step of one run (B = 1) with the static squares, beside the peer's step
    dims = {}  # step_static: the static squares' G2 is not counted
    for N in cfg.get("peer_humans", ()):
        s = Scenario(humans=N, robots=ROBOTS, setup="static", precision=prec, arch=arch)
        # long enough for the warm-up and every timed call (at most 200 per repeat)
        s = dataclasses.replace(s, T=s.dt * (cfg["repeats"] * 200 + 10))
        sim = Simulator(s, runs=1, seed=0, threads=threads)
        r = rec("step_static", "taichi", N, 1, _time(lambda: sim.step(1), cfg["repeats"], sync),
                setup="static", dt=s.dt)
        r["per_run_iteration_s"] = r["median_s"]
        del sim
    # --peer jupedsim: the co-simulation (human.engine = "jupedsim"), its coupling's own cost
    for N in cfg.get("cosim_humans", ()):
        out.append(measure_cosim(N, cfg["repeats"], prec, threads))
    # --peer jupedsim: the walking models (human.model = cfsm | sfm), per human step
    for w in cfg.get("walk", ()):
        out.append(measure_walk(w["model"], w["N"], w["room_side_m"], w["B"], cfg["repeats"],
                                prec, threads, arch=arch))
    return out
