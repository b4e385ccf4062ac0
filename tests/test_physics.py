"""Physics of the Taichi kernels: third law, KDE mass, ρ* mass, walls, obstacles, determinism."""
import math

import numpy as np
import pytest

from conftest import SEEDS
from taichi_evac import Controller, HumanParams, Scenario, Simulator, register, runtime, simulate
from taichi_evac import tables
from taichi_evac.kernels import fields as kf
from taichi_evac.kernels import humans as kh


@pytest.fixture(autouse=True, scope="module")
def _f64():
    runtime.ensure("cpu", "f64")


@pytest.mark.parametrize("seed", SEEDS)
def test_pair_forces_third_law(seed):
    """Σ_j -(1/N) Σ_k ∇U(x_j - x_k) = 0: the pair forces cancel (∇U is odd)."""
    rng = np.random.default_rng(seed)
    pos = rng.random((4, 200, 2))
    out = np.zeros_like(pos)
    hp = HumanParams()
    kh.pair_accel_kernel(pos, hp.C_r, hp.sigma_r, hp.C_a, hp.sigma_a, out)
    total = out.sum(axis=1)
    scale = np.abs(out).sum(axis=1)
    assert np.all(np.abs(total) <= 1e-12 * scale + 1e-16), f"net force {total}"
    # and the one-exp path used in the simulator equals the two-exp one
    sim = Simulator(Scenario(humans=200, robots=1, controller="none"), runs=4)
    sim.ws.state.human_pos[:] = pos
    sim.ws.state.human_vel[:] = 0
    kh.human_accel(sim.ws.info, sim.ws.model, sim.ws.state, sim.ws.scratch, sim.ws.outputs, t=0.0, nav_on=False)  # G1(0) = 0
    np.testing.assert_allclose(sim.ws.outputs.human_acc, out, rtol=1e-12, atol=1e-15)


def test_kde_mass_matches_analytic():
    """Grid mass of the estimate = (1/N) Σ_j m(x_j) m(y_j), m the 1-D Gaussian mass inside [0,1]
    (the Riemann sum of a Gaussian with h = 2.1 Δx is exact to ~1e-9); 1 far from the walls."""
    G, h = 30, 0.07
    rng = np.random.default_rng(0)
    pos = rng.random((1, 300, 2))
    pos[0, :100] = 0.3 + 0.4 * rng.random((100, 2))  # some well inside
    vel = np.zeros_like(pos)
    wx, wy = np.zeros((1, 300, G)), np.zeros((1, 300, G))
    rho, u = np.zeros((1, G, G)), np.zeros((1, G, G, 2))
    kf.kde_weights_kernel(pos, h, wx, wy)
    kf.kde_fields_kernel(wx, wy, vel, h, 1e-3, rho, u)
    mass = rho.sum() / G**2

    def m1(x):
        return 0.5 * (math.erf((1 - x) / (h * math.sqrt(2))) + math.erf(x / (h * math.sqrt(2))))

    analytic = np.mean([m1(x) * m1(y) for x, y in pos[0]])
    # near a wall the grid sum is a midpoint rule of a Gaussian cut by the wall: error O(Δx²/h²)
    assert abs(mass - analytic) < 2e-3, (mass, analytic)
    inner = pos[:, :100]
    wxi, wyi = np.zeros((1, 100, G)), np.zeros((1, 100, G))
    kf.kde_weights_kernel(inner, h, wxi, wyi)
    ri = np.zeros((1, G, G))
    kf.kde_fields_kernel(wxi, wyi, np.zeros_like(inner), h, 1e-3, ri, np.zeros((1, G, G, 2)))
    inner_analytic = np.mean([m1(x) * m1(y) for x, y in inner[0]])
    assert abs(ri.sum() / G**2 - inner_analytic) < 1e-6, (ri.sum() / G**2, inner_analytic)
    # a single human in the middle carries mass 1
    one = np.array([[[0.5, 0.5]]])
    w1, w2 = np.zeros((1, 1, G)), np.zeros((1, 1, G))
    kf.kde_weights_kernel(one, h, w1, w2)
    r1 = np.zeros((1, G, G))
    kf.kde_fields_kernel(w1, w2, np.zeros_like(one), h, 1e-3, r1, np.zeros((1, G, G, 2)))
    assert abs(r1.sum() / G**2 - 1.0) < 1e-9


@pytest.mark.parametrize("safe", [((13 / 16, 0.5),), ((0.2, 0.2), (0.8, 0.7))])
def test_target_density_integrates_to_one(safe):
    rs = tables.target_density(Scenario(safe_locations=safe))
    assert abs(rs.sum() / 30**2 - 1.0) < 1e-12
    peak = np.unravel_index(np.argmax(rs), rs.shape)
    assert np.hypot((peak[0] + .5) / 30 - safe[0][0], (peak[1] + .5) / 30 - safe[0][1]) < 0.05 or \
        len(safe) > 1


def test_navigation_kernel_analytic_values():
    """K̄(0) = 0.05 on the robot, 0.05 e^{-r²/0.03} inside the radius, 0 at and beyond 0.15."""
    sim = Simulator(Scenario(humans=4, robots=1, controller="paper", grid=30), runs=1)
    sim.ws.state.robot_pos[:] = 0.5
    sim.ws.state.robot_theta[:] = 0.0
    from taichi_evac.kernels import robots as kr
    F = np.zeros((1, 30, 30, 2))
    kr.grid_navigation_force(sim.ws.model, sim.ws.state, F)
    c = (np.arange(30) + 0.5) / 30
    X, Y = np.meshgrid(c, c, indexing="ij")
    r2 = (X - 0.5) ** 2 + (Y - 0.5) ** 2
    want = np.where(r2 < 0.15**2, 0.05 * np.exp(-r2 / 0.03), 0.0)
    np.testing.assert_allclose(F[0, ..., 0], want, rtol=1e-12, atol=1e-15)
    assert np.all(F[0, ..., 1] == 0)


@pytest.mark.parametrize("setup", ["static", "dynamic"])
def test_walls_and_obstacles_confine(setup):
    s = Scenario(humans=120, robots=6, setup=setup, controller="naive", T=15.0,
                 human=HumanParams(friction=0.0))
    sim = Simulator(s, runs=3, seed=11)
    for _ in range(15):
        sim.step(10)
        st = sim.state
        for arr in (st.human_pos, st.robot_pos):
            assert np.all((arr >= 0) & (arr <= 1)), "left the domain"
        c = sim.obstacle_centers()[:, : s.n_obstacles]  # at the current time
        d = np.abs(st.human_pos[:, :, None, :] - c[:, None, :, :])
        inside = np.all(d < s.obstacle.side / 2, axis=-1)  # strict, as the safeguard tests
        assert not inside.any(), f"{int(inside.sum())} humans inside a square at t={sim.t}"


def test_determinism_and_batch_independence():
    """Same (scenario, seed) → identical results; run k is the same alone or in a batch of 16,
    with 1 thread or 2."""
    s = Scenario(humans=40, robots=4, setup="dynamic", controller="paper", T=3.0)
    a = simulate(s, runs=16, seed=5)
    b = simulate(s, runs=16, seed=5)
    assert np.array_equal(a.l2_error, b.l2_error)
    assert np.array_equal(a.evacuation_rate, b.evacuation_rate)
    alone = simulate(s, runs=1, seed=5, run_indices=[9])
    assert np.array_equal(alone.l2_error[0], a.l2_error[9])
    sim16 = Simulator(s, runs=16, seed=5); sim16.run()
    sim1 = Simulator(s, runs=1, seed=5, run_indices=[9]); sim1.run()
    assert np.array_equal(sim16.state.human_pos[9], sim1.state.human_pos[0])
    runtime.ensure("cpu", "f64", threads=1)
    try:
        one = simulate(s, runs=16, seed=5)
    finally:
        runtime.ensure("cpu", "f64", threads=2)
    two = simulate(s, runs=16, seed=5)
    assert np.array_equal(one.l2_error, two.l2_error)
    assert np.array_equal(one.l2_error, a.l2_error)
    other = simulate(s, runs=2, seed=6)
    assert not np.array_equal(other.l2_error[0], a.l2_error[0])


def test_user_controller_plugs_in():
    """A controller written by a user, registered by name, drives the arrows."""

    @register("test-spin")
    class Spin(Controller):
        def update(self, sim, first):
            sim.ws.control.robot_eta[:] = 0.5  # rad/s

    s = Scenario(humans=20, robots=3, controller="test-spin", T=1.0)
    sim = Simulator(s, runs=2, seed=0)
    th0 = sim.state.robot_theta.copy()
    sim.run()
    want = np.mod(th0 + 10 * 0.1 * 0.5, 2 * np.pi)
    np.testing.assert_allclose(sim.state.robot_theta, want, atol=1e-12)
    from taichi_evac import scenario_from_dict
    assert scenario_from_dict({"controller": "test-spin"}).controller == "test-spin"


def test_result_shapes_and_snapshots():
    s = Scenario(humans=30, robots=4, setup="static", T=2.0)
    r = simulate(s, runs=3, seed=1, snapshot_times=(0, 1, 2))
    assert r.evacuation_rate.shape == (3,) and r.l2_error.shape == (3, 21)
    assert r.snapshots["human_pos"].shape == (3, 3, 30, 2)
    assert r.snapshots["rho"].shape == (3, 3, 30, 30)
    assert list(r.snapshots["t"]) == [0.0, 1.0, 2.0]
    # the snapshot at t=0 is the seeded initial state; the last L2 entry matches the last snapshot
    np.testing.assert_allclose(r.snapshots["human_pos"][0], simulate(s, runs=3, seed=1,
                               snapshot_times=(0,)).snapshots["human_pos"][0])
    rs = r.rho_star
    l2_last = np.sqrt(((r.snapshots["rho"][-1] - rs) ** 2).sum(axis=(1, 2)) / 900)
    np.testing.assert_allclose(r.l2_error[:, -1], l2_last, rtol=1e-12)
    assert not r.nonfinite.any()
