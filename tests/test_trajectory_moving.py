"""Moving obstacles that are polygons (a triangle on an orbit; a bar that revolves and a door that
swings) in trajectories and animations: each frame's geometry has each one's hole where its pose
puts it, the obstacle_shape table holds its shape at angle 0 and obstacle_data its pose, the
animation draws it. The writer is checked first on a stand-in simulator (positions chosen here),
then on the simulator itself."""
import math
import sqlite3
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import trajectory_probe

from taichi_evac import Scenario, Simulator
from taichi_evac.geometry import Geometry, MovingObstacle, layout, obstacle_shapes, placed, pose_at
from taichi_evac.io import (SqliteTrajectoryWriter, TrajectoryWriter, domain_wkt,
                            obstacle_polygons, read_metadata, read_obstacles, read_table,
                            read_walkable_wkt, run_with_writers)
from taichi_evac.io import animate as an
from taichi_evac.params import ObstacleParams

pedpy = pytest.importorskip("pedpy")
shapely = pytest.importorskip("shapely")

ROOM = "POLYGON ((0 0, 20 0, 20 10, 0 10, 0 0))"  # metres; one model unit = 20 m
TRIANGLE = np.array([[8.0, 4.0], [11.0, 4.0], [9.0, 7.0]])  # at t = 0, counter-clockwise
RADIUS, OMEGA = 1.0, 0.5  # the orbit: metres, rad/s
SQUARE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])  # side 2, counter-clockwise
EVERY = 5
# turning ones in the same room, clear of the triangle's orbit, of each other and of the exit's
# (17, 5) neighbourhood: a bar 3 m × 0.2 m revolving about its middle (16, 7.5) at 1 rad/s, and
# a door 2.5 m × 0.2 m hinged at (3, 7), swinging ±0.8 rad; its phase makes θ(0) = 0.8 sin 0.3
BAR = MovingObstacle(polygon="POLYGON ((14.5 7.4, 17.5 7.4, 17.5 7.6, 14.5 7.6, 14.5 7.4))",
                     motion="rotate", pivot=(16.0, 7.5), omega=1.0)
DOOR = MovingObstacle(polygon="POLYGON ((3 6.9, 5.5 6.9, 5.5 7.1, 3 7.1, 3 6.9))",
                      motion="rotate", pivot=(3.0, 7.0), amplitude=0.8, omega=0.6, phase=0.3)


def triangle_wkt(v=TRIANGLE):
    return "POLYGON ((" + ", ".join(f"{float(x)!r} {float(y)!r}" for x, y in [*v, v[0]]) + "))"


def triangle_at(t, motion="orbit"):
    """The triangle at time t, plan units, from the motion law itself: an orbit of radius RADIUS
    counter-clockwise, d(t) - d(0) = RADIUS (cos ωt - 1, sin ωt)."""
    if motion == "static":
        return TRIANGLE
    return TRIANGLE + RADIUS * np.array([math.cos(OMEGA * t) - 1.0, math.sin(OMEGA * t)])


def scenario(motion="orbit", turning=(), **kw):
    moving = MovingObstacle(polygon=triangle_wkt(), motion=motion, amplitude=RADIUS, omega=OMEGA)
    base = dict(geometry=Geometry(walkable=ROOM, moving=(moving, *turning)),
                safe_locations=((17.0, 5.0),),
                humans=40, robots=3, T=2.0, precision="f32", controller="naive", setup="none")
    return Scenario(**{**base, **kw})


def turning_scenario(**kw):
    """The triangle on its orbit, the revolving bar and the swinging door."""
    return scenario(turning=(BAR, DOOR), **kw)


def placed_plan(s, l, center, angle):
    """Obstacle l of scenario s at pose (center, angle) (model units, rad), in plan units."""
    lay = layout(s)
    return lay.to_plan(placed(obstacle_shapes(s)[l], center, angle))


def law_at(s, l, t):
    """Plan obstacle l of scenario s at time t by the host's motion law (geometry.pose_at)."""
    lay = layout(s)
    return placed_plan(s, l, *pose_at(lay.moving_center0[l], lay.moving_motion[l], t))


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
    them (their angles in ``ws``'s obs_angle, as the simulator leaves them), the squares (if any)
    fixed, and humans and robots at fixed points (``box``, model units) clear of them."""

    def __init__(self, s, squares=(), box=((0.05, 0.3), (0.05, 0.45))):
        self.scenario, self.run_indices, self.seed, self.iteration = s, [0], 0, 0
        self.lay = layout(s)
        rng = np.random.default_rng(0)
        pos = np.column_stack([rng.uniform(*box[0], s.humans), rng.uniform(*box[1], s.humans)])
        self.state = SimpleNamespace(human_pos=pos[None], human_vel=np.full_like(pos, 0.01)[None],
                                     robot_pos=pos[None, :s.robots] + 0.001,
                                     robot_theta=np.zeros((1, s.robots)))
        self.squares = np.asarray(squares, float).reshape(-1, 2)
        self.obs_angle = np.zeros((1, s.n_obstacles, 2))
        self.ws = SimpleNamespace(outputs=SimpleNamespace(obs_angle=self.obs_angle),
                                  download=lambda arr: arr.copy())

    def obstacle_centers(self):
        t = self.iteration * self.scenario.dt
        lay = self.lay
        c, a = pose_at(lay.moving_center0, lay.moving_motion, t)
        self.obs_angle[0, :len(a), 0] = a
        return np.concatenate([np.reshape(c, (-1, 2)), self.squares])[None]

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


# -- obstacles that turn --------------------------------------------------------------------------
def turned(shape, center, angle):
    """center + R(angle) shape, written out here (not geometry.placed)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.asarray(center) + np.asarray(shape) @ np.array([[c, s], [-s, c]])


def test_polygons_and_domain_wkt_at_an_angle():
    bar = np.array([[-1.5, -0.1], [1.5, -0.1], [1.5, 0.1], [-1.5, 0.1]])
    c, a = np.array([[5.0, 5.0], [15.0, 5.0]]), np.array([0.7, -2.0])
    for p, cc, aa in zip(obstacle_polygons(c, [bar, bar], a), c, a):
        np.testing.assert_allclose(p, turned(bar, cc, aa), atol=1e-12)
    area = shapely.from_wkt(domain_wkt(c, [bar, bar], walkable=ROOM, angles=a))
    assert area.is_valid and len(area.interiors) == 2
    for cc, aa in zip(c, a):
        hole = hole_of(area, cc)
        assert same_polygon(hole, shapely.Polygon(turned(bar, cc, aa)))
        assert not same_polygon(hole, shapely.Polygon(cc + bar))
    # angle 0 is the translation, to the last digit of the WKT
    assert (domain_wkt(c, [bar, bar], walkable=ROOM, angles=[0.0, 0.0])
            == domain_wkt(c, [bar, bar], walkable=ROOM))
    small = bar / 40.0  # on Ω, inside and apart: holes written directly
    omega = shapely.from_wkt(domain_wkt(c / 20.0, [small, small], angles=a))
    assert omega.is_valid and len(omega.interiors) == 2
    assert same_polygon(hole_of(omega, c[0] / 20.0),
                        shapely.Polygon(turned(small, c[0] / 20, a[0])))
    with pytest.raises(ValueError, match="angles"):
        obstacle_polygons(c, [bar, bar], [0.1])


def drop_angle_column(path):
    """Make `path` a file of the format before the angle column (its obstacle_data without it)."""
    with sqlite3.connect(path) as con:
        con.execute("CREATE TABLE old AS SELECT frame, id, center_x, center_y FROM obstacle_data")
        con.execute("DROP TABLE obstacle_data")
        con.execute("ALTER TABLE old RENAME TO obstacle_data")


def test_writer_turns_the_bar_and_the_door(tmp_path):
    s = turning_scenario(T=6.0)
    path = tmp_path / "turn.sqlite"
    # humans below the triangle's orbit, between the door's and the bar's sweeps
    run_with_writers(StandIn(s, box=((0.3, 0.65), (0.05, 0.14))),
                     [SqliteTrajectoryWriter(output_file=path, every_nth_frame=EVERY)])
    lay = layout(s)
    n_frames = s.steps // EVERY + 1
    data = read_table(path, "obstacle_data")
    assert data.columns.tolist() == ["frame", "id", "center_x", "center_y", "angle"]
    # at t = 0 the door lies where it is given, turned by θ(0) = 0.8 sin 0.3 from angle 0
    np.testing.assert_allclose(read_obstacles(path, 0)[2],
                               np.asarray(shapely.from_wkt(DOOR.polygon).exterior.coords)[:4],
                               atol=1e-12)
    for f in range(n_frames):
        t = f * EVERY * s.dt
        rows = data[data.frame == f].sort_values("id")
        _, angle = pose_at(lay.moving_center0, lay.moving_motion, t)
        np.testing.assert_array_equal(rows.angle.to_numpy(), angle)
        assert rows.angle.iloc[0] == 0.0 and angle[1] == pytest.approx(t)
        area = shapely.from_wkt(read_walkable_wkt(path, frame=f))
        assert area.is_valid and len(area.interiors) == 3
        for l, poly in enumerate(read_obstacles(path, f)):
            np.testing.assert_allclose(poly, law_at(s, l, t), atol=1e-9)
            hole = hole_of(area, shapely.Polygon(poly).representative_point().coords[0])
            assert same_polygon(hole, shapely.Polygon(poly)), f"frame {f}, obstacle {l}"
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    for f in range(n_frames):
        assert pedpy.is_trajectory_valid(
            traj_data=pedpy.TrajectoryData(data=traj.data[traj.data.frame == f],
                                           frame_rate=traj.frame_rate),
            walkable_area=pedpy.WalkableArea(read_walkable_wkt(path, frame=f)))
    # a file written before the angle column reads its obstacles at angle 0
    frame = n_frames - 1
    drop_angle_column(path)
    rows = data[data.frame == frame].sort_values("id")
    for l, (shape, poly) in enumerate(zip(obstacle_shapes(s), read_obstacles(path, frame))):
        np.testing.assert_allclose(poly, rows[["center_x", "center_y"]].to_numpy()[l]
                                   + 20.0 * shape, atol=1e-9)
    assert not np.allclose(read_obstacles(path, frame)[1], law_at(s, 1, frame * EVERY * s.dt))


def test_animation_frame_draws_the_bar_and_the_door_turned():
    from matplotlib.figure import Figure

    s = turning_scenario()
    G, t = s.grid, 1.5
    sim = StandIn(s)
    sim.iteration = int(round(t / s.dt))
    st = sim.state
    snap = {"t": t, "human_pos": st.human_pos, "human_vel": st.human_vel,
            "robot_pos": st.robot_pos, "robot_theta": st.robot_theta,
            "rho": np.ones((1, G, G)), "u": np.zeros((1, G, G, 2)),
            "obs_center": sim.obstacle_centers(),
            "obs_angle": sim.ws.download(sim.ws.outputs.obs_angle)[:, :, 0],
            "nav_force": np.zeros((1, G, G, 2))}
    frame = an.frame_from_snapshot(snap, 0, s)
    np.testing.assert_array_equal(frame.obstacle_angles, snap["obs_angle"][0])
    for l in range(3):
        np.testing.assert_allclose(frame.obstacles[l], law_at(s, l, t), atol=1e-9)
    fig = Figure()
    ax = fig.subplots()
    an.plot_crowd(frame, an.scene_for(s, [frame]), axes=ax)
    drawn = [p for p in ax.patches if p.get_gid() == "moving-obstacle"]
    assert len(drawn) == 3
    for l, patch in enumerate(drawn):
        np.testing.assert_allclose(patch.get_xy()[:-1], law_at(s, l, t), atol=1e-9)
    # a snapshot without the angles (made before them) draws each shape at angle 0
    del snap["obs_angle"]
    old = an.frame_from_snapshot(snap, 0, s)
    np.testing.assert_allclose(old.obstacles[1], 20.0 * (snap["obs_center"][0, 1]
                                                         + obstacle_shapes(s)[1]), atol=1e-9)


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


class PoseProbe(TrajectoryWriter):
    """Keeps the simulator's own obstacle poses (model units, rad) at the frames the SQLite writer
    records: obstacle_centers, then the angles at t it leaves in the workspace's obs_angle."""

    def __init__(self, every):
        self.every, self.frames = every, []

    def every_nth_frame(self):
        return self.every

    def begin_writing(self, sim):
        pass

    def write_iteration_state(self, sim):
        if sim.iteration % self.every == 0:
            c = sim.obstacle_centers()
            self.frames.append(dict(iteration=sim.iteration, obs_center=c,
                                    obs_angle=sim.ws.download(sim.ws.outputs.obs_angle)[:, :, 0]))


@pytest.fixture(scope="module")
def turning_simulated(tmp_path_factory):
    s = turning_scenario(T=6.0)
    path = tmp_path_factory.mktemp("turning") / "turn.sqlite"
    sim = Simulator(s, runs=2, seed=0)
    probe = PoseProbe(EVERY)
    rec = an.FrameRecorder(run=1, every_nth_frame=EVERY)
    res = run_with_writers(sim, [SqliteTrajectoryWriter(output_file=path, run=1,
                                                        every_nth_frame=EVERY), probe, rec])
    return s, path, probe.frames, rec, res


def test_simulated_trajectory_turns_with_the_simulator(turning_simulated):
    """Every frame's stored polygons are the shapes placed at the simulator's own pose (its θ in
    float32), within float32 rounding of the host's motion law, and the trajectory is valid for
    PedPy frame by frame."""
    s, path, frames, _, res = turning_simulated
    assert res.violations.tolist() == [0, 0]
    data = read_table(path, "obstacle_data")
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    assert traj.data.frame.nunique() == len(frames) == s.steps // EVERY + 1
    bar_angles = []
    for f, snap in enumerate(frames):
        t = snap["iteration"] * s.dt
        c, a = snap["obs_center"][1, :3], snap["obs_angle"][1, :3]
        rows = data[data.frame == f].sort_values("id")
        np.testing.assert_array_equal(rows.angle.to_numpy(), a.astype(np.float64))
        area = shapely.from_wkt(read_walkable_wkt(path, frame=f))
        assert area.is_valid and len(area.interiors) == 3
        for l, poly in enumerate(read_obstacles(path, f)):
            np.testing.assert_allclose(poly, placed_plan(s, l, c[l], a[l]), rtol=0, atol=1e-9)
            np.testing.assert_allclose(poly, law_at(s, l, t), atol=1e-4)  # float32: 20 m a unit
            hole = hole_of(area, shapely.Polygon(poly).representative_point().coords[0])
            assert same_polygon(hole, shapely.Polygon(poly)), f"frame {f}, obstacle {l}"
        bar_angles.append(a[1])
        pts = traj.data[traj.data.frame == f]
        assert pedpy.is_trajectory_valid(
            traj_data=pedpy.TrajectoryData(data=pts, frame_rate=traj.frame_rate),
            walkable_area=pedpy.WalkableArea(area)), f"frame {f}"
    assert np.ptp(bar_angles) == pytest.approx(s.T, abs=1e-4)  # ω = 1: it turned 6 rad


def test_simulated_animation_turns_with_the_simulator(turning_simulated):
    from matplotlib.figure import Figure

    s, _, frames, rec, _ = turning_simulated
    for f, snap in zip(rec.frames, frames):
        for l in range(3):
            np.testing.assert_allclose(f.obstacles[l], placed_plan(s, l, snap["obs_center"][1, l],
                                                                   snap["obs_angle"][1, l]),
                                       atol=1e-9)
    fig = Figure()
    ax = fig.subplots()
    last = rec.frames[-1]
    an.plot_crowd(last, rec.scene(), axes=ax)
    drawn = [p for p in ax.patches if p.get_gid() == "moving-obstacle"]
    for l, patch in enumerate(drawn):
        np.testing.assert_allclose(patch.get_xy()[:-1], law_at(s, l, last.t), atol=1e-4)
