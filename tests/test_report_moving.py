"""Moving obstacles that are polygons in a report: the stored snapshot carries their shapes
(plan_obstacle_shapes, plan_obstacle_sizes) and poses (obs_center, obs_angle), the drawing puts them
where the snapshot's pose does (turned by its angle), the snapshot figure draws them as polygons.
First on a snapshot made here, then on one the simulator stores."""
from __future__ import annotations

import io

import numpy as np
import pytest
from test_trajectory_moving import (SQUARE, TRIANGLE, law_at, placed_plan, scenario, triangle_at,
                                    turning_scenario)

from taichi_evac import Scenario, simulate
from taichi_evac.geometry import layout, obstacle_shapes, pose_at
from taichi_evac.params import ObstacleParams
from taichi_evac.report import figures
from taichi_evac.report.views import SnapshotView, plan_view, snapshot_drawing
from taichi_evac.study.results import plan_arrays, representative_snapshot


def stored(arrays: dict) -> dict:
    """`arrays` after a round trip through an .npz, as the store keeps them."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def view_of(arrays: dict, s) -> SnapshotView:
    plan = plan_view(arrays)
    drawn, scales = snapshot_drawing(arrays, plan)
    return SnapshotView("c000", "moving", s.setup, arrays, s.evac_radius * plan.unit,
                                 [tuple(p) for p in arrays["plan_safe"]], None, plan=plan,
                                 drawn=drawn, scales=scales)


def moving_patches(ax):
    return [p for p in ax.patches if p.get_gid() == figures.MOVING_OBSTACLE_GID]


def test_plan_arrays_hold_the_shapes_padded():
    s = scenario(setup="static", obstacle=ObstacleParams(count=2))
    a = plan_arrays(s)
    shapes, sizes = a["plan_obstacle_shapes"], a["plan_obstacle_sizes"]
    assert shapes.shape == (3, 4, 2) and sizes.tolist() == [3, 4, 4]
    np.testing.assert_allclose(shapes[0, :3], TRIANGLE - TRIANGLE.mean(axis=0), atol=1e-12)
    assert np.isnan(shapes[0, 3]).all()
    np.testing.assert_allclose(shapes[1], 20.0 * s.obstacle.side / 2 * SQUARE, rtol=1e-12)
    none = plan_arrays(Scenario(setup="none"))
    assert none["plan_obstacle_shapes"].shape == (0, 0, 2) and none["plan_obstacle_sizes"].size == 0


def test_figure_draws_a_made_snapshot_with_a_triangle():
    s = scenario(setup="static", obstacle=ObstacleParams(count=2))
    lay = layout(s)
    G, times = s.grid, np.array([0.0, 1.5, 3.0])
    S, N, n = len(times), 10, 2
    squares = np.array([[0.8, 0.1], [0.8, 0.4]])  # model units
    centers = np.array([np.concatenate([lay.moving_at(0, t)[:1] - lay.moving_shapes[0][:1],
                                        squares]) for t in times])
    rng = np.random.default_rng(1)
    arrays = {"t": times, "human_pos": rng.uniform(0.05, 0.3, (S, N, 2)),
              "human_vel": rng.normal(0, 0.01, (S, N, 2)),
              "robot_pos": rng.uniform(0.05, 0.3, (S, n, 2)), "robot_theta": np.zeros((S, n)),
              "rho": np.ones((S, G, G)), "u": np.zeros((S, G, G, 2)),
              "nav_force": np.zeros((S, G, G, 2)), "obs_center": centers,
              "rho_star": np.ones((G, G)), "n_obstacles": np.asarray(s.n_obstacles),
              **plan_arrays(s)}
    view = view_of(stored(arrays), s)
    d = view.drawn
    for j, t in enumerate(times):
        assert len(d["obstacles"][j]) == 3
        np.testing.assert_allclose(d["obstacles"][j][0], triangle_at(t), atol=1e-9)
        np.testing.assert_allclose(d["obstacles"][j][2], 20.0 * squares[1] + 0.5 * SQUARE,
                                   rtol=1e-12)
    fig = figures.snapshot_figure(view)
    for j, t in enumerate(times):
        drawn = moving_patches(fig.axes[j])
        assert [len(p.get_xy()) for p in drawn] == [4, 5, 5]  # closed: the first point again
        np.testing.assert_allclose(drawn[0].get_xy()[:3], triangle_at(t), atol=1e-9)
    figures.to_png_base64(fig, dpi=40)


@pytest.fixture(scope="module")
def simulated_view():
    s = scenario(T=4.0)
    res = simulate(s, runs=2, seed=0, snapshot_times=[0, 2, 4])
    return s, res, view_of(stored(representative_snapshot(res, 0)), s)


def test_stored_snapshot_of_a_simulation_draws_the_triangle(simulated_view):
    s, res, view = simulated_view
    assert res.violations.tolist() == [0, 0]
    a = view.arrays
    assert "obstacle_side" not in a and a["plan_obstacle_sizes"].tolist() == [3]
    fig = figures.snapshot_figure(view)
    for j, t in enumerate(view.drawn["t"]):
        drawn = moving_patches(fig.axes[j])
        assert len(drawn) == 1
        # float32 positions: within a few float32 ulps of a model unit (20 m)
        np.testing.assert_allclose(drawn[0].get_xy()[:3], triangle_at(float(t)), atol=1e-4)
    figures.to_png_base64(fig, dpi=40)


# -- obstacles that turn --------------------------------------------------------------------------
def made_turning_snapshot(s, times, angles=True):
    """A snapshot of the triangle, the revolving bar and the swinging door at `times`, their poses
    by the host's motion law; without the angles (``angles=False``) as stored before them."""
    lay = layout(s)
    G, S, N, n = s.grid, len(times), 10, 2
    poses = [pose_at(lay.moving_center0, lay.moving_motion, t) for t in times]
    rng = np.random.default_rng(2)
    arrays = {"t": np.asarray(times, float), "human_pos": rng.uniform(0.3, 0.65, (S, N, 2)),
              "human_vel": rng.normal(0, 0.01, (S, N, 2)),
              "robot_pos": rng.uniform(0.05, 0.2, (S, n, 2)), "robot_theta": np.zeros((S, n)),
              "rho": np.ones((S, G, G)), "u": np.zeros((S, G, G, 2)),
              "nav_force": np.zeros((S, G, G, 2)), "obs_center": np.array([c for c, _ in poses]),
              "rho_star": np.ones((G, G)), "n_obstacles": np.asarray(s.n_obstacles),
              **plan_arrays(s)}
    if angles:
        arrays["obs_angle"] = np.array([a for _, a in poses])
    return arrays


def test_figure_draws_a_made_snapshot_turned():
    s = turning_scenario()
    times = np.array([0.0, 1.5, 3.0])
    view = view_of(stored(made_turning_snapshot(s, times)), s)
    np.testing.assert_array_equal(view.drawn["obs_angle"][:, 1], times)  # the bar: θ = t
    fig = figures.snapshot_figure(view)
    for j, t in enumerate(times):
        drawn = moving_patches(fig.axes[j])
        assert [len(p.get_xy()) for p in drawn] == [4, 5, 5]  # closed: the first point again
        for l in range(3):
            np.testing.assert_allclose(view.drawn["obstacles"][j][l], law_at(s, l, t), atol=1e-9)
            np.testing.assert_allclose(drawn[l].get_xy()[:-1], law_at(s, l, t), atol=1e-9)
    figures.to_png_base64(fig, dpi=40)
    # stored before the angles: each shape at angle 0 about its centre
    old = view_of(stored(made_turning_snapshot(s, times, angles=False)), s)
    shapes = obstacle_shapes(s)
    for j in range(len(times)):
        for l in range(3):
            np.testing.assert_allclose(old.drawn["obstacles"][j][l],
                                       placed_plan(s, l, old.arrays["obs_center"][j, l], 0.0),
                                       atol=1e-9)
        np.testing.assert_allclose(old.drawn["obstacles"][j][1] - old.drawn["obs_center"][j, 1],
                                   20.0 * shapes[1], atol=1e-9)


@pytest.fixture(scope="module")
def turning_view():
    s = turning_scenario(T=4.0)
    res = simulate(s, runs=2, seed=0, snapshot_times=[0, 2, 4])
    return s, res, view_of(stored(representative_snapshot(res, 0)), s)


def test_stored_snapshot_of_a_simulation_draws_it_turned(turning_view):
    """The stored snapshot holds the simulator's own angles; the figure's polygons are the shapes
    placed at them, within float32 rounding of the host's motion law."""
    s, res, view = turning_view
    assert res.violations.tolist() == [0, 0]
    a = view.arrays
    assert a["obs_angle"].shape == (3, 3)
    np.testing.assert_array_equal(a["obs_angle"], np.asarray(res.snapshots["obs_angle"])[:, 0])
    fig = figures.snapshot_figure(view)
    for j, t in enumerate(view.drawn["t"]):
        drawn = moving_patches(fig.axes[j])
        assert len(drawn) == 3
        for l in range(3):
            pose = a["obs_center"][j, l], a["obs_angle"][j, l]
            np.testing.assert_allclose(drawn[l].get_xy()[:-1], placed_plan(s, l, *pose), atol=1e-9)
            np.testing.assert_allclose(drawn[l].get_xy()[:-1], law_at(s, l, float(t)), atol=1e-4)
    figures.to_png_base64(fig, dpi=40)
