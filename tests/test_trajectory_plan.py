"""Trajectories on a plan (an L-shaped room in metres): positions, squares and the walkable area in
the plan's units, read back with PedPy."""
import math
import sqlite3

import numpy as np
import pytest
from conftest import trajectory_probe

from taichi_evac import Scenario, Simulator
from taichi_evac.geometry import Geometry, layout
from taichi_evac.io import (SqliteTrajectoryWriter, domain_wkt, read_metadata, read_obstacles,
                            read_table, read_walkable_wkt, run_with_writers)

pedpy = pytest.importorskip("pedpy")
shapely = pytest.importorskip("shapely")

L_ROOM = "POLYGON ((0 0, 20 0, 20 10, 10 10, 10 20, 0 20, 0 0))"  # metres
EVERY = 5


def scenario(**kw):
    base = dict(geometry=Geometry(walkable=L_ROOM), safe_locations=((15.0, 5.0),), humans=60,
                robots=4, T=4.0, precision="f32", controller="naive")
    return Scenario(**{**base, **kw})


def write(path, s, run=1):
    sim = Simulator(s, runs=2, seed=0)
    probe = trajectory_probe(EVERY)
    res = run_with_writers(sim, [SqliteTrajectoryWriter(output_file=path, run=run,
                                                        every_nth_frame=EVERY), probe])
    return probe.frames, res


@pytest.fixture(scope="module")
def l_room(tmp_path_factory):
    path = tmp_path_factory.mktemp("plan") / "l.sqlite"
    frames, res = write(path, scenario())
    return path, frames, res


def test_pedpy_trajectory_is_valid_in_the_stored_walkable_area(l_room):
    path, frames, res = l_room
    assert res.violations.tolist() == [0, 0]
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    walk = pedpy.WalkableArea(read_walkable_wkt(path))
    assert walk.polygon.equals(shapely.from_wkt(L_ROOM))
    assert pedpy.is_trajectory_valid(traj_data=traj, walkable_area=walk)
    # PedPy's own loader reads the same area from the geometry table
    loaded = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    assert loaded.polygon.equals(walk.polygon)
    assert pedpy.is_trajectory_valid(traj_data=traj, walkable_area=loaded)


def test_positions_are_in_metres(l_room):
    path, frames, _ = l_room
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    assert traj.data.x.max() > 1 and traj.data.y.max() > 1
    lay = layout(scenario())
    assert lay.unit == 20.0 and lay.origin.tolist() == [0.0, 0.0]
    df = traj.data.sort_values(["frame", "id"])
    for f, snap in enumerate(frames):
        xy = df[df.frame == f][["x", "y"]].to_numpy()
        np.testing.assert_allclose(xy, 20.0 * snap["human_pos"][1].astype(float), rtol=1e-12)
    robots = read_table(path, "robot_data")
    last = robots[robots.frame == len(frames) - 1].sort_values("id")
    np.testing.assert_allclose(last[["pos_x", "pos_y"]].to_numpy(),
                               20.0 * frames[-1]["robot_pos"][1].astype(float), rtol=1e-12)
    meta = read_metadata(path)
    assert (float(meta["xmin"]), float(meta["xmax"]), float(meta["ymin"]), float(meta["ymax"])) \
        == (0.0, 20.0, 0.0, 20.0)
    assert float(meta["model_unit"]) == 20.0 and "plan units" in meta["length_unit"]
    assert shapely.from_wkt(meta["walkable_wkt"]).equals(shapely.from_wkt(L_ROOM))


def test_static_squares_are_holes_in_plan_units(tmp_path):
    s = scenario(setup="static", humans=40, T=1.0)
    path = tmp_path / "static.sqlite"
    frames, res = write(path, s, run=0)
    assert res.violations.tolist() == [0, 0]
    L, side = s.n_obstacles, s.obstacle.side * 20.0
    assert L > 0
    with sqlite3.connect(path) as con:
        wkts = [w for (w,) in con.execute("SELECT wkt FROM geometry")]
    assert len(wkts) == 1, "static squares: one geometry for every frame"
    area = shapely.from_wkt(wkts[0])
    plan = shapely.from_wkt(L_ROOM)
    centers = 20.0 * frames[0]["obs_center"][0, :L].astype(float)
    squares = shapely.union_all([shapely.box(*(c - side / 2), *(c + side / 2)) for c in centers])
    assert area.is_valid and area.geom_type == "Polygon"
    assert math.isclose(area.area, plan.difference(squares).area, rel_tol=1e-9)
    for c in centers:
        assert not area.contains(shapely.Point(*c))
    obst = read_table(path, "obstacle_data")
    np.testing.assert_allclose(obst[obst.frame == 0].sort_values("id")[["center_x", "center_y"]],
                               centers, rtol=1e-12)
    for c, p in zip(centers, read_obstacles(path, 0)):  # squares of side `side`, plan units
        np.testing.assert_allclose(p, c + side / 2 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]),
                                   rtol=1e-12)
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    walk = pedpy.WalkableArea(wkts[0])
    assert pedpy.is_trajectory_valid(traj_data=traj, walkable_area=walk)
    # the plan alone, squares not removed, is kept too
    assert shapely.from_wkt(read_walkable_wkt(path)).equals(plan)
    assert read_walkable_wkt(path, frame=0) == wkts[0]


def test_domain_wkt_on_a_plan():
    c = np.array([[5.0, 5.0], [15.0, 5.0]])
    poly = shapely.from_wkt(domain_wkt(c, 1.0, walkable=L_ROOM))
    assert poly.is_valid and len(poly.interiors) == 2
    assert poly.area == pytest.approx(300.0 - 2.0)
    # a square over a wall is cut out of the shell
    cut = shapely.from_wkt(domain_wkt(np.array([[20.0, 5.0]]), 2.0, walkable=L_ROOM))
    assert cut.is_valid and len(cut.interiors) == 0 and cut.area == pytest.approx(298.0)
    assert shapely.from_wkt(domain_wkt(np.zeros((0, 2)), 1.0, walkable=L_ROOM)).area == 300.0


def test_pedpy_finds_a_building_trajectory_valid(tmp_path):
    """The shipped building (partitions, a corridor, pillars), squares moving among its walls,
    herded humans: PedPy reads the trajectory and its walkable area, and every position is
    valid in every frame."""
    from pathlib import Path

    from taichi_evac.params import ObstacleParams, RobotParams

    plan = (Path(__file__).parent.parent / "configs" / "plans" / "building.wkt").read_text()
    s = Scenario(geometry=Geometry(walkable=" ".join(plan.split()), length_unit=40.0,
                                   robot_start=(17.5, 5.3)),
                 safe_locations=((1.5, 7.0), (38.5, 7.0)), humans=150, robots=8, T=15.0,
                 precision="f32", controller="herd", setup="dynamic", grid=40,
                 obstacle=ObstacleParams(count=3, robot_box=0.1),
                 robot=RobotParams(start_spacing=0.02))
    path = tmp_path / "building.sqlite"
    frames, res = write(path, s, run=0)
    assert res.violations.tolist() == [0, 0]
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    assert traj.data.x.max() > 20  # metres
    walk = pedpy.WalkableArea(read_walkable_wkt(path))
    assert pedpy.is_trajectory_valid(traj_data=traj, walkable_area=walk)
    for f in range(len(frames)):  # each frame's area: the plan less that frame's squares
        area = pedpy.WalkableArea(read_walkable_wkt(path, frame=f))
        frame = traj.data[traj.data.frame == f]
        assert shapely.contains_xy(area.polygon, frame.x.to_numpy(), frame.y.to_numpy()).all()
