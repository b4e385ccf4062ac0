"""Plans in scenario dicts, TOML files, sweeps and the CLI: the [geometry] table and its moving
obstacles ([[geometry.moving]]), their one-line errors naming the key (before any kernel runs),
their round trip, and the plans that ship."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_config_error

from taichi_evac import ConfigError, Scenario, scenario_from_dict, scenario_to_dict
from taichi_evac.config import load_scenario
from taichi_evac.geometry import Geometry, MovingObstacle, PlanError, layout

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
SQUARE = "POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0))"
L_ROOM = "POLYGON ((0 0, 10 0, 10 10, 20 10, 20 20, 0 20, 0 0))"


def plan(walkable=SQUARE, safe=((5.0, 5.0),), **kw):
    """A scenario dict on a plan; keys of `kw` that are Geometry fields go into [geometry]."""
    geo = {k: kw.pop(k) for k in list(kw) if k in Geometry.__dataclass_fields__ or k == "file"}
    return {"geometry": {"walkable": walkable, **geo}, "safe_locations": [list(p) for p in safe],
            "humans": 20, "robots": 2, **kw}


@pytest.mark.parametrize("d, key, says", [
    (plan("POLYGON ((0 0, 10 10, 10 0, 0 10, 0 0))"), "geometry.walkable", "intersects itself"),
    (plan("POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0), (20 20, 21 20, 21 21, 20 21, 20 20))"),
     "geometry.walkable", "hole lies outside the shell"),
    (plan("POLYGON ((0 0, 1 0, 1"), "geometry.walkable", "not a WKT POLYGON"),
    (plan("LINESTRING (0 0, 1 1)"), "geometry.walkable", "expected a WKT POLYGON"),
    (plan(obstacles=["POLYGON ((20 20, 21 20, 21 21, 20 21, 20 20))"]), "geometry.obstacles[0]",
     "outside the walkable area"),
    (plan(L_ROOM, safe=[(15.0, 5.0)]), "safe_locations[0]", "outside the walkable area"),
    (plan(humans=50000), "humans", "do not fit"),
    (plan(L_ROOM, robot_start=[15.0, 5.0]), "robots", "outside the walkable area"),
    (plan(robots=400), "robots", "outside the walkable area"),  # the array leaves the room
    (plan("POLYGON ((0 0, 10 0, 10 0.05, 0 0.05, 0 0))", safe=[(5.0, 0.02)], grid=4, humans=1,
          robots=1), "grid", "no cell centre"),
    (plan(length_unit=5.0), "geometry.length_unit", "at least the plan's larger extent 10"),
    (plan(length_unit=-1.0), "geometry.length_unit", "must be > 0"),
    (plan(safe_weights=[1.0, 2.0]), "geometry.safe_weights", "expected 1 weights"),
    (plan(safe_weights=[-1.0]), "geometry.safe_weights", ">= 0"),
    (plan(robot_start=[1.0]), "geometry.robot_start", "[x, y]"),
    (plan(wall_force="yes"), "geometry.wall_force", "true or false"),
    (plan(clearance=-0.1), "geometry.clearance", ">= 0"),
    (plan(file="plan.wkt"), "geometry.file", "not both"),
    ({"geometry": {"file": "/nonexistent/plan.wkt"}, "safe_locations": [[1, 1]]},
     "geometry.file", "no such file"),
    ({"geometry": {"walkable": SQUARE, "door": 1}, "safe_locations": [[1, 1]]},
     "geometry.door", "allowed: walkable, file, obstacles, length_unit"),
    ({"geometry": "square"}, "geometry", "expected a table"),
    ({"geometry": {"walkable": SQUARE}}, "safe_locations", "plan units"),
    ({"safe_locations": [[5.0, 5.0]]}, "safe_locations", "outside the domain"),  # no plan: [0,1]²
])
def test_bad_plans_name_the_key(d, key, says):
    assert_config_error(d, key, says)


BOX = "POLYGON ((4 14, 6 14, 6 15, 4 15, 4 14))"  # in the L room's upper arm


def moving(*tables, walkable=L_ROOM, **kw):
    """A scenario dict on the L room with the [[geometry.moving]] tables `tables`."""
    d = plan(walkable, safe=[(18.0, 18.0)], **kw)
    d["geometry"]["moving"] = list(tables)
    return d


@pytest.mark.parametrize("d, key, says", [
    (moving({"polygon": BOX, "speed": 1.0}), "geometry.moving[0].speed",
     "unknown key; allowed: polygon, file, motion, direction, amplitude, omega, phase"),
    (moving({"polygon": BOX}, {"polygon": BOX, "motion": "spin"}), "geometry.moving[1].motion",
     "allowed: static, oscillate, orbit"),
    (moving({"polygon": BOX, "direction": [0, 0]}), "geometry.moving[0].direction",
     "non-zero [x, y]"),
    (moving({"polygon": BOX, "direction": [1.0]}), "geometry.moving[0].direction", "[x, y]"),
    (moving({"polygon": BOX, "direction": ["x", 1]}), "geometry.moving[0].direction",
     "expected a number"),
    (moving({"polygon": BOX, "amplitude": -1.0}), "geometry.moving[0].amplitude", ">= 0"),
    (moving({"polygon": BOX, "omega": "fast"}), "geometry.moving[0].omega", "expected a number"),
    (moving({"polygon": BOX, "phase": float("nan")}), "geometry.moving[0].phase", "finite"),
    (moving({"motion": "orbit"}), "geometry.moving[0].polygon", "one of them"),
    (moving({"polygon": BOX, "file": "box.wkt"}), "geometry.moving[0].polygon", "one of them"),
    (moving({"file": "/nonexistent/box.wkt"}), "geometry.moving[0].file", "no such file"),
    (moving({"polygon": 3}), "geometry.moving[0].polygon", "expected a WKT POLYGON"),
    (moving({"polygon": "POLYGON ((4 14, 6 14, 6"}), "geometry.moving[0].polygon",
     "not a WKT POLYGON"),
    (moving({"polygon": "POLYGON ((3 13, 7 13, 7 17, 3 17, 3 13), "
                        "(4 14, 5 14, 5 15, 4 15, 4 14))"}),
     "geometry.moving[0].polygon", "no holes"),
    # 1 m from the left wall, swinging 2 m each way
    (moving({"polygon": "POLYGON ((1 14, 2 14, 2 15, 1 15, 1 14))", "amplitude": 2.0}),
     "geometry.moving[0]", "outside the walkable area"),
    # an orbit that clips the inner corner (10, 10)
    (moving({"polygon": "POLYGON ((11 11, 12 11, 12 12, 11 12, 11 11))", "motion": "orbit",
             "amplitude": 1.5}), "geometry.moving[0]", "outside the walkable area"),
    # into a static obstacle
    (moving({"polygon": BOX, "amplitude": 3.0},
            obstacles=["POLYGON ((9 14, 10 14, 10 15, 9 15, 9 14))"]),
     "geometry.moving[0]", "into a static obstacle"),
    # the second's path crosses the first's, though they never lie over each other at t = 0
    (moving({"polygon": BOX, "amplitude": 2.0},
            {"polygon": "POLYGON ((7 11, 8 11, 8 12, 7 12, 7 11))", "direction": [0, 1],
             "amplitude": 2.5}), "geometry.moving[1]", "geometry.moving[0] sweeps too"),
    (moving({"polygon": "POLYGON ((0.5 0.5, 2 0.5, 2 2, 0.5 2, 0.5 0.5))"}),
     "geometry.moving[0]", "covers robot 0's start"),
    (moving({"polygon": BOX, "motion": "rotate"}), "geometry.moving[0].pivot",
     "give pivot = [x, y]"),
    (moving({"polygon": BOX, "motion": "orbit", "pivot": [5, 15]}), "geometry.moving[0].pivot",
     "only motion = 'rotate'"),
    (moving({"polygon": BOX, "motion": "rotate", "pivot": [15, 5]}), "geometry.moving[0].pivot",
     "outside the walkable area"),
    (moving({"polygon": BOX, "motion": "rotate", "pivot": [5]}), "geometry.moving[0].pivot",
     "[x, y]"),
    (moving({"polygon": BOX, "motion": "rotate", "pivot": ["a", 1]}), "geometry.moving[0].pivot",
     "expected a number"),
    (moving({"polygon": BOX, "motion": "rotate", "pivot": [1, 14.5]}), "geometry.moving[0]",
     "outside the walkable area or into a static obstacle"),
    (moving({"polygon": BOX, "motion": "rotate", "pivot": [5, 14.5], "omega": 3.0}),
     "geometry.moving[0].omega", "rad a step"),
    (plan(L_ROOM, safe=[(18.0, 18.0)], moving={"polygon": BOX}), "geometry.moving",
     "expected an array of tables"),
    (plan(L_ROOM, safe=[(18.0, 18.0)], moving=[BOX]), "geometry.moving",
     "expected an array of tables"),
])
def test_bad_moving_obstacles_name_the_key(d, key, says):
    assert_config_error(d, key, says)


def test_moving_obstacles_parse_and_round_trip():
    s = scenario_from_dict(moving(
        {"polygon": "POLYGON ((4 14,\n 6 14, 6 15, 4 15, 4 14))", "direction": [0, 2],
         "amplitude": 2, "omega": 0.3},
        {"polygon": "POLYGON ((14 14, 16 14, 15 16, 14 14))", "motion": "orbit", "amplitude": 1.5,
         "omega": -0.2, "phase": 1},
        {"polygon": "POLYGON ((5 5, 6 5, 6 6, 5 6, 5 5))", "motion": "static"},
        robots=1))
    a, b, c = s.geometry.moving
    assert a == MovingObstacle(polygon=BOX, direction=(0.0, 2.0), amplitude=2.0, omega=0.3)
    assert a.motion == "oscillate" and a.phase == 0.0  # the defaults
    assert b == MovingObstacle(polygon="POLYGON ((14 14, 16 14, 15 16, 14 14))", motion="orbit",
                               amplitude=1.5, omega=-0.2, phase=1.0)
    assert c.motion == "static" and s.n_obstacles == 3
    assert isinstance(a.direction, tuple) and isinstance(a.amplitude, float)
    assert len(layout(s).moving_shapes) == 3
    out = scenario_to_dict(s)
    assert out["geometry"]["moving"][1] == {
        "polygon": "POLYGON ((14 14, 16 14, 15 16, 14 14))", "motion": "orbit",
        "direction": [1.0, 0.0], "amplitude": 1.5, "omega": -0.2, "phase": 1.0}
    assert scenario_from_dict(out) == s
    assert scenario_from_dict(json.loads(json.dumps(out))) == s
    # the tune's TOML writer writes them as inline tables, which read back
    import tomllib

    from taichi_evac.study.tune import to_toml
    assert scenario_from_dict(tomllib.loads(to_toml(out))) == s
    # a plan without moving obstacles has no moving key (its hashes are those it always had)
    assert "moving" not in scenario_to_dict(scenario_from_dict(moving()))["geometry"]
    assert scenario_from_dict(moving()).geometry.moving == ()
    # a geometry table over a base replaces the base's moving obstacles, all of them
    s2 = scenario_from_dict({"geometry": {"moving": [{"polygon": BOX}]}}, base=s)
    assert s2.geometry.moving == (MovingObstacle(polygon=BOX),)
    assert s2.geometry.walkable == L_ROOM
    s3 = scenario_from_dict({"geometry": {"wall_force": True}}, base=s)
    assert s3.geometry.moving == (a, b, c)


def test_toml_moving_tables_and_files_relative_to_it(tmp_path, monkeypatch):
    (tmp_path / "plans").mkdir()
    (tmp_path / "plans" / "l.wkt").write_text(L_ROOM)
    (tmp_path / "plans" / "tri.wkt").write_text(
        "# a triangle\nPOLYGON ((14 14, 16 14,\n  15 16, 14 14))\n")
    p = tmp_path / "s.toml"
    p.write_text('humans = 30\nrobots = 2\nsafe_locations = [[18.0, 18.0]]\n'
                 '[geometry]\nfile = "plans/l.wkt"\n'
                 f'[[geometry.moving]]\npolygon = "{BOX}"\ndirection = [0.0, 1.0]\n'
                 'amplitude = 1.0\n'
                 '[[geometry.moving]]\nfile = "plans/tri.wkt"\nmotion = "orbit"\n'
                 'amplitude = 1.0\nphase = 3.0\n')
    monkeypatch.chdir(tmp_path / "plans")  # the paths are the TOML's, not the working directory's
    s = load_scenario(p)
    assert s.geometry.moving == (
        MovingObstacle(polygon=BOX, direction=(0.0, 1.0), amplitude=1.0),
        MovingObstacle(polygon="POLYGON ((14 14, 16 14, 15 16, 14 14))", motion="orbit",
                       amplitude=1.0, phase=3.0))
    # the dict holds the polygon's text, not the file's path
    assert "tri.wkt" not in json.dumps(scenario_to_dict(s))
    p.write_text(p.read_text() + 'omega = "slow"\n')
    with pytest.raises(ConfigError, match=r"^geometry\.moving\[1\]\.omega: expected a number"):
        load_scenario(p)
    p.write_text('safe_locations = [[18.0, 18.0]]\n[geometry]\nfile = "plans/l.wkt"\n'
                 '[[geometry.moving]]\nfile = "plans/missing.wkt"\n')
    with pytest.raises(ConfigError,
                       match=r"^geometry\.moving\[0\]\.file: no such file .*plans/missing"):
        load_scenario(p)


def test_sweep_base_moving_obstacles(tmp_path):
    from taichi_evac.study.grid import load_sweep

    (tmp_path / "l.wkt").write_text(L_ROOM)
    (tmp_path / "box.wkt").write_text(BOX)
    head = ('name = "t"\nseeds = 1\n[base]\nhumans = 20\nsafe_locations = [[18.0, 18.0]]\n'
            '[base.geometry]\nfile = "l.wkt"\n'
            '[[base.geometry.moving]]\nfile = "box.wkt"\namplitude = 1.0\n')
    p = tmp_path / "sweep.toml"
    p.write_text(head + '[axes]\nrobots = [2, 4]\n[axes.geometry]\nwall_force = [false, true]\n')
    sw = load_sweep(p)
    assert len(sw.cells) == 4
    assert all(c.scenario.geometry.moving == (MovingObstacle(polygon=BOX, amplitude=1.0),)
               for c in sw.cells)
    assert BOX in json.dumps(sw.hashed()) and "box.wkt" not in json.dumps(sw.hashed())
    json.dumps(sw.resolved())  # JSON-friendly
    # the results table holds them as JSON text, one flat column
    from taichi_evac.study.store import scenario_columns

    col = scenario_columns(sw.cells[0].scenario)["geometry.moving"]
    assert json.loads(col) == [{"polygon": BOX, "motion": "oscillate", "direction": [1.0, 0.0],
                                "amplitude": 1.0, "omega": 0.2, "phase": 0.0}]
    # not an axis
    p.write_text(head.split("[[base")[0] + '[axes.geometry]\nmoving = [[], []]\n')
    with pytest.raises(ConfigError, match=r"^axes\.geometry\.moving: .*\[base\.geometry\]"):
        load_sweep(p)
    # the base's robots (16, the default) meet a moving obstacle over their start
    p.write_text(head.replace('file = "box.wkt"', 'polygon = "POLYGON ((4 4, 6 4, 6 6, 4 6, 4 4))"')
                 + '[axes]\nrobots = [1, 2]\n')
    with pytest.raises(ConfigError, match=r"^\[base\] geometry\.moving\[0\]: it covers robot"):
        load_sweep(p)


def test_a_moving_obstacle_that_cannot_be_placed():
    """The squares are drawn with the initial state: there the plan's error names obstacle.count."""
    from taichi_evac.state import initial_run

    s = scenario_from_dict(plan("POLYGON ((0 0, 4 0, 4 4, 0 4, 0 0))", safe=[(3.0, 3.0)],
                                humans=10, robots=1, setup="dynamic",
                                obstacle={"amplitude": 0.6}))
    with pytest.raises(PlanError) as e:
        initial_run(s, 0, 0)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("obstacle.count:"), msg


def test_geometry_round_trips():
    d = plan(L_ROOM, safe=[(18.0, 18.0), (2.0, 18.0)],
             obstacles=["POLYGON ((4 14, 5 14, 5 15, 4 15, 4 14))"], length_unit=25.0,
             safe_weights=[2.0, 1.0], robot_start=[1.5, 1.5], wall_force=True, clearance=0.03)
    s = scenario_from_dict(d)
    g = s.geometry
    assert g.walkable == L_ROOM and g.obstacles == ("POLYGON ((4 14, 5 14, 5 15, 4 15, 4 14))",)
    assert (g.length_unit, g.safe_weights, g.robot_start) == (25.0, (2.0, 1.0), (1.5, 1.5))
    assert g.wall_force is True and g.clearance == 0.03
    assert s.safe_locations == ((18.0, 18.0), (2.0, 18.0))  # plan units, as given
    out = scenario_to_dict(s)
    assert out["geometry"]["walkable"] == L_ROOM and out["geometry"]["robot_start"] == [1.5, 1.5]
    assert scenario_from_dict(out) == s
    assert scenario_from_dict(json.loads(json.dumps(out))) == s
    # robot_start None is left out (TOML has no null), and comes back as None
    s2 = scenario_from_dict(plan(L_ROOM, safe=[(18.0, 18.0)]))
    assert "robot_start" not in scenario_to_dict(s2)["geometry"]
    assert scenario_from_dict(scenario_to_dict(s2)) == s2 and s2.geometry.robot_start is None
    # a geometry table over a base scenario with a plan keeps the base's other values
    s3 = scenario_from_dict({"geometry": {"wall_force": False}}, base=s)
    assert s3.geometry == Geometry(**{**g.__dict__, "wall_force": False})
    # without a plan the dict has no geometry table (the study's hashes of such scenarios hold)
    assert "geometry" not in scenario_to_dict(Scenario())


def test_toml_geometry_table_and_file_relative_to_it(tmp_path, monkeypatch):
    (tmp_path / "plans").mkdir()
    # a WKT file may wrap its rings over lines
    (tmp_path / "plans" / "room.wkt").write_text(
        "POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0),\n  (4 4, 4 6, 6 6, 6 4, 4 4))\n")
    p = tmp_path / "s.toml"
    p.write_text('humans = 30\nrobots = 2\nsafe_locations = [[1.0, 9.0]]\n'
                 '[geometry]\nfile = "plans/room.wkt"\nlength_unit = 12.0\nrobot_start = [1, 1]\n')
    monkeypatch.chdir(tmp_path / "plans")  # the path is the TOML's, not the working directory's
    s = load_scenario(p)
    assert s.geometry.walkable == "POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0), (4 4, 4 6, 6 6, 6 4, 4 4))"
    assert s.geometry.length_unit == 12.0 and s.geometry.robot_start == (1.0, 1.0)
    assert len(layout(s).rings) == 2  # the hole
    p.write_text('safe_locations = [[1.0, 9.0]]\n[geometry]\nfile = "plans/missing.wkt"\n')
    with pytest.raises(ConfigError, match=r"^geometry\.file: no such file .*missing\.wkt"):
        load_scenario(p)
    p.write_text('safe_locations = [[1.0, 9.0]]\n[geometry]\nlength_unit = "40 m"\n')
    with pytest.raises(ConfigError, match=r"^geometry\.length_unit: expected a number"):
        load_scenario(p)


def test_sweep_base_geometry_and_geometry_axes(tmp_path):
    from taichi_evac.study.grid import load_sweep

    (tmp_path / "l.wkt").write_text(L_ROOM)
    p = tmp_path / "sweep.toml"
    p.write_text('name = "t"\nseeds = 1\n[base]\nhumans = 20\nsafe_locations = [[18.0, 18.0]]\n'
                 '[base.geometry]\nfile = "l.wkt"\n'
                 '[axes]\nrobots = [2, 4]\n[axes.geometry]\nwall_force = [false, true]\n')
    sw = load_sweep(p)
    assert len(sw.cells) == 4
    assert [c.value("geometry.wall_force") for c in sw.cells] == [False, True, False, True]
    assert all(c.scenario.geometry.walkable == L_ROOM for c in sw.cells)
    assert sw.cells[1].scenario.geometry.wall_force is True
    # the cells' hashes hold the plan's text, not the file's path
    assert "l.wkt" not in json.dumps(sw.hashed()) and L_ROOM in json.dumps(sw.hashed())
    p.write_text('name = "t"\nseeds = 1\n[base]\nsafe_locations = [[18.0, 18.0]]\n'
                 '[base.geometry]\nfile = "l.wkt"\nrobot_start = [15, 5]\n')
    with pytest.raises(ConfigError, match=r"^\[base\] robots: "):
        load_sweep(p)


def test_sweep_geometry_option_replaces_the_walkable_area(tmp_path):
    from taichi_evac.study.grid import sweep_with_geometry as _with_geometry

    big = tmp_path / "big.wkt"
    big.write_text("POLYGON ((0 0, 30 0, 30 30, 0 30, 0 0))")
    sw = _with_geometry(str(CONFIGS / "l-room.toml"), str(big))
    assert all(c.scenario.geometry.walkable == big.read_text() for c in sw.cells)
    assert sw.config_hash != _with_geometry(str(CONFIGS / "l-room.toml"),
                                            str(CONFIGS / "plans" / "l-room.wkt")).config_hash
    assert sw.source_text.startswith("# taichi-evac sweep --geometry ")
    small = tmp_path / "small.wkt"
    small.write_text("POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0))")  # the exit (18, 18) is outside
    with pytest.raises(ConfigError, match=r"safe_locations\[0\]: .* outside the walkable area"):
        _with_geometry(str(CONFIGS / "l-room.toml"), str(small))


@pytest.mark.parametrize("name, cells, plan_file", [
    ("building", 36, "building.wkt"), ("l-room", 8, "l-room.wkt"), ("moving", 6, "l-room.wkt"),
    ("door", 6, "door.wkt")])
def test_shipped_configs_load_and_validate(name, cells, plan_file):
    from taichi_evac.controllers import builtin
    from taichi_evac.study.grid import load_sweep

    sw = load_sweep(CONFIGS / f"{name}.toml")
    assert len(sw.cells) == cells and sw.seeds >= 8
    wkt = " ".join((CONFIGS / "plans" / plan_file).read_text().split())
    for c in sw.cells:
        s = c.scenario
        assert s.geometry.walkable == wkt and s.precision == "f32"
        lay = layout(s)
        assert lay.contains(lay.safe).all()  # the exits lie inside the walkable area
        assert lay.routes  # a plan whose shortest routes are not straight lines
    if name == "building":
        # built-in controllers only (other tests register controllers of their own); a new
        # built-in need not join the building's study
        assert {c.value("controller") for c in sw.cells} <= set(builtin())
        assert {c.value("humans") for c in sw.cells} == {100, 250}
        assert {c.value("robots") for c in sw.cells} == {4, 8, 12}
        # from much of the building the straight line to the nearest exit crosses a wall
        lay = layout(sw.cells[0].scenario)
        cells_in = lay.cells.reshape(-1, 2)[lay.mask.reshape(-1) > 0]
        nearest = lay.route_at(cells_in)[:, 3].astype(int)
        blocked = ~lay.visible(cells_in, lay.safe)[np.arange(len(cells_in)), nearest]
        assert blocked.mean() > 0.3
        # both exits serve a part of the building
        assert set(nearest) == {0, 1}
    if name == "moving":
        assert {c.value("controller") for c in sw.cells} == {"none", "naive", "herd"}
        moving = sw.cells[0].scenario.geometry.moving
        assert all(c.scenario.geometry.moving == moving for c in sw.cells)
        assert [m.motion for m in moving] == ["oscillate", "orbit", "oscillate"]
        lay = layout(sw.cells[0].scenario)
        assert [len(v) for v in lay.moving_shapes] == [4, 6, 6]  # a cart, a hexagon, an L
        # every path keeps 1 m (0.05 model units) from the walls
        assert lay.moving_swept.distance(lay.polygon.boundary) * lay.unit >= 0.99
    if name == "door":
        import shapely

        (door,) = sw.cells[0].scenario.geometry.moving
        assert door.motion == "rotate" and door.amplitude == 0 and door.turn() == (1.0, 0.0)
        lay = layout(sw.cells[0].scenario)
        pivot = (np.asarray(door.pivot) - lay.origin) / lay.unit
        # the only way from the room to the exit is through the drum the cross turns in
        drum = shapely.Point(*pivot).buffer(1.5 / lay.unit)
        assert lay.polygon.difference(drum).geom_type == "MultiPolygon"
        assert drum.buffer(-0.01 / lay.unit).contains(lay.moving_swept)
        assert lay.moving_swept.distance(lay.polygon.boundary) * lay.unit >= 0.03


def test_cli_run_options_build_the_plan():
    from taichi_evac.cli import _scenario_from_args, build_parser

    wkt = str(CONFIGS / "plans" / "l-room.wkt")
    args = build_parser().parse_args(
        ["run", "--geometry", wkt, "--safe-location", "18", "18", "--safe-location", "2", "18",
         "--length-unit", "25", "--robot-start", "1.5", "2", "--humans", "40"])
    s = _scenario_from_args(args)
    assert s.geometry.walkable == L_ROOM and s.geometry.length_unit == 25.0
    assert s.geometry.robot_start == (1.5, 2.0)
    assert s.safe_locations == ((18.0, 18.0), (2.0, 18.0)) and s.humans == 40
    args = build_parser().parse_args(["run", "--safe-location", "0.2", "0.8"])
    assert _scenario_from_args(args).safe_locations == ((0.2, 0.8),)  # no plan: model units


def test_cli_run_config_with_moving_obstacles_and_geometry_option(tmp_path):
    from taichi_evac.cli import _scenario_from_args, build_parser

    p = tmp_path / "s.toml"
    p.write_text(f'safe_locations = [[18.0, 18.0]]\n[geometry]\nwalkable = "{SQUARE}"\n'
                 f'[[geometry.moving]]\npolygon = "{BOX}"\namplitude = 1.0\n')
    # the option's plan replaces the config's walkable area; the moving obstacles stay
    args = build_parser().parse_args(["run", "--config", str(p), "--geometry",
                                      str(CONFIGS / "plans" / "l-room.wkt"), "--humans", "40"])
    s = _scenario_from_args(args)
    assert s.geometry.walkable == L_ROOM
    assert s.geometry.moving == (MovingObstacle(polygon=BOX, amplitude=1.0),)


def test_cli_run_on_a_plan():
    p = subprocess.run([sys.executable, "-m", "taichi_evac.cli", "run", "--geometry",
                        str(CONFIGS / "plans" / "l-room.wkt"), "--safe-location", "18", "18",
                        "--humans", "100", "--robots", "4", "--T", "0.5", "--controller", "naive",
                        "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["scenario"]["geometry"]["walkable"] == L_ROOM
    assert out["scenario"]["safe_locations"] == [[18.0, 18.0]]
    assert 0.0 <= out["evacuation_rate"][0] <= 1.0
    p = subprocess.run([sys.executable, "-m", "taichi_evac.cli", "run", "--geometry",
                        str(CONFIGS / "plans" / "l-room.wkt"), "--safe-location", "15", "5"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 2 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "safe_locations[0]" in lines[0] and "Traceback" not in p.stderr


def test_a_turning_obstacle_parses_and_round_trips():
    s = scenario_from_dict(moving({"polygon": BOX, "motion": "rotate", "pivot": [5, 14.5],
                                   "amplitude": 0.5, "omega": 0.4}, robots=1))
    (m,) = s.geometry.moving
    assert m.pivot == (5.0, 14.5) and m.turn() == (0.0, 0.5)
    out = scenario_to_dict(s)
    assert out["geometry"]["moving"][0]["pivot"] == [5.0, 14.5]
    assert scenario_from_dict(out) == s
    assert scenario_from_dict(json.loads(json.dumps(out))) == s
