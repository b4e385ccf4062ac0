"""Plans: the walls' kernels against the NumPy reference (nearest edge point, inside test,
crossing check, masked KDE), walls that nothing crosses under forces that jump them in one step,
the geodesic distance field against analytic values and a grid Dijkstra, and whole steps on a
plan for every built-in controller."""
import dataclasses
import math

import numpy as np
import pytest

from conftest import SEEDS, assert_steps_match_reference, close, dtype_of
from taichi_evac import Scenario, Simulator, simulate
from taichi_evac import reference as ref
from taichi_evac.controllers import builtin
from taichi_evac.controllers.paper import cells as paper_cells
from taichi_evac.geometry import Geometry, layout
from taichi_evac.kernels import fields as kf
from taichi_evac.kernels import integrate as ki
from taichi_evac.kernels import walls as kw

# two rooms and a corridor (metres), a pillar in the left room
BUILDING = ("POLYGON ((0 0, 16 0, 16 5, 24 5, 24 0, 40 0, 40 14, 24 14, 24 8, 16 8, 16 14, "
            "0 14, 0 0), (6 6, 8 6, 8 8, 6 8, 6 6))")
L_ROOM = "POLYGON ((0 0, 20 0, 20 10, 10 10, 10 20, 0 20, 0 0))"
CONTROLLERS = builtin()


def _plan(precision="f64", walkable=BUILDING, safe=((38.0, 7.0),), **kw):
    kw.setdefault("robots", 4)
    geometry = kw.pop("geometry", Geometry(walkable=walkable))
    return Scenario(geometry=geometry, safe_locations=safe, precision=precision, **kw)


def _sim(precision, **kw):
    kw.setdefault("humans", 120)
    kw.setdefault("robots", 4)
    return Simulator(_plan(precision, **kw), runs=3, seed=5)


@pytest.mark.parametrize("seed", SEEDS)
def test_nearest_edge_point_and_inside(precision, seed):
    s = _plan(precision)
    sim = Simulator(s, runs=1, seed=0)
    ft = dtype_of(precision)
    lay = layout(s)
    p = np.random.default_rng(seed).random((500, 2)).astype(ft)
    near = np.zeros_like(p)
    dist = np.zeros(len(p), ft)
    inside = np.zeros(len(p), np.int32)
    kw.wall_queries_kernel(p, sim.ws.model.walls, near, dist, inside)
    cand = ref.nearest_on_segments(p, lay.walls.astype(ft))
    d = np.sqrt(np.sum((p[:, None] - cand) ** 2, axis=-1))
    want = cand[np.arange(len(p)), np.argmin(d, axis=1)]
    close(near, want, precision, what=f"nearest seed {seed}")
    close(dist, d.min(axis=1), precision, what=f"distance seed {seed}")
    np.testing.assert_array_equal(inside.astype(bool), ref.inside_walkable(p, lay.walls.astype(ft)))
    # and shapely agrees, away from the boundary
    clear = d.min(axis=1) > 1e-4
    np.testing.assert_array_equal(inside.astype(bool)[clear], lay.contains(p)[clear])


@pytest.mark.parametrize("seed", SEEDS)
def test_crossing_check_under_forces_that_jump_walls(precision, seed):
    """Accelerations of up to ~100 model units/s² move humans several times the corridor's
    width in one step: every move that would cross a wall is stopped in front of it, as in the
    reference, and no human ends outside the walkable area."""
    sim = _sim(precision, humans=300)
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(seed)
    ws.state.human_vel[:] = (rng.standard_normal(ws.state.human_vel.shape)).astype(ws.info.dtype)
    ws.outputs.human_acc[:] = (30 * rng.standard_normal(ws.outputs.human_acc.shape)).astype(ws.info.dtype)
    x0, v0 = ws.state.human_pos.copy(), ws.state.human_vel.copy()
    events = np.zeros(ws.state.human_pos.shape[:2], np.int32)
    viol = np.zeros_like(events)
    ki.move_humans_kernel(ws.model, ws.state, dataclasses.replace(
        ws.outputs, human_events=events, human_violations=viol, speed_peak=np.zeros(ws.info.dims.B, ws.info.dtype),
        ke_sum=np.zeros(ws.info.dims.B, ws.info.dtype)), 0, s.dt)
    lay = layout(s)
    walls = lay.walls.astype(ws.info.dtype)
    stopped = 0
    for b in range(ws.info.dims.B):
        v = v0[b] + ws.info.dtype(s.dt) * ws.outputs.human_acc[b]
        x = x0[b] + ws.info.dtype(s.dt) * v
        assert (~lay.contains(x)).sum() > 30  # the step would take many through a wall
        x, v, hit = ref.stop_at_walls(x0[b], x, v, walls)
        stopped += hit.sum()
        close(ws.state.human_pos[b], x, precision, scale=10, what=f"pos seed {seed}")
        close(ws.state.human_vel[b], v, precision, scale=np.abs(v).max(), what=f"vel seed {seed}")
        assert lay.contains(ws.state.human_pos[b].astype(float)).all()
    assert stopped > 0 and viol.sum() == 0


def test_no_violations_over_whole_runs():
    """Every controller, the building with squares moving among the walls: 0 violations, by the
    simulator's check and by shapely on the final positions."""
    for c in CONTROLLERS:
        s = _plan("f32", humans=150, robots=6, controller=c, setup="dynamic", T=20.0,
                  obstacle=Scenario().obstacle.__class__(count=3, robot_box=0.2),
                  geometry=Geometry(walkable=BUILDING, robot_start=(2.0, 2.0)))
        res = simulate(s, runs=2, seed=1, snapshot_times=[20.0])
        assert res.violations.sum() == 0, c
        lay = layout(s)
        for p in res.snapshots["human_pos"][-1]:
            assert lay.contains(p.astype(float)).all(), c


@pytest.mark.parametrize("seed", SEEDS)
def test_masked_kde_matches_reference_and_keeps_mass(precision, seed):
    sim = _sim(precision, humans=200)
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(seed)
    ws.state.human_vel[:] = (0.1 * rng.standard_normal(ws.state.human_vel.shape)).astype(ws.info.dtype)
    kf.estimate(ws.info, ws.model, ws.state, ws.scratch, ws.outputs)
    lay = layout(s)
    G = s.grid
    for b in range(ws.info.dims.B):
        rho, u = ref.kde(ws.state.human_pos[b], ws.state.human_vel[b], G, s.estimator.bandwidth,
                         s.estimator.velocity_eps, lay.mask)
        close(ws.outputs.rho[b], rho, precision, scale=np.abs(rho).max(), what=f"rho seed {seed}")
        close(ws.outputs.u[b], u, precision, scale=max(np.abs(u).max(), 1e-3), what=f"u seed {seed}")
        # each human's kernel keeps its mass on the walkable cells
        assert abs(float(ws.outputs.rho[b].astype(float).sum()) / G**2 - 1.0) < 10 * np.finfo(ws.info.dtype).eps * G
        assert np.all(ws.outputs.rho[b][lay.mask == 0] == 0)


def _grid_dijkstra(lay, k: int, n: int = 240) -> np.ndarray:
    """An independent distance field: Dijkstra on a fine 8-neighbour lattice of walkable points
    (SciPy), whose distances exceed the true geodesic ones by at most ~8% (the octagonal metric)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    c = (np.arange(n) + 0.5) / n
    X, Y = np.meshgrid(c, c, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel()], -1)
    ok = lay.contains(pts)
    idx = -np.ones(n * n, int)
    idx[ok] = np.arange(ok.sum())
    rows, cols, w = [], [], []
    for di, dk in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = np.arange(n * n).reshape(n, n)
        i0 = slice(max(0, -di), n - max(0, di))
        k0 = slice(max(0, -dk), n - max(0, dk))
        i1 = slice(max(0, di), n - max(0, -di) if di < 0 else n)
        k1 = slice(max(0, dk), n + min(0, dk) if dk < 0 else n)
        A = a[i0, k0].ravel()
        Bn = a[i1, k1].ravel()
        good = ok[A] & ok[Bn]
        mid = (pts[A] + pts[Bn]) / 2
        good &= lay.contains(mid)
        rows += list(idx[A[good]])
        cols += list(idx[Bn[good]])
        w += [math.hypot(di, dk) / n] * int(good.sum())
    m = int(ok.sum())
    graph = coo_matrix((w, (rows, cols)), shape=(m, m)).tocsr()
    src = idx[np.argmin(np.sum((pts - lay.safe[k]) ** 2, axis=-1) + 1e9 * ~ok)]
    d = dijkstra(graph, directed=False, indices=src)
    out = np.full(n * n, np.inf)
    out[ok] = d
    return out.reshape(n, n)


def test_distance_field_analytic_and_dijkstra():
    """The L-shaped room: from the upper arm to an exit in the right arm the shortest path bends
    round the inner corner (10, 10) (held `clearance` off it): D = |x - q| + |q - μ| for the
    corner node q, exactly."""
    s = _plan(walkable=L_ROOM, safe=((18.0, 5.0),), grid=30, humans=100)
    lay = layout(s)
    assert lay.routes and len(lay.nodes) == 1
    q = lay.nodes[0]
    # the missing quadrant is x, y > 10 m: the node sits off the corner on the walkable side
    np.testing.assert_allclose(q, (0.5 - 0.02 / math.sqrt(2), 0.5 - 0.02 / math.sqrt(2)))
    mu = lay.safe[0]
    cells = lay.cells
    hidden = (cells[..., 1] > 0.5 + 1e-9) & (lay.mask > 0)  # the upper arm
    analytic = np.linalg.norm(cells - q, axis=-1) + np.linalg.norm(q - mu)
    vis = lay.visible(cells.reshape(-1, 2), mu[None]).reshape(cells.shape[:2])
    np.testing.assert_allclose(lay.distance[0][hidden & ~vis], analytic[hidden & ~vis], rtol=1e-12)
    np.testing.assert_allclose(lay.distance[0][vis & (lay.mask > 0)],
                               np.linalg.norm(cells - mu, axis=-1)[vis & (lay.mask > 0)],
                               rtol=1e-12)
    # an independent fine-lattice Dijkstra: an upper bound within its metric's 8%, and the
    # corner's clearance (a lattice path may hug the corner)
    fine = _grid_dijkstra(lay, 0)
    n = fine.shape[0]
    ij = np.clip((cells * n).astype(int), 0, n - 1)
    f = fine[ij[..., 0], ij[..., 1]]
    ok = (lay.mask > 0) & np.isfinite(f)
    D = lay.distance[0][ok]
    assert np.all(f[ok] >= D - 0.03) and np.all(f[ok] <= 1.09 * D + 0.03)


def test_routes_point_around_walls():
    """From the upper arm the route's waypoint is the corner node, never the exit through the
    wall; next to the exit it is the exit itself."""
    s = _plan(walkable=L_ROOM, safe=((18.0, 5.0),), grid=30, humans=100)
    lay = layout(s)
    up = lay.route_at(np.array([[0.25, 0.9]]))[0]
    np.testing.assert_allclose(up[:2], lay.nodes[0])
    near = lay.route_at(np.array([[0.8, 0.3]]))[0]
    np.testing.assert_allclose(near[:2], lay.safe[0])
    assert near[2] == 0.0


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_whole_step_on_a_plan_matches_reference(precision, controller):
    """A few whole iterations on the building (walls, a pillar, routes, masked fields) against the
    reference step, for every built-in controller."""
    from taichi_evac.params import HerdParams

    s = _plan(precision, humans=80, robots=4, controller=controller,
              herd=HerdParams(spread_time=0.1, min_group=0.05, herders=0.5),
              geometry=Geometry(walkable=BUILDING, robot_start=(2.0, 2.0), wall_force=True))
    assert_steps_match_reference(s, precision)


def test_fused_controller_equals_stages_on_a_plan():
    """On a plan the paper controller's masked path, fused and staged, agrees bit for bit."""
    sims = [Simulator(_plan("f64", humans=90, robots=4, controller="paper",
                            geometry=Geometry(walkable=BUILDING, robot_start=(2.0, 2.0))),
                      runs=2, seed=7) for _ in range(2)]
    for it in range(3):
        for sim, staged in zip(sims, (False, True)):
            sim.ws.state.human_vel[:] = 0.05 * np.random.default_rng(it).standard_normal(
                sim.ws.state.human_vel.shape)
            kf.estimate(sim.ws.info, sim.ws.model, sim.ws.state, sim.ws.scratch, sim.ws.outputs)
            (sim.controller.update_staged if staged else sim.controller.update)(sim, it == 0)
        for name in ("ud", "w_hat", "Fd", "Ft", "robot_D", "robot_eta", "eta_max_raw"):
            assert np.array_equal(sims[0].ws.arrays()[name], sims[1].ws.arrays()[name]), name
    lay = layout(sims[0].scenario)
    off = lay.mask == 0
    G = sims[0].scenario.grid
    assert np.all(paper_cells(sims[0].ws.paper.ud, G)[:, off] == 0)
    assert np.all(paper_cells(sims[0].ws.paper.Fd, G)[:, off] == 0)


def test_a_move_that_rounds_onto_a_wall_is_stopped():
    """float32: from 1 - WALL_EPS a small step rounds to x = 1.0 exactly, on the wall's line (not
    inside): the move is stopped in front of it, not left on the boundary."""
    sim = Simulator(Scenario(humans=4, robots=1, precision="f32", controller="none"), runs=1)
    ws, s = sim.ws, sim.scenario
    x0 = np.float32(1 - 1e-5)
    ws.state.human_pos[:] = [[[x0, 0.3], [x0, 0.5], [0.5, 1 - np.float32(1e-5)], [0.5, 0.5]]]
    dx = np.float32(1.0) - x0  # lands on 1.0 exactly
    ws.state.human_vel[:] = [[[dx / s.dt, 0.1], [dx / s.dt * 0.9999, 0.0], [0.0, dx / s.dt], [0.0, 0.0]]]
    ws.outputs.human_acc[:] = 0
    events = np.zeros((1, 4), np.int32)
    viol = np.zeros_like(events)
    ki.move_humans_kernel(ws.model, ws.state, dataclasses.replace(
        ws.outputs, human_events=events, human_violations=viol, speed_peak=np.zeros(1, ws.info.dtype),
        ke_sum=np.zeros(1, ws.info.dtype)), 0, s.dt)
    assert viol.sum() == 0
    p = ws.state.human_pos[0].astype(float)
    assert (p < 1).all() and (p > 0).all()
    assert layout(s).contains(p).all()


def test_mask_rows_group_the_grid_rows():
    """The KDE's mass pass sums once per distinct mask row: mask_rows lists every grid row once,
    grouped, and rows of one group have the same mask row."""
    lay = layout(_plan())
    order, group = lay.mask_rows
    G = lay.grid
    assert sorted(order.tolist()) == list(range(G)) and (np.diff(group) >= 0).all()
    for g in np.unique(group):
        rows = lay.mask[order[group == g]]
        assert (rows == rows[0]).all()
    assert len(np.unique(group)) == len({r.tobytes() for r in lay.mask}) < G


@pytest.mark.parametrize("controller", ["paper", "herd"])
def test_a_run_alone_equals_it_in_a_batch_on_a_plan(precision, controller):
    """On a plan (masked fields, walls, routes) run 1 alone (the one-run compilation, serial on
    the CPU) and inside a batch of three give the same bits: ρ, the error curve, the state."""
    from pathlib import Path

    from taichi_evac.config import load_toml, scenario_from_dict

    root = Path(__file__).resolve().parents[1] / "configs"
    d = dict(load_toml(root / "building.toml")["base"])  # the shipped building: G = 40
    d["geometry"] = {**d["geometry"], "file": str(root / "plans" / "building.wkt")}
    s = scenario_from_dict({**d, "controller": controller, "humans": 50, "robots": 4, "T": 2.0,
                            "precision": precision})
    alone, batch = Simulator(s, run_indices=[1], seed=0), Simulator(s, run_indices=[0, 1, 2], seed=0)
    alone.step(12)
    batch.step(12)
    for part, names in (("outputs", ("rho", "u", "l2")),
                        ("state", ("human_pos", "human_vel", "robot_pos", "robot_theta"))):
        for name in names:
            a = getattr(getattr(alone.ws, part), name)[0]
            b = getattr(getattr(batch.ws, part), name)[1]
            assert np.array_equal(a, b), f"{controller} {precision}: {part}.{name} differs"
