"""Plans in scenario dicts, TOML files, sweeps and the CLI: the [geometry] table, its one-line
errors naming the key (before any kernel runs), its round trip, and the plans that ship."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_config_error

from taichi_evac import ConfigError, Scenario, scenario_from_dict, scenario_to_dict
from taichi_evac.config import load_scenario
from taichi_evac.geometry import Geometry, PlanError, layout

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
    from taichi_evac.study.cli import _with_geometry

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
    ("building", 36, "building.wkt"), ("l-room", 8, "l-room.wkt")])
def test_shipped_configs_load_and_validate(name, cells, plan_file):
    from taichi_evac.controllers import available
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
        # every built-in controller (other tests register controllers of their own)
        builtin = {"paper", "paper-nonadaptive", "naive", "none", "herd", "paper-herd"}
        assert {c.value("controller") for c in sw.cells} == builtin <= set(available())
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
