"""Moving obstacles that are polygons (a triangle on an orbit) in trajectories and animations: each
frame's geometry has the triangle's hole where the motion law puts it, the obstacle_shape table
holds its shape, the animation draws it. The writer is checked first on a stand-in simulator
(positions chosen here), then on the simulator itself."""
import math
import sqlite3
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import trajectory_probe

from taichi_evac import Scenario, Simulator
from taichi_evac.geometry import Geometry, MovingObstacle, layout, obstacle_shapes
from taichi_evac.io import (SqliteTrajectoryWriter, domain_wkt, read_metadata, read_obstacles,
                            read_table, read_walkable_wkt, run_with_writers)
from taichi_evac.io import animate as an
from taichi_evac.params import ObstacleParams

pedpy = pytest.importorskip("pedpy")
shapely = pytest.importorskip("shapely")

ROOM = "POLYGON ((0 0, 20 0, 20 10, 0 10, 0 0))"  # metres; one model unit = 20 m
TRIANGLE = np.array([[8.0, 4.0], [11.0, 4.0], [9.0, 7.0]])  # at t = 0, counter-clockwise
RADIUS, OMEGA = 1.0, 0.5  # the orbit: metres, rad/s
SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])  # side 2, counter-clockwise
EVERY = 5


def triangle_wkt(v=TRIANGLE):
    return "POLYGON ((" + ", ".join(f"{float(x)!r} {float(y)!r}" for x, y in [*v, v[0]]) + "))"


def triangle_at(t, motion="orbit"):
    """The triangle at time t, plan units, from the motion law itself: an orbit of radius RADIUS
    counter-clockwise, d(t) - d(0) = RADIUS (cos ωt - 1, sin ωt)."""
    if motion == "static":
        return TRIANGLE
    return TRIANGLE + RADIUS * np.array([math.cos(OMEGA * t) - 1.0, math.sin(OMEGA * t)])


def scenario(motion="orbit", **kw):
    moving = MovingObstacle(polygon=triangle_wkt(), motion=motion, amplitude=RADIUS, omega=OMEGA)
    base = dict(geometry=Geometry(walkable=ROOM, moving=(moving,)), safe_locations=((17.0, 5.0),),
                humans=40, robots=3, T=2.0, precision="f32", controller="naive", setup="none")
    return Scenario(**{**base, **kw})


def hole_of(area, near):
    """The ring of `area` (a shapely polygon) about the point `near`, as a polygon."""
    for ring in area.interiors:
        poly = shapely.Polygon(ring)
        if poly.contains(shapely.Point(*near)):
            return poly
    raise AssertionError(f"no hole about {near}")


def same_polygon(a, b, tol=1e-9):
    return a.symmetric_difference(b).area < tol * max(a.area, b.area)


class StandIn:
    """What the writer reads of a simulator, with the obstacles where the Layout's motion law puts
    them, the squares (if any) fixed, and humans and robots at fixed points clear of them."""

    def __init__(self, s, squares=()):
        self.scenario, self.run_indices, self.seed, self.iteration = s, [0], 0, 0
        self.lay = layout(s)
        rng = np.random.default_rng(0)
        pos = np.column_stack([rng.uniform(0.05, 0.3, s.humans), rng.uniform(0.05, 0.45, s.humans)])
        self.state = SimpleNamespace(human_pos=pos[None], human_vel=np.full_like(pos, 0.01)[None],
                                     robot_pos=pos[None, :s.robots] + 0.001,
                                     robot_theta=np.zeros((1, s.robots)))
        self.squares = np.asarray(squares, float).reshape(-1, 2)

    def obstacle_centers(self):
        t = self.iteration * self.scenario.dt
        lay = self.lay
        moving = [lay.moving_at(k, t)[0] - shape[0] for k, shape in enumerate(lay.moving_shapes)]
        return np.concatenate([np.reshape(moving, (-1, 2)), self.squares])[None]

    def step(self, k):
        self.iteration += k

    def result(self, seconds):
        return None


def test_the_shapes_are_the_plan_polygons_about_their_reference_points():
    s = scenario(setup="static", obstacle=ObstacleParams(count=2))
    shapes = obstacle_shapes(s)
    assert len(shapes) == s.n_obstacles == 1 + s.obstacle.count
    lay = layout(s)
    centroid = TRIANGLE.mean(axis=0)
    np.testing.assert_allclose(lay.to_plan(lay.moving_at(0, 0.0)[0] - shapes[0][0])
                               + 20.0 * shapes[0], TRIANGLE, atol=1e-12)
    np.testing.assert_allclose(20.0 * shapes[0], TRIANGLE - centroid, atol=1e-12)


def test_domain_wkt_cuts_polygons():
    tri = TRIANGLE - TRIANGLE.mean(axis=0)
    c = np.array([[5.0, 5.0], [15.0, 5.0]])
    area = shapely.from_wkt(domain_wkt(c, [tri, tri], walkable=ROOM))
    assert area.is_valid and len(area.interiors) == 2
    assert area.area == pytest.approx(200.0 - 2 * 4.5)
    assert same_polygon(hole_of(area, c[0]), shapely.Polygon(c[0] + tri))
    # on Ω, inside and apart: holes written directly, clockwise
    small = tri / 40.0
    omega = shapely.from_wkt(domain_wkt(np.array([[0.3, 0.3], [0.7, 0.6]]), [small, small]))
    assert omega.is_valid and len(omega.interiors) == 2
    assert not any(shapely.LinearRing(r).is_ccw for r in omega.interiors)
    assert omega.area == pytest.approx(1.0 - 2 * 4.5 / 1600.0, rel=1e-12)
    # over the boundary: cut out of the shell, through shapely
    cut = shapely.from_wkt(domain_wkt(np.array([[0.0, 0.5]]), [small]))
    assert cut.is_valid and not cut.interiors and cut.area < 1.0
    with pytest.raises(ValueError, match="shapes"):
        domain_wkt(c, [tri])


@pytest.mark.parametrize("motion", ["orbit", "static"])
def test_writer_puts_the_triangle_where_the_motion_law_does(tmp_path, motion):
    s = scenario(motion=motion, setup="static", T=3.0, obstacle=ObstacleParams(count=2))
    squares = np.array([[0.8, 0.1], [0.8, 0.4]])  # model units, clear of everything
    path = tmp_path / "tri.sqlite"
    w = SqliteTrajectoryWriter(output_file=path, every_nth_frame=EVERY)
    run_with_writers(StandIn(s, squares), [w])
    assert path.exists() and not path.with_name(path.name + ".part").exists()
    n_frames = s.steps // EVERY + 1
    L = s.n_obstacles
    with sqlite3.connect(path) as con:
        fd = con.execute("SELECT frame, geometry_hash FROM frame_data ORDER BY frame").fetchall()
        geo = dict(con.execute("SELECT hash, wkt FROM geometry").fetchall())
    assert [f for f, _ in fd] == list(range(n_frames))
    assert len(geo) == (n_frames if motion == "orbit" else 1), "static: one geometry"
    side = 20.0 * s.obstacle.side
    room = shapely.from_wkt(ROOM)
    for f, h in fd:
        t = f * EVERY * s.dt
        area = shapely.from_wkt(geo[h])
        tri = shapely.Polygon(triangle_at(t, motion))
        assert area.is_valid and area.geom_type == "Polygon" and len(area.interiors) == L
        assert same_polygon(hole_of(area, tri.centroid.coords[0]), tri), f"frame {f}"
        assert area.area == pytest.approx(room.area - tri.area - (L - 1) * side ** 2, rel=1e-9)
        polys = read_obstacles(path, f)
        np.testing.assert_allclose(polys[0], triangle_at(t, motion), atol=1e-9)
        for c, p in zip(20.0 * squares, polys[1:]):
            np.testing.assert_allclose(p, c + side / 2 * SQUARE, rtol=1e-12)
    shapes = read_table(path, "obstacle_shape").sort_values("id")
    assert shapes.id.tolist() == list(range(L))
    tri0 = shapely.from_wkt(shapes.wkt.iloc[0])  # about its reference point: its centroid
    assert tri0.exterior.is_ccw and same_polygon(
        tri0, shapely.Polygon(TRIANGLE - TRIANGLE.mean(axis=0)))
    meta = read_metadata(path)
    assert int(meta["n_obstacles"]) == L and "obstacle_side" not in meta
    assert shapely.from_wkt(read_walkable_wkt(path)).equals(room)
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    walk = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    assert pedpy.is_trajectory_valid(traj_data=traj, walkable_area=walk)
    for f in range(n_frames):
        assert pedpy.is_trajectory_valid(
            traj_data=pedpy.TrajectoryData(data=traj.data[traj.data.frame == f],
                                           frame_rate=traj.frame_rate),
            walkable_area=pedpy.WalkableArea(read_walkable_wkt(path, frame=f)))


def test_animation_frame_draws_the_triangle():
    s = scenario()
    G, t = s.grid, 1.5
    sim = StandIn(s)
    sim.iteration = int(round(t / s.dt))
    st = sim.state
    snap = {"t": t, "human_pos": st.human_pos, "human_vel": st.human_vel,
            "robot_pos": st.robot_pos, "robot_theta": st.robot_theta,
            "rho": np.ones((1, G, G)), "u": np.zeros((1, G, G, 2)),
            "obs_center": sim.obstacle_centers(), "nav_force": np.zeros((1, G, G, 2))}
    frame = an.frame_from_snapshot(snap, 0, s)
    np.testing.assert_allclose(frame.obstacles[0], triangle_at(t), atol=1e-9)
    scene = an.scene_for(s, [frame])
    np.testing.assert_allclose(scene.obstacle_shapes[0], TRIANGLE - TRIANGLE.mean(axis=0),
                               atol=1e-12)
    from matplotlib.figure import Figure

    fig = Figure()
    for ax in fig.subplots(1, 2):
        an.plot_crowd(frame, scene, axes=ax)
        drawn = [p for p in ax.patches if p.get_gid() == "moving-obstacle"]
        assert len(drawn) == 1
        np.testing.assert_allclose(drawn[0].get_xy()[:3], triangle_at(t), atol=1e-9)


# -- the simulator itself -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    s = scenario(T=6.0)
    path = tmp_path_factory.mktemp("moving") / "tri.sqlite"
    sim = Simulator(s, runs=2, seed=0)
    probe = trajectory_probe(EVERY)
    rec = an.FrameRecorder(run=1, every_nth_frame=EVERY)
    res = run_with_writers(sim, [SqliteTrajectoryWriter(output_file=path, run=1,
                                                        every_nth_frame=EVERY), probe, rec])
    return s, path, probe.frames, rec, res


def test_simulated_trajectory_has_the_triangle_hole_in_every_frame(simulated):
    s, path, frames, _, res = simulated
    assert res.violations.tolist() == [0, 0]
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    assert traj.data.frame.nunique() == len(frames) == s.steps // EVERY + 1
    for f, snap in enumerate(frames):
        t = snap["iteration"] * s.dt
        area = shapely.from_wkt(read_walkable_wkt(path, frame=f))
        tri = shapely.Polygon(triangle_at(t))
        assert area.is_valid and len(area.interiors) == 1
        # float32 positions: the hole within a few float32 ulps of a model unit (20 m)
        assert hole_of(area, tri.centroid.coords[0]).symmetric_difference(tri).area < 1e-4
        np.testing.assert_allclose(read_obstacles(path, f)[0], triangle_at(t), atol=1e-4)
        rows = traj.data[traj.data.frame == f]
        assert shapely.contains_xy(area, rows.x.to_numpy(), rows.y.to_numpy()).all(), f"frame {f}"
    walk = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    assert pedpy.is_trajectory_valid(traj_data=traj, walkable_area=walk)


def test_simulated_animation_draws_the_triangle(simulated):
    s, _, _, rec, _ = simulated
    scene = rec.scene()
    f = rec.frames[-1]
    np.testing.assert_allclose(f.obstacles[0], triangle_at(f.t), atol=1e-4)
    assert an.gif_bytes(rec.frames[:2], scene, dpi=30)[:3] == b"GIF"
