"""Trajectories of one run in JuPedSim's SQLite format, which PedPy reads.

Output is an interface, as in JuPedSim (``jupedsim/serialization.py``): a :class:`TrajectoryWriter`
has ``begin_writing(sim)``, ``write_iteration_state(sim)``, ``every_nth_frame()`` and ``close()``;
:func:`run_with_writers` steps a :class:`~taichi_evac.simulation.Simulator` to T and only calls them.

The file :class:`SqliteTrajectoryWriter` writes holds the tables of JuPedSim's
``SqliteTrajectoryWriter`` at database version 2, the newest version whose geometry PedPy 1.x
(``load_walkable_area_from_jupedsim_sqlite``, checked with PedPy 1.5.1) accepts::

    trajectory_data(frame INTEGER, id INTEGER, pos_x REAL, pos_y REAL, ori_x REAL, ori_y REAL)
    metadata(key TEXT UNIQUE PRIMARY KEY, value TEXT)   version = 2, fps, xmin, xmax, ymin, ymax
    geometry(hash INTEGER UNIQUE, wkt TEXT)             walkable area: the plan less the moving
                                                        obstacles
    frame_data(frame INTEGER, geometry_hash INTEGER)    the geometry of each frame

and, not in JuPedSim's format (readers that do not know them ignore them)::

    robot_data(frame INTEGER, id INTEGER, pos_x REAL, pos_y REAL, theta REAL)   θ_i in [0, 2π)
    obstacle_data(frame INTEGER, id INTEGER, center_x REAL, center_y REAL, angle REAL)
    obstacle_shape(id INTEGER UNIQUE PRIMARY KEY, wkt TEXT)
    metadata: dt, every_nth_frame, length_unit, time_unit, time_of_frame, seed, run_index,
              humans, robots, setup, controller, n_obstacles, scenario (JSON),
              generator, walkable_wkt, model_unit, origin_x, origin_y

The moving obstacles (ids 0..n_obstacles-1: the plan's ``geometry.moving``, then the setup's
squares) are polygons with a pose: ``obstacle_shape`` holds each one's polygon in its own frame,
about its reference point at angle 0 (WKT, counter-clockwise; a square of side s is
``POLYGON ((-s/2 -s/2, ...))``), ``obstacle_data`` its pose at each frame, where that point is
(the simulator's ``obs_center``) and its angle θ in rad (``obs_angle``; 0 for those that do not
turn). Obstacle l at frame f is :func:`taichi_evac.geometry.placed` (shape, (center_x, center_y),
angle): the shape turned by the angle about the point, then moved there (:func:`read_obstacles`;
a file written before the angle column reads as angle 0).

Frame f holds the state at iteration f·K (K = ``every_nth_frame``), i.e. at t = f·K·dt, so
fps = 1 / (dt·K). Human ids are their index j in ``human_pos[:, j]`` and robot ids their index i
in ``robot_pos[:, i]`` (both from 0). ori = v_j/‖v_j‖ (the last direction while v_j = 0; (1, 0)
before the first move). With moving obstacles each frame has its own geometry, as JuPedSim writes
for a changing geometry; PedPy's walkable-area loader returns the union of them.

Lengths are in the plan's own units (:meth:`taichi_evac.geometry.Layout.to_plan`): the units of
``geometry.walkable``'s WKT (metres, say; PedPy reads metres). Without a plan the plan is the paper's
unit square and lengths are fractions of its side, as the simulator holds them. Positions, the
obstacles' reference points and shapes, the bounds and every WKT are in these units;
``walkable_wkt`` is the plan's walkable area (static plan obstacles removed, the moving ones not),
``model_unit`` the plan length of one model unit and ``origin_x``, ``origin_y`` the plan point of
the model's (0, 0). The geometry table's WKT of a frame is ``walkable_wkt`` less that frame's
moving obstacles (holes where they lie inside, else cut out), so ``pedpy.WalkableArea(wkt)`` holds
every position of the frame. Times are the paper's seconds.
"""
from __future__ import annotations

import abc
import hashlib
import json
import math
import os
import sqlite3
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

DATABASE_VERSION = 2  # JuPedSim's v2 schema: what PedPy 1.x loads, geometry included


class TrajectoryWriter(abc.ABC):
    """What a simulation calls to record itself (JuPedSim's interface, batched runs aside).

    The driver (:func:`run_with_writers`) calls :meth:`begin_writing` once, then
    :meth:`write_iteration_state` at every iteration that is a multiple of
    :meth:`every_nth_frame` (0 included), then :meth:`close`; :meth:`abort` instead of
    :meth:`close` when the run failed.
    """

    @abc.abstractmethod
    def begin_writing(self, sim) -> None:
        """Called once before the first frame (metadata, geometry, tables)."""

    @abc.abstractmethod
    def write_iteration_state(self, sim) -> None:
        """Record the state at ``sim.iteration`` (a no-op when it is not a multiple of
        :meth:`every_nth_frame`)."""

    @abc.abstractmethod
    def every_nth_frame(self) -> int:
        """Iterations between two frames (1 = every iteration)."""

    def close(self) -> None:
        """Flush and release (called after the last frame)."""

    def abort(self) -> None:
        """Release after a failed run; by default the same as :meth:`close`."""
        self.close()


def run_with_writers(sim, writers: Sequence[TrajectoryWriter], seconds_from: Optional[float] = None):
    """Step `sim` to T, calling each writer at the iterations it records; returns
    ``sim.result(seconds)``.

    The simulator is stepped in chunks up to the next iteration some writer records, so writers
    with large ``every_nth_frame`` cost few Python round trips. Recording does not change the run:
    the estimates a snapshot needs are the ones the next step computes anyway.
    """
    import time

    t0 = time.perf_counter() if seconds_from is None else seconds_from
    steps = sim.scenario.steps
    everys = [int(w.every_nth_frame()) for w in writers]
    started = []
    try:
        for w in writers:
            w.begin_writing(sim)
            started.append(w)
        while True:
            for w in writers:
                w.write_iteration_state(sim)
            it = sim.iteration
            if it >= steps:
                break
            nxt = min([(it // e + 1) * e for e in everys] + [steps])
            sim.step(nxt - it)
    except BaseException:
        for w in started:
            try:
                w.abort()
            except Exception:  # the first error is the one to report
                pass
        raise
    for w in writers:
        w.close()
    return sim.result(time.perf_counter() - t0)


# -- geometry -------------------------------------------------------------------------------------
def obstacle_polygons(centers: np.ndarray, shapes, angles=None) -> list:
    """The moving obstacles' polygons [(K_l, 2)]: shape l at pose l, ``geometry.placed(shapes[l],
    centers[l], angles[l])`` (``centers[l] + shapes[l]`` at angle 0). `shapes` is a list of L
    (K_l, 2) vertex arrays about the reference points at angle 0 (the units of `centers`), or a
    number: squares of that side about their centres; `angles` (L,) in rad, None: 0."""
    from ..geometry import placed

    centers = np.asarray(centers, dtype=float).reshape(-1, 2)
    if np.isscalar(shapes) or (isinstance(shapes, np.ndarray) and shapes.ndim == 0):
        from ..geometry import square_shape

        shapes = [square_shape(float(shapes))] * len(centers)
    if len(shapes) != len(centers):
        raise ValueError(f"shapes: {len(shapes)} shapes for {len(centers)} obstacles")
    angles = np.zeros(len(centers)) if angles is None else np.asarray(angles, float).reshape(-1)
    if len(angles) != len(centers):
        raise ValueError(f"angles: {len(angles)} angles for {len(centers)} obstacles")
    out = []
    for c, v, a in zip(centers, shapes, angles):
        v = np.asarray(v, dtype=float).reshape(-1, 2)
        if len(v) > 3 and np.array_equal(v[0], v[-1]):  # a closed ring: drop its repeated point
            v = v[:-1]
        out.append(placed(v, c, a))
    return out


def polygon_wkt(vertices: np.ndarray) -> str:
    """WKT of the polygon of `vertices` (K, 2), closed, coordinates at full precision."""
    import shapely

    return shapely.to_wkt(shapely.Polygon(np.asarray(vertices, dtype=float)), rounding_precision=-1)


def _signed_area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def domain_wkt(centers: np.ndarray, shapes, walkable: Optional[str] = None, angles=None) -> str:
    """WKT of the walkable area less the moving obstacles: the polygons of `shapes` at the poses
    (`centers`, `angles`) (see :func:`obstacle_polygons`; `shapes` a number: squares of that side
    at `centers`; `angles` None: 0, ``centers[l] + shapes[l]``).

    ``walkable`` is the area as WKT (a plan's :attr:`~taichi_evac.geometry.Layout.wkt`, in the same
    units as `centers` and `shapes`); None is Ω = [0,1]². Obstacles that lie inside Ω with
    bounding boxes apart from each other (the squares of SPEC [S-5]) are written on Ω as holes
    directly, clockwise, their coordinates exact; obstacles that touch ∂Ω or each other (a user's
    own obstacle parameters), and any obstacle on a plan, go through shapely's difference instead,
    which keeps the polygon valid.
    """
    polys = obstacle_polygons(centers, shapes, angles)
    if walkable is not None:
        import shapely

        area = shapely.from_wkt(walkable)
        if not polys:
            return shapely.to_wkt(area, rounding_precision=-1)
        holes = shapely.union_all([shapely.Polygon(p) for p in polys])
        return shapely.to_wkt(area.difference(holes), rounding_precision=-1)
    inside = all(bool(np.all(p > 0.0) and np.all(p < 1.0)) for p in polys)
    lo = [p.min(axis=0) for p in polys]
    hi = [p.max(axis=0) for p in polys]
    apart = True
    for a in range(len(polys)):
        for b in range(a + 1, len(polys)):
            if np.all(lo[a] <= hi[b]) and np.all(lo[b] <= hi[a]):
                apart = False
    if not (inside and apart):
        import shapely

        dom = shapely.box(0.0, 0.0, 1.0, 1.0)
        if polys:
            dom = dom.difference(shapely.union_all([shapely.Polygon(p) for p in polys]))
        return shapely.to_wkt(dom, rounding_precision=-1)
    f = lambda v: repr(float(v))  # noqa: E731 - shortest exact decimal of a double
    rings = ["(0 0, 1 0, 1 1, 0 1, 0 0)"]  # shell counter-clockwise, holes clockwise
    for p in polys:
        if _signed_area(p) > 0:  # counter-clockwise: reversed, from the same first point
            p = np.concatenate([p[:1], p[:0:-1]])
        pts = np.concatenate([p, p[:1]])
        rings.append("(" + ", ".join(f"{f(x)} {f(y)}" for x, y in pts) + ")")
    return "POLYGON (" + ", ".join(rings) + ")"


def geometry_hash(wkt: str) -> int:
    """A stable signed 64-bit hash (JuPedSim uses Python's ``hash``, which changes per process)."""
    return int.from_bytes(hashlib.blake2b(wkt.encode(), digest_size=8).digest(), "little",
                          signed=True)


# -- the SQLite writer ----------------------------------------------------------------------------
class SqliteTrajectoryWriter(TrajectoryWriter):
    """Write run `run` of a batch into a JuPedSim SQLite trajectory file (see the module doc).

    The file is built as ``<output_file>.part`` and renamed onto `output_file` by :meth:`close`,
    so a failed or interrupted run never leaves a half-written trajectory under the final name.
    """

    def __init__(self, *, output_file, run: int = 0, every_nth_frame: int = 1,
                 commit_every_nth_write: int = 100) -> None:
        if int(every_nth_frame) < 1:
            raise ValueError(f"every_nth_frame: must be a positive integer (>= 1), got {every_nth_frame!r}")
        if int(commit_every_nth_write) < 1:
            raise ValueError("commit_every_nth_write: must be a positive integer (>= 1)")
        self._path = Path(output_file)
        self._tmp = self._path.with_name(self._path.name + ".part")
        self._run = int(run)
        self._every = int(every_nth_frame)
        self._commit_every = int(commit_every_nth_write)
        self._con: Optional[sqlite3.Connection] = None
        self._buffered = 0
        self._ori: Optional[np.ndarray] = None
        self._last_geometry: Optional[int] = None
        self.frames_written = 0

    @property
    def output_file(self) -> Path:
        return self._path

    def every_nth_frame(self) -> int:
        return self._every

    def begin_writing(self, sim) -> None:
        from .. import geometry
        from ..config import scenario_to_dict

        s = sim.scenario
        lay = geometry.layout(s)
        plan = s.geometry.is_plan
        batch = len(sim.run_indices)
        if not 0 <= self._run < batch:
            raise ValueError(f"run: index {self._run} is out of range for a batch of {batch} "
                             f"(allowed 0..{batch - 1})")
        if self._tmp.exists():
            self._tmp.unlink()
        con = sqlite3.connect(self._tmp)
        con.execute("PRAGMA synchronous=OFF")
        con.execute("PRAGMA journal_mode=OFF")
        fps = frame_rate(s.dt, self._every)
        # plan units, about each obstacle's reference point at angle 0 (a pose: no origin)
        shapes = [np.asarray(v, dtype=np.float64) * lay.unit for v in geometry.obstacle_shapes(s)]
        x0, y0, x1, y1 = plan_bounds(lay)
        meta = {
            "version": DATABASE_VERSION, "fps": fps,
            "xmin": x0, "xmax": x1, "ymin": y0, "ymax": y1,
            "dt": s.dt, "every_nth_frame": self._every,
            "length_unit": ("plan units (those of geometry.walkable's WKT; PedPy reads metres); "
                            f"one model unit is {lay.unit!r} of them" if plan else
                            "domain side (Omega = [0,1]^2, the paper's units; PedPy reads metres)"),
            "time_unit": "s (the paper's time unit)",
            "time_of_frame": "t = frame / fps = frame * every_nth_frame * dt",
            "seed": sim.seed, "run_index": int(sim.run_indices[self._run]),
            "humans": s.humans, "robots": s.robots, "setup": s.setup, "controller": s.controller,
            "n_obstacles": s.n_obstacles,
            "scenario": json.dumps(scenario_to_dict(s)),
            "generator": "taichi-evac",
            "walkable_wkt": lay.wkt, "model_unit": lay.unit,
            "origin_x": float(lay.origin[0]), "origin_y": float(lay.origin[1]),
        }
        with con:
            con.execute("CREATE TABLE trajectory_data ("
                        " frame INTEGER NOT NULL, id INTEGER NOT NULL,"
                        " pos_x REAL NOT NULL, pos_y REAL NOT NULL,"
                        " ori_x REAL NOT NULL, ori_y REAL NOT NULL)")
            con.execute("CREATE TABLE metadata(key TEXT NOT NULL UNIQUE PRIMARY KEY,"
                        " value TEXT NOT NULL)")
            con.executemany("INSERT INTO metadata VALUES(?, ?)",
                            [(k, str(v)) for k, v in meta.items()])
            con.execute("CREATE TABLE geometry(hash INTEGER NOT NULL, wkt TEXT NOT NULL)")
            con.execute("CREATE UNIQUE INDEX geometry_hash ON geometry(hash)")
            con.execute("CREATE TABLE frame_data(frame INTEGER NOT NULL,"
                        " geometry_hash INTEGER NOT NULL)")
            con.execute("CREATE INDEX frame_id_idx ON trajectory_data(frame, id)")
            con.execute("CREATE TABLE robot_data(frame INTEGER NOT NULL, id INTEGER NOT NULL,"
                        " pos_x REAL NOT NULL, pos_y REAL NOT NULL, theta REAL NOT NULL)")
            con.execute("CREATE TABLE obstacle_data(frame INTEGER NOT NULL, id INTEGER NOT NULL,"
                        " center_x REAL NOT NULL, center_y REAL NOT NULL, angle REAL NOT NULL)")
            con.execute("CREATE TABLE obstacle_shape(id INTEGER NOT NULL UNIQUE PRIMARY KEY,"
                        " wkt TEXT NOT NULL)")
            con.executemany("INSERT INTO obstacle_shape VALUES(?, ?)",
                            [(l, polygon_wkt(v)) for l, v in enumerate(shapes)])
        self._con = con
        self._ori = np.tile(np.array([1.0, 0.0]), (s.humans, 1))
        self._n_obstacles = s.n_obstacles
        self._layout = lay
        self._shapes = shapes
        self._walkable = lay.wkt if plan else None  # None: Ω, written exactly (domain_wkt)
        self._last_pose: Optional[bytes] = None

    def write_iteration_state(self, sim) -> None:
        if self._con is None:
            raise RuntimeError("SqliteTrajectoryWriter: begin_writing was not called")
        it = sim.iteration
        if it % self._every:
            return
        frame = it // self._every
        k = self._run
        st = sim.state
        lay = self._layout
        pos = lay.to_plan(np.asarray(st.human_pos[k], dtype=np.float64))
        vel = np.asarray(st.human_vel[k], dtype=np.float64)  # its direction only: unit-free
        speed = np.linalg.norm(vel, axis=-1)
        moving = speed > 0
        self._ori[moving] = vel[moving] / speed[moving, None]
        ids = np.arange(len(pos))
        con = self._con
        con.executemany("INSERT INTO trajectory_data VALUES(?, ?, ?, ?, ?, ?)",
                        zip([frame] * len(pos), ids.tolist(), pos[:, 0].tolist(),
                            pos[:, 1].tolist(), self._ori[:, 0].tolist(), self._ori[:, 1].tolist()))
        rpos = lay.to_plan(np.asarray(st.robot_pos[k], dtype=np.float64))
        theta = np.asarray(st.robot_theta[k], dtype=np.float64)
        con.executemany("INSERT INTO robot_data VALUES(?, ?, ?, ?, ?)",
                        zip([frame] * len(rpos), range(len(rpos)), rpos[:, 0].tolist(),
                            rpos[:, 1].tolist(), theta.tolist()))
        L = self._n_obstacles
        centers, angles = obstacle_pose(sim, k, L)
        centers = lay.to_plan(centers)
        con.executemany("INSERT INTO obstacle_data VALUES(?, ?, ?, ?, ?)",
                        zip([frame] * L, range(L), centers[:, 0].tolist(), centers[:, 1].tolist(),
                            angles.tolist()))
        key = centers.tobytes() + angles.tobytes()
        if key != self._last_pose:  # static obstacles: the geometry is built once
            wkt = domain_wkt(centers, self._shapes, self._walkable, angles)
            ghash = geometry_hash(wkt)
            if ghash != self._last_geometry:
                con.execute("INSERT OR IGNORE INTO geometry(hash, wkt) VALUES(?, ?)", (ghash, wkt))
                self._last_geometry = ghash
            self._last_pose = key
        ghash = self._last_geometry
        con.execute("INSERT INTO frame_data VALUES(?, ?)", (frame, ghash))
        self.frames_written += 1
        self._buffered += 1
        if self._buffered >= self._commit_every:
            con.commit()
            self._buffered = 0

    def close(self) -> None:
        if self._con is None:
            return
        try:
            self._con.commit()
        finally:
            self._con.close()
            self._con = None
        os.replace(self._tmp, self._path)

    def abort(self) -> None:
        if self._con is not None:
            self._con.close()
            self._con = None
        if self._tmp.exists():
            self._tmp.unlink()


def obstacle_pose(sim, run: int, L: int) -> tuple:
    """(centers (L, 2), angles (L,)) of run `run`'s moving obstacles at the simulator's current
    time, model units and rad, float64: the simulator's own (``obstacle_centers`` also leaves
    the angles at t in the workspace's ``obs_angle[..., 0]``, as ``Simulator.snapshot`` reads)."""
    if not L:
        return np.zeros((0, 2)), np.zeros(0)
    centers = np.asarray(sim.obstacle_centers()[run, :L], dtype=np.float64)
    angles = np.asarray(sim.ws.download(sim.ws.outputs.obs_angle)[run, :L, 0], dtype=np.float64)
    return centers, angles


def plan_bounds(lay) -> tuple:
    """(xmin, ymin, xmax, ymax) of a :class:`~taichi_evac.geometry.Layout`'s walkable area, plan
    units."""
    lo = lay.to_plan(np.asarray(lay.polygon.bounds[:2], float))
    hi = lay.to_plan(np.asarray(lay.polygon.bounds[2:], float))
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def read_walkable_wkt(path, frame: Optional[int] = None) -> str:
    """The walkable area stored in a trajectory file, plan units: the geometry of `frame` (the
    plan less that frame's moving obstacles), or with ``frame=None`` the plan's walkable area alone
    (``walkable_wkt``; files without that key: the first frame's geometry)."""
    with sqlite3.connect(path) as con:
        if frame is None:
            row = con.execute("SELECT value FROM metadata WHERE key = 'walkable_wkt'").fetchone()
            if row is not None:
                return row[0]
            frame = 0
        row = con.execute("SELECT g.wkt FROM frame_data f JOIN geometry g ON g.hash = "
                          "f.geometry_hash WHERE f.frame = ?", (int(frame),)).fetchone()
    if row is None:
        raise ValueError(f"frame: no geometry stored for frame {frame} in {str(path)!r}")
    return row[0]


def read_obstacles(path, frame: int) -> list:
    """The moving obstacles of `frame` in a trajectory file: their polygons [(K_l, 2)], plan units,
    in id order (each one's shape from ``obstacle_shape`` at its pose in ``obstacle_data``, turned
    by its angle about its centre; a file without the angle column: angle 0)."""
    import shapely

    from ..geometry import placed

    with sqlite3.connect(path) as con:
        shapes = dict(con.execute("SELECT id, wkt FROM obstacle_shape").fetchall())
        cols = {r[1] for r in con.execute("PRAGMA table_info(obstacle_data)")}
        angle = "angle" if "angle" in cols else "0.0"
        rows = con.execute(f"SELECT id, center_x, center_y, {angle} FROM obstacle_data "
                           "WHERE frame = ? ORDER BY id", (int(frame),)).fetchall()
    out = []
    for l, x, y, a in rows:
        ring = np.asarray(shapely.from_wkt(shapes[l]).exterior.coords, dtype=np.float64)[:-1]
        out.append(placed(ring, np.array([x, y]), float(a)))
    return out


def read_metadata(path) -> dict:
    """The metadata table of a trajectory file as a dict of strings."""
    with sqlite3.connect(path) as con:
        return dict(con.execute("SELECT key, value FROM metadata").fetchall())


def read_table(path, table: str):
    """One table of a trajectory file (``robot_data``, ``obstacle_data``, ...) as a DataFrame."""
    import pandas as pd

    allowed = {"trajectory_data", "robot_data", "obstacle_data", "obstacle_shape", "frame_data",
               "geometry", "metadata"}
    if table not in allowed:
        raise ValueError(f"table: unknown table {table!r}; allowed: {', '.join(sorted(allowed))}")
    with sqlite3.connect(path) as con:
        return pd.read_sql_query(f"SELECT * FROM {table}", con)


def frame_rate(dt: float, every_nth_frame: int) -> float:
    """fps = 1 / (dt · K)."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive number, got {dt!r}")
    return 1.0 / (dt * int(every_nth_frame))
