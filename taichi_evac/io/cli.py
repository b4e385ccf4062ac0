"""``taichi-evac run`` options for trajectories and animations of one run of the batch.

``add_run_options(parser)`` adds ``--trajectory FILE.sqlite``, ``--trajectory-run K``, ``--every K``,
``--animate FILE.gif|FILE.mp4`` and ``--fps`` and sets ``io_hook``. The hook's :meth:`validate`
rejects bad values with one line before any kernel runs; :meth:`run` steps the simulator to T
itself, writing the frames, and returns its :class:`~taichi_evac.simulation.SimResult`.

Only the standard library is imported here: the run command imports this module at start-up.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

TRAJECTORY_SUFFIXES = (".sqlite", ".db")


def add_run_options(parser) -> None:
    g = parser.add_argument_group("trajectories and animation of one run of the batch")
    g.add_argument("--trajectory", metavar="FILE.sqlite", default=None,
                   help="write the run's trajectories in JuPedSim's SQLite format (PedPy reads it), "
                        "in the plan's units, with the plan's walkable area as WKT")
    g.add_argument("--trajectory-run", metavar="K", type=int, default=None,
                   help="which run of the batch to write and animate, 0 <= K < --runs (default 0)")
    g.add_argument("--every", metavar="K", type=int, default=None,
                   help="record every K-th iteration (default 1); frame rate 1/(dt*K)")
    g.add_argument("--animate", metavar="FILE.gif|FILE.mp4", default=None,
                   help="render the run: Pillow for .gif, ffmpeg for .mp4")
    g.add_argument("--fps", type=float, default=None,
                   help="animation playback frames per second (default: real time, 1/(dt*K))")
    parser.set_defaults(io_hook=RunOutputs())


def _check_writable(option: str, path: str, suffixes) -> None:
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise ValueError(f"{option}: expected a {' or '.join(suffixes)} file, got {path!r}")
    if p.is_dir():
        raise ValueError(f"{option}: {path!r} is a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{option}: cannot write {path!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ValueError(f"{option}: cannot write {path!r}: permission denied")


class RunOutputs:
    """The io hook of ``taichi-evac run``: validate the options, then run while recording."""

    def validate(self, args, scenario) -> None:
        traj, anim = getattr(args, "trajectory", None), getattr(args, "animate", None)
        runs = int(getattr(args, "runs", 1))
        if traj is None and anim is None:
            for opt, value in (("--trajectory-run", args.trajectory_run), ("--every", args.every),
                               ("--fps", args.fps)):
                if value is not None:
                    raise ValueError(f"{opt}: has no effect without --trajectory or --animate")
            return
        if args.trajectory_run is not None and not 0 <= args.trajectory_run < runs:
            raise ValueError(f"--trajectory-run: run index {args.trajectory_run} is out of range "
                             f"for --runs {runs} (allowed 0..{runs - 1})")
        if args.every is not None and args.every < 1:
            raise ValueError(f"--every: must be a positive integer (>= 1), got {args.every}")
        if args.every is not None and args.every > scenario.steps:
            raise ValueError(f"--every: {args.every} is more than the run's {scenario.steps} "
                             f"iterations (T/dt); at most {scenario.steps}")
        if args.fps is not None:
            if anim is None:
                raise ValueError("--fps: has no effect without --animate")
            if not (math.isfinite(args.fps) and args.fps > 0):
                raise ValueError(f"--fps: must be a positive number, got {args.fps}")
        if traj is not None:
            _check_writable("--trajectory", traj, TRAJECTORY_SUFFIXES)
        if anim is not None:
            _check_writable("--animate", anim, (".gif", ".mp4"))
            try:
                from .animate import check_animation_path
            except ImportError as e:  # matplotlib is a dependency; say so if it is broken
                raise ValueError(f"--animate: needs matplotlib ({e})") from None
            try:
                check_animation_path(anim)
            except ValueError as e:
                raise ValueError(f"--animate: {e}") from None

    def run(self, args, sim):
        traj, anim = getattr(args, "trajectory", None), getattr(args, "animate", None)
        if traj is None and anim is None:
            return sim.run()
        from .trajectory import SqliteTrajectoryWriter, run_with_writers

        k = args.trajectory_run or 0
        every = args.every or 1
        writers = []
        if traj is not None:
            writers.append(SqliteTrajectoryWriter(output_file=traj, run=k, every_nth_frame=every))
        recorder = None
        if anim is not None:
            from .animate import FrameRecorder

            recorder = FrameRecorder(run=k, every_nth_frame=every)
            writers.append(recorder)
        res = run_with_writers(sim, writers)
        frames = sim.scenario.steps // every + 1
        k = int(sim.run_indices[k])  # the run's index among all runs, whatever batch it ran in
        if traj is not None:
            units = ", lengths in the plan's units" if sim.scenario.geometry.is_plan else ""
            sys.stderr.write(f"taichi-evac run: wrote {traj} ({frames} frames of run {k}, "
                             f"fps {1 / (sim.scenario.dt * every):g}{units})\n")
        if recorder is not None:
            from .animate import save_animation

            save_animation(recorder.frames, recorder.scene(), anim, fps=args.fps)
            sys.stderr.write(f"taichi-evac run: wrote {anim} ({len(recorder.frames)} frames "
                             f"of run {k})\n")
        return res
