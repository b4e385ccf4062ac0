"""The plan's route graph (taichi_evac/routegraph.py): rooms, doors and corridor ends found on the
shipped plans and on generated ones, the routes' lengths against the Layout's geodesic distances,
and the drawing."""
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from taichi_evac.geometry import Geometry, Layout
from taichi_evac.routegraph import route_graph

PLANS = Path(__file__).parents[1] / "configs" / "plans"
BUILDING_EXITS = [[1.5, 7.0], [38.5, 7.0]]


def _wkt(name: str) -> str:
    return (PLANS / name).read_text()


def _doors(g):
    return sorted(g.doors(), key=lambda d: tuple(d.position))


def test_building_has_five_rooms_and_four_doors():
    """configs/plans/building.wkt: room A split by its partition (the 4 m gap at x 8..9, y 10..14),
    the corridor 16..24 x 5..8 (3 m wide, a door at each end) and room B split by its partition
    (the gap at x 31..32, y 0..4): 5 rooms joined in a row by 4 decision points; the 1 m pillars
    are neither doors nor rooms."""
    g = route_graph(_wkt("building.wkt"), BUILDING_EXITS)
    assert len(g.rooms) == 5, [r.polygon.bounds for r in g.rooms]
    assert len(g.pillars) == 4
    doors = _doors(g)
    want = [((8.5, 12.0), 4.0, "door"), ((16.0, 6.5), 3.0, "corridor-end"),
            ((24.0, 6.5), 3.0, "corridor-end"), ((31.5, 2.0), 4.0, "door")]
    assert len(doors) == len(want), [(d.kind, d.position) for d in doors]
    for d, (pos, width, kind) in zip(doors, want):
        assert d.kind == kind
        assert np.linalg.norm(d.position - pos) < 0.5, (kind, d.position, pos)
        assert abs(d.width - width) < 0.1, (kind, d.width, width)
        assert len(d.rooms) == 2 and d.rooms[0] != d.rooms[1]
    # the rooms in a row: A west, A east, corridor, B west, B east
    order = [g.room_at(p) for p in ([4, 4], [12, 7], [20, 6.5], [28, 7], [36, 7])]
    assert sorted(order) == list(range(5))
    assert g.rooms[order[2]].kind == "corridor"
    assert [g.rooms[k].kind for k in order].count("corridor") == 1
    chain = [tuple(sorted((order[i], order[i + 1]))) for i in range(4)]
    assert [tuple(d.rooms) for d in doors] == chain
    assert sum(r.polygon.area for r in g.rooms) == pytest.approx(
        shapely.from_wkt(_wkt("building.wkt")).area, rel=1e-6)
    # the routes: from room A west to the far exit through all four, in order
    r = g.route(order[0], 1)
    assert r.points[:4] == tuple(d.id for d in doors)
    assert r.rooms == tuple(order)
    assert g.exit_rooms == (order[0], order[4])
    assert g.route(order[0], 0).points == () and g.route(order[0], 0).rooms == (order[0],)


@pytest.mark.parametrize("angle", [13.0, 137.0])
def test_the_building_turned(angle):
    """The same rooms and doors with the building turned about 0 (no wall along an axis)."""
    import shapely.affinity

    th = np.radians(angle)
    turn = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    plan = shapely.affinity.rotate(shapely.from_wkt(_wkt("building.wkt")), angle, origin=(0, 0))
    g = route_graph(plan, [turn @ e for e in BUILDING_EXITS])
    assert len(g.rooms) == 5 and [r.kind for r in g.rooms].count("corridor") == 1
    doors = sorted(g.doors(), key=lambda d: (turn.T @ d.position)[0])
    assert [d.kind for d in doors] == ["door", "corridor-end", "corridor-end", "door"]
    for d, pos, width in zip(doors, ((8.5, 12), (16, 6.5), (24, 6.5), (31.5, 2)), (4, 3, 3, 4)):
        assert np.linalg.norm(turn.T @ d.position - pos) < 0.5 and abs(d.width - width) < 0.1


def test_l_room_is_one_room_with_its_corner():
    """configs/plans/l-room.wkt, the exit at the end of the far arm: one room, no door, and the
    inner corner (10, 10) that routes from the near arm bend round."""
    g = route_graph(_wkt("l-room.wkt"), [[18.0, 18.0]])
    assert len(g.rooms) == 1 and g.doors() == ()
    corners = [p for p in g.points if p.kind == "corner"]
    assert len(corners) == 1 and np.allclose(corners[0].position, [10.0, 10.0])
    assert corners[0].rooms == (0,) and (0, corners[0].id) in g.edges
    r = g.route(0, 0)
    assert r.length == pytest.approx(np.linalg.norm(g.rooms[0].centre - [18.0, 18.0]))


def _row(k: int, side=6.0, wall=0.3, widths=(1.0,), ys=(1.0, 3.5, 2.2)):
    """k square rooms in a row, walls `wall` thick, each pair joined by a door (width and height
    cycling through `widths` and `ys`); the doors' expected centres and widths."""
    parts, doors = [], []
    for i in range(k):
        x = i * (side + wall)
        parts.append(box(x, 0, x + side, side))
        if i < k - 1:
            w, y = widths[i % len(widths)], ys[i % len(ys)]
            parts.append(box(x + side - 1e-9, y, x + side + wall + 1e-9, y + w))
            doors.append(((x + side + wall / 2, y + w / 2), w))
    poly = shapely.union_all(parts).simplify(1e-7)
    return poly, doors


@pytest.mark.parametrize("angle", [0.0, 30.0])
@pytest.mark.parametrize("k,widths", [(2, (1.0,)), (3, (1.0, 1.6)), (5, (0.9, 1.2, 2.0))])
def test_a_row_of_rooms_has_k_rooms_and_k_minus_1_doors(k, widths, angle):
    """k rooms in a row (turned by `angle` degrees about 0): k rooms, k - 1 doors at the doors'
    centres with their widths, and the last room's route through every door."""
    import shapely.affinity

    poly, want = _row(k, widths=widths)
    th = np.radians(angle)
    turn = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    g = route_graph(shapely.affinity.rotate(poly, angle, origin=(0, 0)), [turn @ [0.5, 0.5]])
    assert len(g.rooms) == k
    doors = sorted(g.doors(), key=lambda d: (turn.T @ d.position)[0])
    assert len(doors) == k - 1, [(d.kind, d.position) for d in doors]
    for d, (pos, w) in zip(doors, want):
        assert d.kind == "door"
        assert np.linalg.norm(turn.T @ d.position - pos) < 0.2, (d.position, pos)
        assert abs(d.width - w) < 0.05, (d.width, w)
    last = g.room_at(turn @ [(k - 1) * 6.3 + 3, 3])
    assert g.route(last, 0).points == tuple(d.id for d in reversed(doors))
    assert len(g.route(last, 0).rooms) == k


def test_two_doors_to_the_same_corridor():
    """A room above a corridor 2 wide, the wall between them 0.3 thick with two doors 1 wide:
    two rooms (the room, the corridor) and two doors, both between them."""
    corridor, room = box(0, 0, 12, 2), box(0, 2.3, 12, 8.3)
    d1, d2 = box(2, 1.9, 3, 2.4), box(8, 1.9, 9, 2.4)
    poly = shapely.union_all([corridor, room, d1, d2])
    g = route_graph(poly, [[11.5, 1.0]])
    assert len(g.rooms) == 2
    doors = _doors(g)
    assert len(doors) == 2
    for d, x in zip(doors, (2.5, 8.5)):
        assert np.linalg.norm(d.position - (x, 2.15)) < 0.2, d.position
        assert abs(d.width - 1.0) < 0.05
        assert set(d.rooms) == {0, 1}
    # the route from the room goes through the door nearer the exit
    r = g.route(g.room_at([6, 6]), 0)
    assert doors[1].id in r.points and doors[0].id not in r.points


@pytest.mark.parametrize("pillar", [box(4, 4, 5, 5), box(1.2, 4, 2.2, 5), box(0.6, 2, 1.6, 3)])
def test_a_pillar_is_not_a_door(pillar):
    """A 10 x 10 room with a pillar in the open, 1.2 from a wall, or 0.6 from it: one room."""
    poly = box(0, 0, 10, 10).difference(pillar)
    g = route_graph(poly, [[9.5, 9.5]])
    assert len(g.rooms) == 1 and g.doors() == ()
    assert g.rooms[0].polygon.area == pytest.approx(poly.area)


def test_two_rooms_with_a_pillar_by_the_door():
    """A pillar beside a door does not move the door: two rooms, one door in the wall."""
    poly = shapely.union_all([box(0, 0, 8, 8), box(8.5, 0, 16.5, 8), box(7.9, 3, 8.6, 4.5)])
    poly = poly.difference(box(6, 5, 7, 6))
    g = route_graph(poly, [[16, 0.5]])
    assert len(g.rooms) == 2
    (d,) = g.doors()
    assert np.linalg.norm(d.position - (8.25, 3.75)) < 0.2 and abs(d.width - 1.5) < 0.05


def test_a_cad_bottleneck():
    """JuPedSim's ISO bottleneck drawing (tests/data/dxf): two 10 m rooms joined by a passage
    2 m wide and 10 m long: three rooms, the passage's two ends."""
    pytest.importorskip("ezdxf")
    from taichi_evac import cad

    plan = cad.read(Path(__file__).parent / "data" / "dxf" / "ISO-Bottleneck.dxf")
    g = route_graph(plan.walkable, plan.exits)
    assert len(g.rooms) == 3 and [r.kind for r in g.rooms].count("corridor") == 1
    doors = _doors(g)
    assert [d.kind for d in doors] == ["corridor-end"] * 2
    for d, x in zip(doors, (10.0, 20.0)):
        assert np.linalg.norm(d.position - (x, 5.0)) < 0.2 and abs(d.width - 2.0) < 0.05


def test_building_routes_match_the_layout():
    """On the building's Layout (model units, its own route nodes): every room's route length to
    each exit is the Layout's geodesic distance, up to the distance from the room's centre to
    its cell's reference point (the distance is 1-Lipschitz)."""
    geo = Geometry(walkable=_wkt("building.wkt"), length_unit=40.0)
    lay = Layout(geo, BUILDING_EXITS, 40)
    g = route_graph(lay)
    assert len(g.rooms) == 5 and len(g.doors()) == 4
    assert g.unit == 40.0
    G = lay.grid
    for r in g.routes:
        c = g.rooms[r.room].centre
        i, k = np.clip(np.floor(c * G).astype(int), 0, G - 1)
        slack = np.linalg.norm(c - lay.ref_points[i, k]) + 1e-9
        assert abs(r.length - lay.distance[r.exit, i, k]) <= slack, (r.room, r.exit)
        assert r.length == pytest.approx(np.sum(np.linalg.norm(np.diff(r.path, axis=0), axis=1)))
        assert np.allclose(r.path[0], c) and np.allclose(r.path[-1], lay.safe[r.exit])
    doors = _doors(g)
    assert np.linalg.norm(g.to_plan(doors[1].position) - (16.0, 6.5)) < 0.5


def test_unit_square_is_one_room():
    lay = Layout(Geometry(), [[0.5, 0.9]], 16)
    g = route_graph(lay)
    assert len(g.rooms) == 1 and g.points == ()
    assert g.route(0, 0).length == pytest.approx(np.linalg.norm(g.rooms[0].centre - [0.5, 0.9]))


@pytest.mark.parametrize("key,kw,says", [
    ("ratio", dict(ratio=1.0), "> 1"),
    ("plateau", dict(plateau=0.6), "ratio - 1"),
    ("corridor", dict(corridor=0.0), "> 0"),
    ("spacing", dict(spacing=-1.0), "> 0"),
])
def test_bad_parameters_name_the_key(key, kw, says):
    with pytest.raises(ValueError, match=f"{key}: must be .*{says}"):
        route_graph(box(0, 0, 4, 4), [[1, 1]], **kw)


def test_an_exit_outside_is_refused():
    with pytest.raises(ValueError, match=r"safe_locations\[1\]: .* outside"):
        route_graph(box(0, 0, 4, 4), [[1, 1], [5, 5]])


def test_the_drawing_has_an_artist_per_thing(tmp_path):
    from matplotlib.figure import Figure

    from taichi_evac.report.routegraph_figure import draw_route_graph

    g = route_graph(_wkt("building.wkt"), BUILDING_EXITS)
    fig = Figure(figsize=(8, 3))
    ax = fig.add_subplot()
    out = draw_route_graph(ax, g)
    assert out is ax
    by_gid = {}
    for a in ax.get_children():
        if a.get_gid():
            by_gid[a.get_gid()] = by_gid.get(a.get_gid(), 0) + 1
    assert by_gid.get("room") == len(g.rooms)
    assert by_gid.get("door") == len(g.doors())
    assert by_gid.get("edge") == len(g.edges)
    assert by_gid.get("decision-points") == 1  # one scatter of every decision point
    path = tmp_path / "route-graph.png"
    fig.savefig(path, dpi=60)
    assert path.stat().st_size > 1000
