"""Reports and animations on a plan (an L-shaped room in metres): the plan drawn in its own units,
ρ masked off the walkable cells, the unit square unchanged; the wall/obstacle violations shown."""
from __future__ import annotations

import time

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from taichi_evac import Scenario, simulate
from taichi_evac.geometry import Geometry, layout
from taichi_evac.io import animate as an
from taichi_evac.report import figures
from taichi_evac.report.overview import chance_level, violations
from taichi_evac.report.study_data import load_study
from taichi_evac.report.tables import cell_summary
from taichi_evac.report.views import SnapshotView, plan_view, snapshot_drawing
from taichi_evac.report.render import build_context, render_html
from taichi_evac.study.grid import parse_sweep
from taichi_evac.study.results import ChunkResult, curve_steps, representative_snapshot
from taichi_evac.study.runner import plan_chunks
from taichi_evac.study.store import Store

L_ROOM = "POLYGON ((0 0, 20 0, 20 10, 10 10, 10 20, 0 20, 0 0))"  # metres
PILLAR = "POLYGON ((4 12, 6 12, 6 14, 4 14, 4 12))"
L_SCENARIO = Scenario(geometry=Geometry(walkable=L_ROOM, obstacles=(PILLAR,)),
                      safe_locations=((15.0, 5.0),), humans=60, robots=4, T=4.0, precision="f32",
                      controller="naive", setup="static")


@pytest.fixture(scope="module")
def l_view():
    res = simulate(L_SCENARIO, runs=2, seed=0, snapshot_times=[0, 2, 4])
    arrays = representative_snapshot(res, 0)
    plan = plan_view(arrays)
    drawn, scales = snapshot_drawing(arrays, plan)
    view = SnapshotView("c000", "setup=static", "static", arrays, 0.15 * plan.unit,
                                 [tuple(p) for p in arrays["plan_safe"]], None, plan=plan,
                                 drawn=drawn, scales=scales)
    return res, arrays, view


def test_plan_view_is_in_metres(l_view):
    _, arrays, view = l_view
    plan, lay = view.plan, layout(L_SCENARIO)
    assert plan.is_plan and plan.unit == 20.0 and plan.bounds == (0.0, 0.0, 20.0, 20.0)
    assert plan.extent == (0.0, 20.0, 0.0, 20.0)
    assert len(plan.rings) == 2  # the L's walls, the pillar
    np.testing.assert_allclose(plan.rings[0], lay.to_plan(lay.rings[0]))
    np.testing.assert_array_equal(plan.mask, lay.mask > 0)
    assert view.safe_locations == [(15.0, 5.0)] and view.evac_radius == pytest.approx(3.0)
    d = view.drawn
    np.testing.assert_allclose(d["human_pos"], 20.0 * arrays["human_pos"].astype(float))
    assert d["human_pos"].max() > 1
    square = 20 * 0.05 / 2 * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])  # side 1 m
    L = L_SCENARIO.n_obstacles
    assert len(d["obstacles"]) == len(d["t"]) and all(len(o) == L for o in d["obstacles"])
    for j in range(len(d["t"])):
        for l in range(L):
            np.testing.assert_allclose(d["obstacles"][j][l], d["obs_center"][j, l] + square,
                                       rtol=1e-12)
    off = ~plan.mask
    assert off.any() and np.isnan(d["rho"][:, off]).all() and np.isfinite(d["rho"][:, ~off]).all()
    assert np.isnan(d["rho_star"][off]).all()


def test_snapshot_figure_draws_the_plan(l_view):
    _, _, view = l_view
    fig = figures.snapshot_figure(view)
    axes = fig.axes
    agents, rho = axes[0], axes[len(view.drawn["t"]) + 1]
    for ax in (agents, rho):
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        assert x0 < 0 < 20 < x1 and x1 - x0 < 21 and y0 < 0 < 20 < y1 and y1 - y0 < 21
        assert ax.get_aspect() == 1.0
        moving = [p for p in ax.patches if p.get_gid() == figures.MOVING_OBSTACLE_GID]
        polys = [p for p in ax.patches if isinstance(p, Polygon) and p not in moving]
        if ax is agents:  # the moving squares at that instant
            assert len(moving) == L_SCENARIO.n_obstacles
            np.testing.assert_allclose(moving[0].get_xy()[:4], view.drawn["obstacles"][0][0])
            # the safe area drawn is the disc's part inside the walls (the holes are drawn
            # over it)
            safe = [p for p in ax.patches if p.get_gid() == figures.SAFE_AREA_GID]
            assert len(safe) == 1 and safe[0].get_clip_path() is not None
            inside = figures._walkable_path(view.plan)
            assert inside.contains_point((5, 5)) and inside.contains_point((15, 5))
            assert not inside.contains_point((15, 15))  # the L's missing quarter
        walls = [p for p in polys if not p.get_fill()]
        assert len(walls) == 1 and walls[0].get_linewidth() >= 2
        np.testing.assert_allclose(walls[0].get_xy()[:6], view.plan.rings[0])
        assert len([p for p in polys if p.get_fill()]) == 1  # the pillar
    img = rho.images[0]
    assert tuple(img.get_extent()) == (0.0, 20.0, 0.0, 20.0)
    a = img.get_array()
    np.testing.assert_array_equal(np.ma.getmaskarray(a).T, ~view.plan.mask)  # off walkable: blank
    figures.to_png_base64(fig)


def test_unit_square_snapshot_keeps_its_look():
    """A snapshot without plan arrays (or of the unit square) is drawn as before: limits 0..1,
    ticks 0, 0.5, 1, no wall outline, the grid over (0, 1, 0, 1). One stored before the obstacles'
    shapes (with ``obstacle_side``, model units) draws the same squares."""
    s = Scenario(humans=20, robots=2, T=0.2, setup="static")
    res = simulate(s, runs=1, snapshot_times=[0, 0.2])
    arrays = representative_snapshot(res, 0)
    assert arrays["plan_obstacle_shapes"].shape == (s.n_obstacles, 4, 2)
    assert arrays["plan_obstacle_sizes"].tolist() == [4] * s.n_obstacles
    old = {k: v for k, v in arrays.items() if not k.startswith("plan_")}
    old["obstacle_side"] = np.asarray(s.obstacle.side)
    squares = []
    for a in (arrays, old):
        plan = plan_view(a)
        assert not plan.is_plan and plan.extent == (0.0, 1.0, 0.0, 1.0) and plan.mask.all()
        drawn, scales = snapshot_drawing(a, plan)
        np.testing.assert_array_equal(drawn["human_pos"], a["human_pos"])
        view = SnapshotView("c", "l", "static", a, 0.15, [(13 / 16, 0.5)], None,
                                     plan=plan, drawn=drawn, scales=scales)
        fig = figures.snapshot_figure(view)
        ax = fig.axes[0]
        assert ax.get_xlim() == (0.0, 1.0) and list(ax.get_xticks()) == [0, 0.5, 1]
        moving = [p for p in ax.patches if p.get_gid() == figures.MOVING_OBSTACLE_GID]
        assert not [p for p in ax.patches if isinstance(p, Polygon) and p not in moving]
        assert len(moving) == s.n_obstacles
        squares.append(np.array([p.get_xy() for p in moving]))
        assert tuple(fig.axes[3].images[0].get_extent()) == (0.0, 1.0, 0.0, 1.0)
        assert fig.get_size_inches()[1] == pytest.approx(8.6)
    np.testing.assert_allclose(squares[0], squares[1], rtol=1e-12)


def test_animation_frames_and_panels_on_the_plan():
    frames, scene, res = an.record_run(L_SCENARIO, seed=0, run_index=0, every_nth_frame=10)
    assert res.violations.tolist() == [0]
    assert scene.is_plan and scene.unit == 20.0 and scene.bounds == (0.0, 0.0, 20.0, 20.0)
    assert scene.evac_radius == pytest.approx(3.0) and scene.safe_locations.tolist() == [[15.0, 5.0]]
    f = frames[-1]
    assert f.human_pos.max() > 1 and np.isnan(f.rho[layout(L_SCENARIO).mask == 0]).all()
    assert f.evacuated == pytest.approx(res.evacuation_rate[0])
    fig = Figure()
    ax1, ax2 = fig.subplots(1, 2)
    an.plot_crowd(f, scene, axes=ax1)
    an.plot_density(f, scene, axes=ax2)
    for ax in (ax1, ax2):
        assert ax.get_xlim()[0] < 0 < 20 < ax.get_xlim()[1] and ax.get_aspect() == 1.0
        walls = [p for p in ax.patches if isinstance(p, Polygon) and not p.get_fill()]
        assert len(walls) == 1
    assert tuple(ax2.images[0].get_extent()) == (0.0, 20.0, 0.0, 20.0)
    assert an.gif_bytes(frames[:2], scene, dpi=30)[:3] == b"GIF"


# -- violations in the report ---------------------------------------------------------------------
def _study(tmp_path, counts):
    sweep = parse_sweep({"name": "v", "seeds": 2, "base": {"T": 1.0},
                         "axes": {"setup": ["none", "static"]}})
    cells = {c.cell_id: c for c in sweep.cells}
    with Store.open(tmp_path, sweep) as store:
        for t in plan_chunks(sweep, set(), 2, 1):
            s, B = t.scenario, t.runs
            steps = curve_steps(s.steps)
            l2 = np.ones((B, len(steps)))
            store.write_chunk(ChunkResult(
                task=t, evacuation_rate=np.full(B, 0.5), l2_initial=l2[:, 0], l2_final=l2[:, -1],
                curve_steps=steps, curve_times=steps * s.dt, l2_curve=l2,
                safeguard_events=np.zeros(B, int), eta_max_raw=np.zeros(B),
                nonfinite=np.zeros(B, bool), seconds=0.01, runtime={"threads": 1}, host="h",
                pid=1, started_at=time.time(), finished_at=time.time(),
                violations=np.asarray(counts[t.cell_id])), cells[t.cell_id], "s")
        store.record_session({"id": "s", "started": time.time() - 1, "finished": time.time(),
                              "runs_computed": 4, "runs_before": 0, "status": "finished"})
    return load_study(tmp_path)


def test_report_says_zero_violations(tmp_path):
    study = _study(tmp_path, {"c000": [0, 0], "c001": [0, 0]})
    v = violations(study)
    assert v["total"] == 0 and v["runs_counted"] == 4 and v["cells_with"] == []
    html = render_html(build_context(study))
    assert "0 wall/obstacle violations over all runs" in html
    assert 'id="violations-banner"' not in html


def test_report_flags_violations(tmp_path):
    study = _study(tmp_path, {"c000": [0, 0], "c001": [5, 2]})
    v = violations(study)
    assert v["total"] == 7 and v["runs_with"] == 2
    assert v["cells_with"] == [{"cell_id": "c001", "label": "setup=static", "violations": 7}]
    summary = cell_summary(study)
    assert summary["violations"].tolist() == [0, 7]
    html = render_html(build_context(study))
    assert 'id="violations-banner" role="alert"' in html
    assert "7 wall/obstacle violations in 2 of 4 run(s)" in html
    assert "setup=static (7)" in html
    assert "0 wall/obstacle violations over all runs" not in html


def test_chance_level_on_the_plan():
    """A uniformly spread crowd's rate: the safe disc's share of the walkable polygon."""
    from types import SimpleNamespace

    from taichi_evac.config import scenario_to_dict

    sc = scenario_to_dict(L_SCENARIO)
    study = SimpleNamespace(config={"hashed": {"cells": [{"scenario": sc}]}})
    r = 0.15 * 20.0  # evac_radius in metres; the disc at (15, 5) lies inside the L
    assert chance_level(study) == pytest.approx(np.pi * r ** 2 / (300.0 - 4.0), rel=5e-4)
    square = SimpleNamespace(config={"hashed": {"cells": [{"scenario": scenario_to_dict(Scenario())}]}})
    assert chance_level(square) == pytest.approx(np.pi * 0.15 ** 2, rel=1e-3)
