"""Plans from CAD (taichi_evac.cad): JuPedSim's ISO test geometries (tests/data/dxf/, from
PedestrianDynamics/jupedsim's examples/geometry/dxf, LGPL-3.0-or-later) load into the walkable
polygon that ezdxf and shapely give independently, with their exits and start areas; bulges,
circles, blocks and bad drawings are made here with ezdxf."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ezdxf = pytest.importorskip("ezdxf")
import shapely  # noqa: E402
from shapely.geometry import Polygon  # noqa: E402

from taichi_evac import budget, cad  # noqa: E402
from taichi_evac.config import ConfigError, load_scenario, scenario_from_dict  # noqa: E402
from taichi_evac.geometry import Layout, layout  # noqa: E402
from taichi_evac.state import initial_run  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DXF = ROOT / "tests" / "data" / "dxf"
#: the ISO files: (walkable area m², exits, start areas), the counts read from the drawings
ISO = {"ISO-Bottleneck": (220.0, 1, 1), "ISO-Corner": (44.0, 1, 1), "ISO-Office": (None, 2, 12)}


def _independent(path: Path):
    """The plan of a bulge-free DXF by another road: ezdxf's own flattening of each entity
    (ezdxf.path) into shapely polygons, layers matched by name; (walkable, exits, starts)."""
    from ezdxf import path as dxfpath

    doc = ezdxf.readfile(path)
    hidden = {lay.dxf.name for lay in doc.layers if lay.is_off() or lay.is_frozen()}
    polys = {"walkablearea": [], "jps-obstacles": [], "jps-exits": [], "jps-distributions": []}
    for e in doc.modelspace():
        layer = e.dxf.layer
        if layer in hidden or e.dxftype() != "LWPOLYLINE":
            continue
        for name in polys:
            if name in layer.lower():
                pts = [(v.x, v.y) for v in dxfpath.make_path(e).flattening(1e-3)]
                polys[name].append(Polygon(pts))
    walk = shapely.union_all(polys["walkablearea"])
    if polys["jps-obstacles"]:
        walk = walk.difference(shapely.union_all(polys["jps-obstacles"]))
    return walk, polys["jps-exits"], polys["jps-distributions"]


def _doc():
    doc = ezdxf.new()
    for name in cad.LAYERS.values():
        doc.layers.add(name)
    return doc


def _save(doc, tmp_path, name="plan.dxf") -> Path:
    p = tmp_path / name
    doc.saveas(p)
    return p


def _rect(msp, x0, y0, x1, y1, layer):
    return msp.add_lwpolyline([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], close=True,
                              dxfattribs={"layer": layer})


@pytest.mark.parametrize("name", sorted(ISO))
def test_iso_geometries_load_into_the_independent_polygon(name):
    plan = cad.read(DXF / f"{name}.dxf")
    walk = shapely.from_wkt(plan.walkable)
    assert isinstance(walk, Polygon) and walk.is_valid
    ref, exits, starts = _independent(DXF / f"{name}.dxf")
    area, n_exits, n_starts = ISO[name]
    assert abs(walk.area - ref.area) <= 1e-9, (name, walk.area, ref.area)
    np.testing.assert_allclose(walk.bounds, ref.bounds, rtol=0, atol=1e-9, err_msg=name)
    assert walk.symmetric_difference(ref).area <= 1e-9, name
    if area is not None:  # the drawings' own rectangles: 10x10 + 10x2 + 10x10, 12x2 + 2x10
        assert abs(walk.area - area) <= 1e-9, (name, walk.area)
    assert len(plan.exits) == len(exits) == n_exits and len(plan.start) == len(starts) == n_starts
    for (x, y), e in zip(plan.exits, exits):
        c = e.centroid
        assert math.hypot(x - c.x, y - c.y) <= 1e-9 and walk.covers(shapely.Point(x, y))
    for w, s in zip(plan.start, starts):
        assert shapely.from_wkt(w).symmetric_difference(s).area <= 1e-9
    assert plan.layers["walkable_layer"] == ("walkablearea",)
    assert plan.vertices == shapely.get_num_coordinates(walk)
    print(f"{name}: area {walk.area:.12g} m², bounds {walk.bounds}, {len(walk.interiors)} holes, "
          f"{plan.vertices} vertices, exits {plan.exits}")


def test_iso_office_obstacles_become_the_walkable_area_s_holes():
    walk = shapely.from_wkt(cad.read(DXF / "ISO-Office.dxf").walkable)
    outer = Polygon(walk.exterior)
    assert len(walk.interiors) == 3 and outer.area - walk.area > 10  # the offices' walls
    assert abs(outer.area - 0.5 * (20.0 + 19.9) * 11.0) <= 1e-9  # the outline is a trapezoid


def test_the_shipped_building_drawing_is_the_building_plan():
    plans = ROOT / "configs" / "plans"
    plan = cad.read(plans / "building.dxf")
    wkt = shapely.from_wkt((plans / "building.wkt").read_text())
    walk = shapely.from_wkt(plan.walkable)
    assert walk.symmetric_difference(wkt).area == 0.0 and walk.area == wkt.area == 448.0
    assert plan.exits == ((1.5, 7.0), (38.5, 7.0))  # configs/building.toml's safe locations
    assert [shapely.from_wkt(w).bounds for w in plan.start] == [(9.5, 0.5, 15.5, 13.5),
                                                               (24.5, 0.5, 30.5, 13.5)]


def test_a_dxf_plan_makes_the_scenario_its_exits_the_safe_locations(tmp_path):
    s = scenario_from_dict({"geometry": {"file": str(DXF / "ISO-Bottleneck.dxf")},
                            "humans": 40, "robots": 2})
    plan = cad.read(DXF / "ISO-Bottleneck.dxf")
    assert s.safe_locations == plan.exits  # the exit 29..29.9 x 0.4..9.8's centroid
    np.testing.assert_allclose(s.safe_locations, [(29.45, 5.1)], rtol=0, atol=1e-12)
    assert s.geometry.walkable == plan.walkable and s.geometry.start == plan.start
    lay = layout(s)
    assert abs(lay.area * lay.unit ** 2 - 220.0) <= 1e-9
    # the humans start in the distribution area: x in [0.1, 2], y in [0.2, 9.7] (metres)
    p = lay.to_plan(initial_run(s, 7, 0)["human_pos"])
    assert p.shape == (40, 2)
    assert np.all((p[:, 0] > 0.1) & (p[:, 0] < 2.0) & (p[:, 1] > 0.2) & (p[:, 1] < 9.7)), p
    # the TOML's safe locations and start areas win over the drawing's
    s2 = scenario_from_dict({"geometry": {"file": str(DXF / "ISO-Bottleneck.dxf"),
                                          "start": "POLYGON ((25 1, 28 1, 28 9, 25 9, 25 1))"},
                             "safe_locations": [[1.0, 1.0]], "humans": 10, "robots": 1})
    assert s2.safe_locations == ((1.0, 1.0),)
    assert s2.geometry.start == ("POLYGON ((25 1, 28 1, 28 9, 25 9, 25 1))",)
    p2 = layout(s2).to_plan(initial_run(s2, 0, 0)["human_pos"])
    assert np.all((p2[:, 0] > 25) & (p2[:, 0] < 28)), p2
    # start = [] : anywhere in the walkable area again
    s3 = scenario_from_dict({"geometry": {"file": str(DXF / "ISO-Bottleneck.dxf"), "start": []},
                             "humans": 10, "robots": 1})
    assert s3.geometry.start == () and layout(s3).start_area is None


def test_a_toml_names_the_layers_relative_to_its_folder(tmp_path):
    doc = _doc()
    msp = doc.modelspace()
    for layer in ("floor", "pillars", "doors", "rooms"):
        doc.layers.add(layer)
    _rect(msp, 0, 0, 10, 6, "floor")
    _rect(msp, 4, 2, 5, 3, "pillars")
    _rect(msp, 9, 2.5, 10, 3.5, "doors")
    _rect(msp, 0.5, 0.5, 3, 5.5, "rooms")
    _rect(msp, 0, 0, 1, 1, "jps-obstacles")  # a layer option not used: left alone
    (tmp_path / "plans").mkdir()
    _save(doc, tmp_path / "plans")
    p = tmp_path / "s.toml"
    p.write_text('humans = 20\nrobots = 1\n[geometry]\nfile = "plans/plan.dxf"\n'
                 'robot_start = [6, 4]\n'
                 '[geometry.dxf]\nwalkable_layer = "floor"\nobstacle_layer = "pillars"\n'
                 'exit_layer = "doors"\nstart_layer = "rooms"\n')
    s = load_scenario(p)
    assert s.safe_locations == ((9.5, 3.0),)
    walk = shapely.from_wkt(s.geometry.walkable)
    assert abs(walk.area - 59.0) <= 1e-12 and len(walk.interiors) == 1
    assert len(s.geometry.start) == 1


def test_arcs_become_chords_within_the_stated_tolerance(tmp_path):
    doc = _doc()
    msp = doc.modelspace()
    # a 4 x 2 room whose right end is a half circle (bulge 1, radius 1) and whose top wall has a
    # notch of a quarter of a circle's arc inwards (bulge < 0)
    b = -math.tan(math.pi / 8)  # a 90° arc, clockwise: inwards from a counter-clockwise room
    msp.add_lwpolyline([(0, 0, 0), (4, 0, 1.0), (4, 2, 0), (3, 2, b), (1, 2, 0), (0, 2, 0)],
                       format="xyb", close=True, dxfattribs={"layer": "walkablearea"})
    msp.add_circle((2, 1), 0.25, dxfattribs={"layer": "jps-obstacles"})
    plan = cad.read(_save(doc, tmp_path))
    walk = shapely.from_wkt(plan.walkable)
    extent = 5.0  # the walkable layer's box: 0..5 x 0..2 (the half circle reaches x = 5)
    tol = cad.CHORD_TOLERANCE * extent
    # the notch's arc: chord 2, 90°: radius √2, centre (2, 3) (above the wall)
    r2 = math.sqrt(2)
    seg = r2 ** 2 / 2 * (math.pi / 2 - 1)  # the circular segment it cuts out
    exact = 8 + math.pi / 2 - seg - math.pi * 0.25 ** 2
    # between an arc and its chords lies at most (sagitta) x (arc length)
    arcs = math.pi * 1.0 + 2 * math.pi * 0.25 + r2 * math.pi / 2
    assert 0 < abs(exact - walk.area) <= tol * arcs, (walk.area, exact, tol * arcs)
    ring = np.asarray(walk.exterior.coords)
    half = ring[ring[:, 0] > 4 + 1e-9]
    assert len(half) >= 8
    np.testing.assert_allclose(np.hypot(half[:, 0] - 4, half[:, 1] - 1), 1.0, atol=1e-12)
    # ezdxf's own arc of that bulge has the same centre and radius
    from ezdxf.math import bulge_to_arc

    centre, _, _, radius = bulge_to_arc((3, 2), (1, 2), b)
    notch = ring[(ring[:, 1] < 2 - 1e-9) & (ring[:, 0] > 1 + 1e-9) & (ring[:, 0] < 3 - 1e-9)]
    assert len(notch) >= 2 and abs(radius - r2) < 1e-12
    np.testing.assert_allclose(np.hypot(notch[:, 0] - centre.x, notch[:, 1] - centre.y), r2,
                               atol=1e-12)
    # the chords stray from the arcs by at most the tolerance: their midpoints' distance
    for pts, c, r in ((half, (4, 1), 1.0), (notch, (centre.x, centre.y), r2)):
        mid = 0.5 * (pts[1:] + pts[:-1])
        sag = r - np.hypot(mid[:, 0] - c[0], mid[:, 1] - c[1])
        assert np.all(sag <= tol + 1e-12) and np.all(sag > 0), (sag.max(), tol)
    hole = np.asarray(walk.interiors[0].coords)
    np.testing.assert_allclose(np.hypot(hole[:, 0] - 2, hole[:, 1] - 1), 0.25, atol=1e-12)


def test_blocks_are_expanded_and_hidden_layers_left_out(tmp_path):
    doc = _doc()
    msp = doc.modelspace()
    _rect(msp, 0, 0, 10, 10, "walkablearea")
    blk = doc.blocks.new("PILLAR")
    blk.add_lwpolyline([(0, 0), (1, 0), (1, 1), (0, 1)], close=True)  # layer 0: the INSERT's
    msp.add_blockref("PILLAR", (3, 3), dxfattribs={"layer": "jps-obstacles"})
    msp.add_blockref("PILLAR", (6, 6), dxfattribs={"layer": "jps-obstacles", "xscale": 2,
                                                    "yscale": 2})
    doc.layers.add("jps-exits-hidden").off()
    _rect(msp, 9, 9, 9.5, 9.5, "jps-exits-hidden")  # off: not an exit
    _rect(msp, 0, 4, 0.5, 5, "jps-exits")
    msp.add_text("lobby", dxfattribs={"layer": "walkablearea"})  # annotation: ignored
    plan = cad.read(_save(doc, tmp_path))
    walk = shapely.from_wkt(plan.walkable)
    assert abs(walk.area - (100 - 1 - 4)) <= 1e-12 and len(walk.interiors) == 2
    assert plan.exits == ((0.25, 4.5),)


def test_old_polylines_and_mirrored_drawings(tmp_path):
    doc = _doc()
    msp = doc.modelspace()
    # a POLYLINE (the pre-2000 entity) room, a bulge on its last segment: a half circle
    msp.add_polyline2d([(0, 0, 0, 0, 0), (8, 0, 0, 0, 0), (8, 4, 0, 0, 0), (0, 4, 0, 0, 1.0)],
                       format="xyseb", close=True, dxfattribs={"layer": "walkablearea"})
    # a pillar drawn mirrored (extrusion -z): its object x runs the other way in the world
    msp.add_lwpolyline([(-3, 1), (-2, 1), (-2, 2), (-3, 2)], close=True,
                       dxfattribs={"layer": "jps-obstacles", "extrusion": (0, 0, -1)})
    _rect(msp, 7, 1, 8, 3, "jps-exits")
    plan = cad.read(_save(doc, tmp_path))
    walk = shapely.from_wkt(plan.walkable)
    hole = Polygon(walk.interiors[0])
    np.testing.assert_allclose(hole.bounds, (2, 1, 3, 2), atol=1e-12)
    assert walk.bounds[0] < -1.99 and abs(walk.bounds[0] + 2) < 1e-12  # the half circle, r = 2
    tol = cad.CHORD_TOLERANCE * 10.0
    assert abs(walk.area - (32 + 2 * math.pi - 1)) <= tol * 2 * math.pi


def test_a_sweep_of_a_drawing_takes_its_exits(tmp_path):
    from taichi_evac.study.grid import load_sweep

    p = tmp_path / "sweep.toml"
    p.write_text(f'name = "dxf"\nseeds = 1\n[base]\nhumans = 20\n[base.geometry]\n'
                 f'file = "{DXF / "ISO-Bottleneck.dxf"}"\n[axes]\nrobots = [1, 2]\n')
    sw = load_sweep(p)
    assert [c.scenario.robots for c in sw.cells] == [1, 2]
    assert all(c.scenario.safe_locations == cad.read(DXF / "ISO-Bottleneck.dxf").exits
               for c in sw.cells)
    assert all(len(c.scenario.geometry.start) == 1 for c in sw.cells)


def test_overlapping_walkable_polygons_are_united(tmp_path):
    doc = _doc()
    msp = doc.modelspace()
    _rect(msp, 0, 0, 6, 4, "walkablearea")
    _rect(msp, 4, 0, 10, 4, "jps-walkablearea-east")  # overlaps the first by 2 x 4
    _rect(msp, 5, 1, 7, 3, "jps-obstacles")
    _rect(msp, 6.5, 2, 8, 3.5, "jps-obstacles")  # overlaps the other obstacle
    plan = cad.read(_save(doc, tmp_path))
    walk = shapely.from_wkt(plan.walkable)
    assert abs(walk.area - (40 - 4 - 1.5 * 1.5 + 0.5 * 1)) <= 1e-12
    assert plan.layers["walkable_layer"] == ("jps-walkablearea-east", "walkablearea")


def _error(tmp_path, build, dxf=None, **kw) -> str:
    doc = _doc()
    build(doc, doc.modelspace())
    p = _save(doc, tmp_path)
    g = {"file": str(p)}
    if dxf is not None:
        g["dxf"] = dxf
    with pytest.raises(ConfigError) as e:
        scenario_from_dict({"geometry": g, "humans": 5, "robots": 1, **kw})
    msg = str(e.value)
    assert "\n" not in msg, msg
    return msg


def test_bad_drawings_get_one_line_errors_naming_the_layer(tmp_path):
    def room(doc, msp):
        _rect(msp, 0, 0, 10, 10, "walkablearea")
        _rect(msp, 9, 4, 10, 5, "jps-exits")

    msg = _error(tmp_path, room, dxf={"walkable_layer": "floor"})
    assert msg.startswith("geometry.file: plan.dxf has no visible layer 'floor' "
                          "(dxf.walkable_layer)") and "walkablearea" in msg
    msg = _error(tmp_path, room, dxf={"obstacle_layer": "pillars"})
    assert "no visible layer 'pillars' (dxf.obstacle_layer)" in msg
    msg = _error(tmp_path, lambda d, m: _rect(m, 9, 4, 10, 5, "jps-exits"))
    assert msg.startswith("geometry.file: plan.dxf has no closed polyline on a visible layer "
                          "'walkablearea'"), msg

    def open_polyline(doc, msp):
        msp.add_lwpolyline([(0, 0), (10, 0), (10, 10), (0, 10)],
                           dxfattribs={"layer": "walkablearea"})
    msg = _error(tmp_path, open_polyline)
    assert re.match(r"geometry\.file: plan\.dxf layer 'walkablearea': LWPOLYLINE \w+ is not "
                    r"closed", msg), msg

    def lines(doc, msp):
        room(doc, msp)
        msp.add_line((2, 2), (3, 3), dxfattribs={"layer": "jps-obstacles"})
    msg = _error(tmp_path, lines)
    assert re.match(r"geometry\.file: plan\.dxf layer 'jps-obstacles': LINE \w+: a LINE is not "
                    r"supported on a plan layer", msg), msg

    def two_rooms(doc, msp):
        room(doc, msp)
        _rect(msp, 20, 0, 30, 10, "walkablearea")
    msg = _error(tmp_path, two_rooms)
    assert "layer 'walkablearea': its polygons form 2 separate areas" in msg, msg

    def cut(doc, msp):
        room(doc, msp)
        _rect(msp, 4, -1, 5, 11, "jps-obstacles")
    msg = _error(tmp_path, cut)
    assert "layer 'jps-obstacles': the obstacles cut the walkable area into 2 pieces" in msg

    def bow_tie(doc, msp):
        room(doc, msp)
        msp.add_lwpolyline([(2, 2), (4, 4), (4, 2), (2, 4)], close=True,
                           dxfattribs={"layer": "jps-obstacles"})
    msg = _error(tmp_path, bow_tie)
    assert re.search(r"layer 'jps-obstacles': LWPOLYLINE \w+ is not a simple polygon", msg), msg

    def exit_outside(doc, msp):
        _rect(msp, 0, 0, 10, 10, "walkablearea")
        _rect(msp, 12, 4, 13, 5, "jps-exits")
    msg = _error(tmp_path, exit_outside)
    assert re.search(r"layer 'jps-exits': exit 0 \(LWPOLYLINE \w+\)'s centroid \(12\.5, 4\.5\) "
                     r"lies outside the walkable area", msg), msg

    def no_exit(doc, msp):
        _rect(msp, 0, 0, 10, 10, "walkablearea")
    msg = _error(tmp_path, no_exit)
    assert msg.startswith("safe_locations: plan.dxf has no exit on a layer 'jps-exits'"), msg
    assert scenario_from_dict({"geometry": {"file": str(tmp_path / "plan.dxf")},
                               "safe_locations": [[5, 5]], "humans": 5, "robots": 1})

    def ambiguous(doc, msp):
        room(doc, msp)
        _rect(msp, 2, 2, 3, 3, "jps-exits-obstacles")
    msg = _error(tmp_path, ambiguous, dxf={"obstacle_layer": "obstacles"})
    assert "layer 'jps-exits-obstacles' matches dxf.obstacle_layer 'obstacles' and " \
           "dxf.exit_layer 'jps-exits'" in msg, msg

    def start_outside(doc, msp):
        room(doc, msp)
        _rect(msp, 20, 0, 22, 2, "jps-distributions")
    assert "layer 'jps-distributions': start area 0" in _error(tmp_path, start_outside)
    assert _error(tmp_path, room, dxf={"exit": "doors"}).startswith(
        "geometry.dxf.exit: unknown key; allowed: walkable_layer, ")
    (tmp_path / "junk.dxf").write_text("not a drawing\n")
    with pytest.raises(ConfigError, match=r"^geometry\.file: junk\.dxf is not a readable DXF"):
        scenario_from_dict({"geometry": {"file": str(tmp_path / "junk.dxf")}})
    with pytest.raises(ConfigError, match=r"^geometry\.dxf: the DXF layer names go with a "):
        scenario_from_dict({"geometry": {"walkable": "POLYGON ((0 0, 1 0, 1 1, 0 1, 0 0))",
                                         "dxf": {"exit_layer": "x"}}, "safe_locations": [[.5, .5]]})


def test_gallery_s_stray_entities_are_refused_by_name():
    with pytest.raises(ConfigError) as e:
        scenario_from_dict({"geometry": {"file": str(DXF / "Gallery.dxf")}})
    msg = str(e.value)
    assert re.match(r"geometry\.file: Gallery\.dxf layer 'jps-walkablearea': (LWPOLYLINE|LINE) "
                    r"\w+", msg) and "\n" not in msg, msg


def test_start_areas_from_the_toml(tmp_path):
    base = {"geometry": {"walkable": "POLYGON ((0 0, 20 0, 20 10, 0 10, 0 0))"},
            "safe_locations": [[19, 5]], "robots": 1}
    with pytest.raises(ConfigError, match=r"^geometry\.start\[1\]: lies outside the walkable"):
        scenario_from_dict({**base, "geometry": {**base["geometry"], "start": [
            "POLYGON ((1 1, 3 1, 3 3, 1 3, 1 1))", "POLYGON ((30 1, 33 1, 33 3, 30 1))"]}})
    with pytest.raises(ConfigError, match=r"^geometry\.start\[0\]: expected a WKT POLYGON"):
        scenario_from_dict({**base, "geometry": {**base["geometry"], "start": [3]}})
    # two small rooms hold fewer humans than the whole plan
    tiny = {**base["geometry"], "start": ["POLYGON ((1 1, 1.4 1, 1.4 1.4, 1 1.4, 1 1))"]}
    with pytest.raises(ConfigError, match=r"^humans: 500 humans do not fit in the start areas "):
        scenario_from_dict({**base, "geometry": tiny, "humans": 500})
    s = scenario_from_dict({**base, "geometry": {**base["geometry"], "start": [
        "POLYGON ((1 1, 3 1, 3 3, 1 3, 1 1))", "POLYGON ((10 6, 12 6, 12 9, 10 9, 10 6))"]},
        "humans": 200})
    p = layout(s).to_plan(initial_run(s, 3, 0)["human_pos"])
    a = (p[:, 0] > 1) & (p[:, 0] < 3) & (p[:, 1] > 1) & (p[:, 1] < 3)
    b = (p[:, 0] > 10) & (p[:, 0] < 12) & (p[:, 1] > 6) & (p[:, 1] < 9)
    assert np.all(a | b) and 0.2 < a.mean() < 0.6  # uniform over the union: 4 m² and 6 m²
    from taichi_evac.config import scenario_to_dict

    assert scenario_from_dict(scenario_to_dict(s)) == s
    assert "start" not in scenario_to_dict(scenario_from_dict({**base, "humans": 5}))["geometry"]


def test_a_large_drawing_loads_in_seconds_and_is_simplified(tmp_path):
    doc = _doc()
    msp = doc.modelspace()
    n = 6000  # a 40 m room with a wavy wall: far more vertices than budget.PLAN_VERTICES
    t = np.linspace(0.0, 40.0, n)
    wall = [(0.0, 0.0), (40.0, 0.0)] + [(float(x), 20.0 + 0.3 * math.sin(x)) for x in t[::-1]]
    msp.add_lwpolyline(wall, close=True, dxfattribs={"layer": "walkablearea"})
    for k in range(40):  # pillars drawn as circles
        msp.add_circle((3.0 + 0.9 * k, 10.0), 0.2, dxfattribs={"layer": "jps-obstacles"})
    _rect(msp, 39, 9, 40, 11, "jps-exits")
    p = _save(doc, tmp_path)
    t0 = time.perf_counter()
    s = scenario_from_dict({"geometry": {"file": str(p)}, "humans": 50, "robots": 1, "grid": 30})
    lay = Layout(s.geometry, s.safe_locations, s.grid)
    took = time.perf_counter() - t0
    plan = cad.read(p)
    assert plan.vertices > budget.PLAN_VERTICES
    assert shapely.get_num_coordinates(shapely.from_wkt(lay.wkt)) < plan.vertices  # simplified
    assert took < 20.0, took
    print(f"{plan.vertices} vertices -> {shapely.get_num_coordinates(shapely.from_wkt(lay.wkt))} "
          f"in {took:.2f} s")


def test_cli_run_on_an_iso_drawing():
    p = subprocess.run([sys.executable, "-m", "taichi_evac.cli", "run", "--geometry",
                        str(DXF / "ISO-Corner.dxf"), "--T", "2", "--humans", "20", "--robots", "2",
                        "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["scenario"]["safe_locations"] == [[11.0, 11.65]]
    assert len(out["scenario"]["geometry"]["start"]) == 1
    assert 0.0 <= out["evacuation_rate"][0] <= 1.0

