"""Plans from CAD: the layers of a DXF drawing -> the walkable polygon, the exits and the start
areas of a plan (``[geometry] file = "plan.dxf"``, ``taichi-evac run --geometry plan.dxf``).

The layers follow the conventions of JuPedSim's DXF converter (``scripts/dxf2wkt.py`` of
PedestrianDynamics/jupedsim, the layers its web-based editor reads):

* ``walkablearea``: closed polylines whose union is the walkable area;
* ``jps-obstacles``: closed polylines and circles, subtracted from it (they may touch or cross
  its walls, and each other);
* ``jps-exits``: one closed polyline per exit; the model's safe locations are points, so each
  exit becomes its polygon's centroid (which must lie in the walkable area);
* ``jps-distributions``: the start areas, kept as polygons (``Geometry.start``): the humans start
  uniformly over their union (within the walkable area).

As in the converter, an entity is on a layer option when the option's name is part of its
layer's name (``walkablearea`` takes ``jps-walkablearea`` and ``walkablearea-2`` too; here
without regard to case), and layers that are off or frozen are left out. Coordinates stay in the
drawing's units (``$INSUNITS`` is not applied: drawings often declare units their coordinates
do not use), so ``length_unit`` and ``safe_locations`` are in those units too.

Entities on those four layers: LWPOLYLINE and 2D/3D POLYLINE (closed: the closed flag, or a last
vertex on the first), CIRCLE, and INSERT (its block's entities; those on layer ``0`` take the
INSERT's layer). Arcs, the bulges of polyline segments and circles, become chords that stray from
the arc by at most CHORD_TOLERANCE times the larger extent of the walkable layer's vertices.
Annotation (text, dimensions, images, points) is ignored; any other entity there is refused in
one line that names the layer, the entity and its handle. Entities on other layers are ignored.
Pieces of the walkable area smaller than the chord tolerance squared (slivers that rounding
leaves where an obstacle is drawn along a wall) are dropped.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional, Tuple

import numpy as np

#: the layer options (``[geometry.dxf]`` keys) and their defaults: JuPedSim's layer names
LAYERS = {"walkable_layer": "walkablearea", "obstacle_layer": "jps-obstacles",
          "exit_layer": "jps-exits", "start_layer": "jps-distributions"}
#: the largest distance between an arc and its chords, as a fraction of the walkable layer's
#: larger extent: 4 mm on a 40 m plan, well under the grid's cells (1.3 m at G = 30)
CHORD_TOLERANCE = 1e-4
#: entities that draw no area: skipped on every layer
ANNOTATION = frozenset({"TEXT", "MTEXT", "ATTDEF", "ATTRIB", "DIMENSION", "ARC_DIMENSION",
                        "LARGE_RADIAL_DIMENSION", "LEADER", "MLEADER", "MULTILEADER", "TOLERANCE",
                        "IMAGE", "WIPEOUT", "POINT", "VIEWPORT", "XLINE", "RAY"})
#: two polyline vertices this close (drawing units) are one: the converter's closing test
CLOSE_TOL = 1e-6


class CadError(ValueError):
    """A DXF plan is not usable; the message is one line naming the key, the layer and the
    entity."""


@dataclass(frozen=True)
class CadPlan:
    """What a DXF drawing gives a plan (drawing units).

    walkable   WKT POLYGON: the walkable layer's union less the obstacles (holes allowed)
    exits      ((x, y), ...): each exit polygon's centroid, in the drawing's order
    start      (WKT POLYGON, ...): the start areas, in the drawing's order
    layers     the option -> the visible layers it took (``[]`` for none)
    vertices   the walkable polygon's vertex count (a plan over budget.PLAN_VERTICES is
               simplified when its Layout is built)"""

    walkable: str
    exits: Tuple[Tuple[float, float], ...]
    start: Tuple[str, ...]
    layers: Mapping[str, Tuple[str, ...]]
    vertices: int


def layer_options(value, key: str = "geometry.dxf") -> dict:
    """The ``[geometry.dxf]`` table over the defaults (LAYERS); one-line errors name the key."""
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise CadError(f"{key}: expected a table of {', '.join(LAYERS)}, got {value!r}")
    out = dict(LAYERS)
    for k, v in value.items():
        if k not in LAYERS:
            raise CadError(f"{key}.{k}: unknown key; allowed: {', '.join(LAYERS)}")
        if not isinstance(v, str) or not v.strip():
            raise CadError(f"{key}.{k}: expected a layer name (a non-empty string), got {v!r}")
        out[k] = v.strip()
    return out


def read(path, layers: Optional[Mapping] = None, key: str = "geometry.file") -> CadPlan:
    """The plan of the DXF file ``path`` (:class:`CadPlan`), from the layers named by
    ``layers`` (``[geometry.dxf]``, :func:`layer_options`). Cached on the file's path, size and
    modification time: a sweep's cells read each file once."""
    opts = layer_options(layers, key.rsplit(".", 1)[0] + ".dxf")
    p = Path(path).expanduser().resolve()
    if not p.is_file():
        raise CadError(f"{key}: no such file {str(p)!r}")
    st = p.stat()
    return _read(str(p), st.st_size, st.st_mtime_ns, tuple(sorted(opts.items())), key,
                 tuple(sorted((layers or {}).keys())))


@functools.lru_cache(maxsize=16)
def _read(path: str, size: int, mtime: int, opts: tuple, key: str, given: tuple) -> CadPlan:
    import ezdxf
    import shapely
    import shapely.validation
    from shapely.geometry import Polygon

    opts = {k: dict(opts)[k] for k in LAYERS}  # in LAYERS' order, for the messages
    name = Path(path).name
    try:
        doc = ezdxf.readfile(path)
    except (OSError, ezdxf.DXFError) as e:
        raise CadError(f"{key}: {name} is not a readable DXF file "
                       f"({str(e).splitlines()[0][:80] if str(e) else type(e).__name__})") from None
    hidden = {lay.dxf.name.lower() for lay in doc.layers if lay.is_off() or lay.is_frozen()}
    visible = [lay.dxf.name for lay in doc.layers if lay.dxf.name.lower() not in hidden]

    def option_of(layer: str) -> Optional[str]:
        hits = [o for o, n in opts.items() if n.lower() in layer.lower()]
        if len(hits) > 1:
            raise CadError(f"{key}: {name} layer {layer!r} matches "
                           + " and ".join(f"dxf.{o} {opts[o]!r}" for o in hits)
                           + "; give the layer options names that tell them apart")
        return hits[0] if hits else None

    # the entities of the four layers, INSERTs expanded, in the drawing's order
    found = {o: [] for o in opts}
    taken = {o: set() for o in opts}

    def visit(entity, layer: str, depth: int = 0):
        if layer.lower() in hidden:
            return
        kind = entity.dxftype()
        if kind == "INSERT":
            if depth > 16:
                raise CadError(f"{key}: {name} layer {layer!r}: INSERT {entity.dxf.handle} nests "
                               "blocks more than 16 deep")
            for sub in entity.virtual_entities():
                sl = sub.dxf.get("layer", "0")
                visit(sub, layer if sl == "0" else sl, depth + 1)
            return
        o = option_of(layer)
        if o is None or kind in ANNOTATION:
            return
        found[o].append((entity, layer))
        taken[o].add(layer)

    for e in doc.modelspace():
        visit(e, e.dxf.get("layer", "0"))

    for o in opts:
        if o in given and not found[o] and not any(opts[o].lower() in v.lower() for v in visible):
            raise CadError(f"{key}: {name} has no visible layer {opts[o]!r} (dxf.{o}); its "
                           f"visible layers: {', '.join(visible)}")
    if not found["walkable_layer"]:
        raise CadError(f"{key}: {name} has no closed polyline on a visible layer "
                       f"{opts['walkable_layer']!r} (dxf.walkable_layer, the walkable area); its "
                       f"visible layers: {', '.join(visible)}")

    extent = _extent(found["walkable_layer"])
    if not extent > 0:
        raise CadError(f"{key}: {name} layer {found['walkable_layer'][0][1]!r}: the walkable "
                       "area's polylines enclose no area")
    tol = CHORD_TOLERANCE * extent

    def polygons(o: str):
        out = []
        for entity, layer in found[o]:
            ring = _ring(entity, layer, tol, key, name)
            where = f"{key}: {name} layer {layer!r}: {entity.dxftype()} {entity.dxf.handle}"
            if len(np.unique(ring, axis=0)) < 3:
                raise CadError(f"{where} encloses no area (fewer than 3 distinct vertices)")
            poly = Polygon(ring)
            if not poly.is_valid:
                why = shapely.validation.explain_validity(poly)
                raise CadError(f"{where} is not a simple polygon ({why})")
            if not poly.area > 0:
                raise CadError(f"{where} encloses no area")
            out.append((poly, entity, layer))
        return out

    def unslivered(g):
        # pieces smaller than tol² are rounding's slivers (an obstacle drawn along a wall)
        if isinstance(g, Polygon) or not hasattr(g, "geoms"):
            return g
        parts = [p for p in g.geoms if isinstance(p, Polygon) and p.area > tol * tol]
        return parts[0] if len(parts) == 1 else g

    walk_parts = polygons("walkable_layer")
    walk = unslivered(shapely.union_all([p for p, _, _ in walk_parts]))
    if not isinstance(walk, Polygon):
        n = len(getattr(walk, "geoms", ()))
        raise CadError(f"{key}: {name} layer {walk_parts[0][2]!r}: its polygons form {n} "
                       "separate areas; the walkable area must be one connected area")
    obstacles = polygons("obstacle_layer")
    if obstacles:
        walk = unslivered(walk.difference(shapely.union_all([p for p, _, _ in obstacles])))
        if walk.is_empty:
            raise CadError(f"{key}: {name} layer {obstacles[0][2]!r}: the obstacles cover the "
                           "whole walkable area")
        if not isinstance(walk, Polygon):
            areas = ", ".join(f"{g.area:.3g}" for g in sorted(walk.geoms, key=lambda g: -g.area))
            raise CadError(f"{key}: {name} layer {obstacles[0][2]!r}: the obstacles cut the "
                           f"walkable area into {len(walk.geoms)} pieces (areas {areas}); every "
                           "part must be connected")
    walk = shapely.normalize(walk)  # a canonical ring order and start: the same file, the same WKT
    exits = []
    for poly, entity, layer in polygons("exit_layer"):
        c = poly.centroid
        if not walk.covers(c):
            raise CadError(f"{key}: {name} layer {layer!r}: exit {len(exits)} ({entity.dxftype()} "
                           f"{entity.dxf.handle})'s centroid ({c.x:.6g}, {c.y:.6g}) lies outside "
                           "the walkable area")
        exits.append((float(c.x), float(c.y)))
    start = []
    for poly, entity, layer in polygons("start_layer"):
        if not poly.intersection(walk).area > 0:
            raise CadError(f"{key}: {name} layer {layer!r}: start area {len(start)} "
                           f"({entity.dxftype()} {entity.dxf.handle}) lies outside the walkable "
                           "area")
        start.append(shapely.to_wkt(poly, rounding_precision=-1))
    return CadPlan(walkable=shapely.to_wkt(walk, rounding_precision=-1), exits=tuple(exits),
                   start=tuple(start),
                   layers={o: tuple(sorted(taken[o])) for o in opts},
                   vertices=int(shapely.get_num_coordinates(walk)))


def _extent(items) -> float:
    """The larger side of the bounding box of the entities' vertices and circles (WCS)."""
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for entity, _ in items:
        for x, y in _control_points(entity):
            lo, hi = np.minimum(lo, (x, y)), np.maximum(hi, (x, y))
    return float(np.max(hi - lo)) if np.all(np.isfinite(lo)) else 0.0


def _control_points(entity):
    kind = entity.dxftype()
    if kind == "CIRCLE":
        c, r = entity.dxf.center, entity.dxf.radius
        pts = [(c[0] - r, c[1] - r), (c[0] + r, c[1] + r)]
    elif kind == "LWPOLYLINE":
        pts = [(p[0], p[1]) for p in entity.get_points("xy")]
    elif kind == "POLYLINE" and (entity.is_2d_polyline or entity.is_3d_polyline):
        pts = [(v.dxf.location[0], v.dxf.location[1]) for v in entity.vertices]
    else:
        return []
    return _to_wcs(entity, pts)


def _to_wcs(entity, pts):
    """Points of an entity's object coordinate system (LWPOLYLINE, 2D POLYLINE, CIRCLE) in world
    coordinates: a drawing mirrored in CAD has its extrusion (0, 0, -1)."""
    if entity.dxftype() == "POLYLINE" and entity.is_3d_polyline:
        return pts
    ocs = entity.ocs()
    if not ocs.transform:
        return pts
    return [(v.x, v.y) for v in ocs.points_to_wcs([(x, y, 0.0) for x, y in pts])]


def _ring(entity, layer: str, tol: float, key: str, name: str) -> np.ndarray:
    """The closed ring (K, 2) (WCS, not repeating its first vertex) of a supported entity;
    a one-line CadError naming the layer and the entity for any other."""
    kind = entity.dxftype()
    where = f"{key}: {name} layer {layer!r}: {kind} {entity.dxf.handle}"
    if kind == "CIRCLE":
        r = float(entity.dxf.radius)
        if not r > 0:
            raise CadError(f"{where} has radius {r:g}")
        n = max(8, _chords(2 * math.pi, r, tol))
        a = 2 * math.pi * np.arange(n) / n
        c = entity.dxf.center
        return np.asarray(_to_wcs(entity, list(zip(c[0] + r * np.cos(a), c[1] + r * np.sin(a)))))
    if kind == "LWPOLYLINE":
        xyb = [(p[0], p[1], p[2]) for p in entity.get_points("xyb")]
        closed = bool(entity.closed)
    elif kind == "POLYLINE" and (entity.is_2d_polyline or entity.is_3d_polyline):
        bulge = entity.is_2d_polyline
        xyb = [(v.dxf.location[0], v.dxf.location[1], v.dxf.get("bulge", 0.0) if bulge else 0.0)
               for v in entity.vertices]
        closed = bool(entity.is_closed)
    else:
        what = f"a {kind}" if kind != "POLYLINE" else "a POLYLINE mesh or polyface"
        raise CadError(f"{where}: {what} is not supported on a plan layer (closed LWPOLYLINE, "
                       "POLYLINE or CIRCLE only); draw the area as one closed polyline")
    if len(xyb) >= 2 and math.dist(xyb[0][:2], xyb[-1][:2]) <= CLOSE_TOL:
        xyb, closed = xyb[:-1], True  # closed by its last vertex: the converter's test too
    if not closed:
        raise CadError(f"{where} is not closed; a plan's areas are closed polylines")
    if len(xyb) < 3 and not any(b for _, _, b in xyb):
        raise CadError(f"{where} has {len(xyb)} vertices; a closed area needs at least 3")
    out = []
    for k, (x, y, b) in enumerate(xyb):
        out.append((x, y))
        if b:  # the segment to the next vertex is an arc: its inner points
            x1, y1 = xyb[(k + 1) % len(xyb)][:2]
            out.extend(_bulge_points((x, y), (x1, y1), float(b), tol))
    return np.asarray(_to_wcs(entity, out), float)


def _chords(angle: float, radius: float, tol: float) -> int:
    """How many equal chords cut an arc of `angle` (rad) and `radius` so that none strays
    from it by more than `tol` (the sagitta r (1 - cos(φ/2)) of a chord over the angle φ)."""
    if radius <= tol:
        return 1
    step = 2 * math.acos(1 - tol / radius)
    return max(1, math.ceil(abs(angle) / step))


def _bulge_points(p0, p1, bulge: float, tol: float):
    """The inner points of the arc from p0 to p1 of a polyline segment's bulge b = tan(θ/4),
    θ its included angle (counter-clockwise for b > 0): centre m + (1 - b²)/(4b) · n, n the
    chord's left normal (p1 - p0 turned by 90°), radius |c|(1 + b²)/(4|b|)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    chord = float(np.hypot(*d))
    if chord == 0.0:
        return []
    theta = 4 * math.atan(bulge)
    center = 0.5 * (p0 + p1) + (1 - bulge * bulge) / (4 * bulge) * np.array([-d[1], d[0]])
    radius = chord * (1 + bulge * bulge) / (4 * abs(bulge))
    n = _chords(theta, radius, tol)
    a0 = math.atan2(p0[1] - center[1], p0[0] - center[0])
    a = a0 + theta * np.arange(1, n) / n
    return list(zip(center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)))
