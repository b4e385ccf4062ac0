"""Physics and analytic checks of the NumPy reference alone (taichi_evac.reference).

These do not compare against the Taichi kernels; they check the reference against closed forms,
brute-force sums and invariants of the model (SPEC.md).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from taichi_evac import reference as ref
from taichi_evac.controllers import builtin
from taichi_evac.params import (ControllerGains, EstimatorParams, HumanParams, ObstacleParams,
                                RobotParams, Scenario)
from taichi_evac.state import initial_run

HP, OP, RP = HumanParams(), ObstacleParams(), RobotParams()
DTYPES = (np.float64, np.float32)


def rng(seed=0):
    return np.random.default_rng(seed)


# ----------------------------------------------------------------------------- humans
def test_newton_third_law():
    x = rng(1).random((200, 2))
    a = ref.pair_accel(x, HP)
    total = np.abs(a.sum(axis=0)).max()
    assert total < 1e-12, f"Σ_j pair_accel = {total:.3e}, expected 0"


def test_pair_accel_two_humans_analytic():
    d = 0.03
    x = np.array([[0.5, 0.5], [0.5 + d, 0.5]])
    dU = -(HP.C_r / HP.sigma_r) * math.exp(-d / HP.sigma_r) + (HP.C_a / HP.sigma_a) * math.exp(-d / HP.sigma_a)
    a = ref.pair_accel(x, HP)
    # ξ = x0 - x1 = (-d, 0), ∇U = U'(d) ξ/d = (-U'(d), 0), a0 = -(1/2)∇U
    np.testing.assert_allclose(a[0], [dU / 2, 0.0], rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(a[1], [-dU / 2, 0.0], rtol=1e-13, atol=1e-16)
    assert a[0, 0] < 0, "short range must repel"


def test_pair_accel_coincident_is_zero():
    a = ref.pair_accel(np.array([[0.3, 0.3], [0.3, 0.3]]), HP)
    assert np.all(a == 0)


def test_g1_g2_analytic():
    t = 1.3
    np.testing.assert_allclose(ref.g1(t, HP), -0.01 * math.sin(math.pi * t / 5) * np.ones(2))
    c = np.array([[0.5, 0.5]])
    half = OP.side / 2
    d = 0.02
    x = np.array([[0.5 + half + d, 0.5],  # right of the square, d from the face
                  [0.5 + half + 0.031, 0.5],  # beyond the range 0.03
                  [0.5 + half + 0.001, 0.5]])  # inside the floor 0.005
    g = ref.g2(x, ref.Obstacles.squares(c, OP.side), OP)
    np.testing.assert_allclose(g[0], [OP.g2_strength / d ** 2, 0.0], rtol=1e-12)
    np.testing.assert_allclose(g[1], [0.0, 0.0])
    np.testing.assert_allclose(g[2], [OP.g2_strength * 0.001 / OP.g2_floor ** 3, 0.0], rtol=1e-9)
    # nearest point of a corner region is the corner
    s = ref.Obstacles.squares(c, OP.side).nearest(np.array([[0.6, 0.7], [0.51, 0.49]]))
    np.testing.assert_allclose(s[0, 0], [0.5 + half, 0.5 + half])
    np.testing.assert_allclose(s[1, 0], [0.51, 0.49])  # inside: the point itself


def test_nearest_point_of_a_concave_polygon():
    """An L-shaped obstacle: the nearest point from its notch is on the notch's edges; a point
    in the notch is outside; a point inside is its own nearest point."""
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    ob = ref.Obstacles.polygons([[0.0, 0.0]], [L])
    p = np.array([[1.5, 1.2], [1.2, 1.5], [0.5, 0.5], [3.0, 0.5]])
    s = ob.nearest(p)[:, 0]
    np.testing.assert_allclose(s, [[1.5, 1.0], [1.0, 1.5], [0.5, 0.5], [2.0, 0.5]])
    np.testing.assert_array_equal(ob.inside(p), [False, False, True, False])


def test_obstacle_motion_laws():
    """c(t) = c0 + u sin(ω t + φ) + w cos(ω t + φ): the paper's squares (u = ±A e_axis), and a
    plan's orbit."""
    from taichi_evac.model import MOTION

    c0 = np.array([[0.5, 0.6], [0.7, 0.2]])
    m = np.zeros((2, len(MOTION)))
    m[0, MOTION.ux] = 0.1
    m[1, MOTION.uy] = -0.1
    m[:, MOTION.omega] = 0.2
    m[:, MOTION.edges] = 4
    edges = np.zeros((2, 4, 8))
    t = 3.0
    c = ref.Obstacles.at(c0, m, edges, t, 2).centers
    s = 0.1 * math.sin(0.2 * t)
    np.testing.assert_allclose(c, [[0.5 + s, 0.6], [0.7, 0.2 - s]])
    orbit = np.zeros((1, len(MOTION)))
    orbit[0, [MOTION.uy, MOTION.wx, MOTION.omega, MOTION.phase]] = [0.1, 0.1, 0.5, 0.3]
    c = ref.Obstacles.at(c0[:1], orbit, edges[:1], t, 1).centers
    np.testing.assert_allclose(c[0], c0[0] + 0.1 * np.array([math.cos(1.5 + 0.3), math.sin(1.8)]))


# ----------------------------------------------------------------------------- robots
def test_kbar_values_and_support():
    rp = RP
    assert ref.kbar(np.zeros(2), rp) == pytest.approx(rp.K_amplitude)
    assert ref.kbar(np.array([rp.K_radius, 0.0]), rp) == 0.0
    assert ref.kbar(np.array([0.12, 0.12]), rp) == 0.0  # |ξ| = 0.17 > 0.15
    assert ref.kbar(np.array([0.1, 0.0]), rp) == pytest.approx(0.05 * math.exp(-0.01 / 0.03))
    th = np.array([0.7])
    F = ref.navigation_force(np.array([[0.3, 0.4], [0.3 + 0.16, 0.4]]), np.array([[0.3, 0.4]]), th, rp)
    np.testing.assert_allclose(F[0], rp.K_amplitude * np.array([math.cos(0.7), math.sin(0.7)]))
    np.testing.assert_array_equal(F[1], [0.0, 0.0])
    # ∇K̄ against central differences inside the support
    xi, e = np.array([0.05, -0.03]), 1e-6
    fd = [(ref.kbar(xi + e * np.eye(2)[c], rp) - ref.kbar(xi - e * np.eye(2)[c], rp)) / (2 * e) for c in range(2)]
    np.testing.assert_allclose(ref.kbar_grad(xi, rp), fd, rtol=1e-7)


def test_robot_accel_walls_analytic():
    k_o = RP.k_o
    # centre at rest: the four walls cancel
    a = ref.robot_accel(np.array([[0.5, 0.5]]), np.zeros((1, 2)), None, RP)
    np.testing.assert_allclose(a, 0, atol=1e-15)
    # off centre in x, moving: walls x = 0 and x = 1 push, viscosity -ν v
    v = np.array([[0.1, -0.2]])
    a = ref.robot_accel(np.array([[0.25, 0.5]]), v, None, RP)
    fx = k_o * (0.25 / 0.25 ** 3 - 0.75 / 0.75 ** 3)
    np.testing.assert_allclose(a[0], [fx - 0.1, 0.2], rtol=1e-12)
    # two robots: equal and opposite pair forces, distance floored at 0.01 [S-12]
    r = np.array([[0.5, 0.5], [0.505, 0.5]])
    a = ref.robot_accel(r, np.zeros((2, 2)), None, RP)
    pair = RP.k_r * 0.005 / RP.distance_floor ** 3
    wall1 = k_o * (1 / 0.505 ** 2 - 1 / 0.495 ** 2)  # walls x = 0 and x = 1 on robot 1
    np.testing.assert_allclose(a[:, 0], [-pair, pair + wall1], rtol=1e-12)
    np.testing.assert_allclose(a[:, 1], 0, atol=1e-15)


def test_naive_theta():
    mu = ((13 / 16, 0.5),)
    r = np.array([[0.1, 0.5], [0.95, 0.5], [13 / 16, 0.9], [13 / 16, 0.1]])
    np.testing.assert_allclose(ref.naive_theta(r, mu), [0, math.pi, 1.5 * math.pi, 0.5 * math.pi], atol=1e-12)
    two = ((0.1, 0.1), (0.9, 0.9))
    th = ref.naive_theta(np.array([[0.2, 0.2], [0.8, 0.8]]), two)
    np.testing.assert_allclose(th, [1.25 * math.pi, 0.25 * math.pi])


# ----------------------------------------------------------------------------- grid fields
def test_grid_centers_and_gradient_convention():
    G = 12
    c = ref.grid_centers(G)
    np.testing.assert_allclose(c, (np.arange(G) + 0.5) / G)
    X = ref.grid_points(G)
    dx = 1 / G
    f = 2.0 * X[..., 0] - 3.0 * X[..., 1] + 0.5  # linear: exact everywhere
    g = ref.grid_gradient(f, dx)
    np.testing.assert_allclose(g[..., 0], 2.0, rtol=1e-12)
    np.testing.assert_allclose(g[..., 1], -3.0, rtol=1e-12)
    q = X[..., 0] ** 2 + X[..., 0] * X[..., 1]  # quadratic: exact inside (central differences)
    gq = ref.grid_gradient(q, dx)
    np.testing.assert_allclose(gq[1:-1, :, 0], (2 * X[..., 0] + X[..., 1])[1:-1, :], rtol=1e-12)
    np.testing.assert_allclose(gq[:, 1:-1, 1], X[:, 1:-1, 0], rtol=1e-12)
    # edges: first-order one-sided, i.e. what numpy.gradient does
    np.testing.assert_allclose(gq[0, :, 0], (q[1] - q[0]) / dx, rtol=1e-12)
    np.testing.assert_array_equal(gq[..., 0], np.gradient(q, dx)[0])


def test_kde_mass_matches_discrete_gaussian_sums():
    G, h, eps = 30, 0.07, 1e-3
    x = rng(2).random((17, 2))
    v = rng(3).normal(size=(17, 2))
    rho, u = ref.kde(x, v, G, h, eps)
    dx = 1 / G
    c = (np.arange(G) + 0.5) / G
    m = []
    for xj, yj in x:  # m_j = product of the 1-D discrete Gaussian sums
        mx = sum(math.exp(-(ci - xj) ** 2 / (2 * h * h)) for ci in c) * dx / (math.sqrt(2 * math.pi) * h)
        my = sum(math.exp(-(ci - yj) ** 2 / (2 * h * h)) for ci in c) * dx / (math.sqrt(2 * math.pi) * h)
        m.append(mx * my)
    mass = rho.sum() * dx * dx
    assert mass == pytest.approx(np.mean(m), rel=1e-12), f"grid mass {mass} vs analytic {np.mean(m)}"
    assert mass < 1, "not renormalised [S-14]: mass leaks over the walls"
    # one human far from the walls: grid mass of one Gaussian ≈ 1
    rho1, _ = ref.kde(np.array([[0.5, 0.5]]), np.zeros((1, 2)), G, h, eps)
    assert rho1.sum() * dx * dx == pytest.approx(1.0, abs=1e-9)
    # direct (non-separable) sum at one cell
    i, k = 7, 19
    z = (np.array([c[i], c[k]]) - x) / h
    H = np.exp(-0.5 * np.sum(z * z, axis=1)) / (2 * math.pi)
    assert rho[i, k] == pytest.approx(H.sum() / (len(x) * h * h), rel=1e-12)
    mom = (H[:, None] * v).sum(axis=0) / (len(x) * h * h)
    np.testing.assert_allclose(u[i, k], mom / (rho[i, k] + eps), rtol=1e-12)


def test_kde_uniform_velocity():
    x = rng(4).random((40, 2))
    v0 = np.array([0.3, -0.1])
    rho, u = ref.kde(x, np.tile(v0, (40, 1)), 20, 0.07, 1e-3)
    np.testing.assert_allclose(u, (rho / (rho + 1e-3))[..., None] * v0, rtol=1e-12)


def test_linear_velocity_reproduces_linear_field():
    G = 10
    x = np.vstack([rng(5).random((30, 2)), [[0, 0], [1, 0], [0, 1], [1, 1]]])
    A, b = np.array([[0.2, -0.1], [0.05, 0.3]]), np.array([0.01, -0.02])
    v = x @ A.T + b
    u = ref.linear_velocity(x, v, G)
    X = ref.grid_points(G)
    np.testing.assert_allclose(u, X @ A.T + b, atol=1e-12)
    # a small cluster: the corner cells lie outside the hull and get 0
    u2 = ref.linear_velocity(0.4 + 0.2 * rng(6).random((20, 2)), np.ones((20, 2)), G)
    assert np.all(u2[0, 0] == 0) and np.all(u2[-1, -1] == 0)
    assert np.allclose(u2[G // 2, G // 2], 1.0)


def test_target_density_integrates_to_one():
    G = 30
    rs = ref.target_density(((13 / 16, 0.5),), 0.085, G)
    assert rs.sum() / G ** 2 == pytest.approx(1.0, rel=1e-13)
    assert np.unravel_index(np.argmax(rs), rs.shape) == (24, 14)  # x index first: 13/16 -> cell 24
    mix = ref.target_density(((0.2, 0.2), (0.8, 0.5)), 0.085, G)
    assert mix.sum() / G ** 2 == pytest.approx(1.0, rel=1e-13)
    one = ref.target_density(((0.2, 0.2),), 0.085, G)
    two = ref.target_density(((0.8, 0.5),), 0.085, G)
    np.testing.assert_allclose(mix, 0.5 * (one + two), rtol=1e-13)


@pytest.mark.parametrize("dtype", DTYPES)
def test_conv_gradU_matches_brute_force(dtype):
    G = 9
    rho = rng(7).random((G, G)).astype(dtype)
    fast = ref.conv_gradU(rho, HP, G)
    slow = ref.conv_gradU_bruteforce(rho.astype(np.float64), HP, G)
    assert fast.dtype == dtype
    tol = 1e-12 if dtype == np.float64 else 2e-6
    np.testing.assert_allclose(fast, slow, rtol=tol, atol=tol * np.abs(slow).max())
    # explicit one-cell double loop, independent of the helper
    X = ref.grid_points(G)
    a = (2, 5)
    s = np.zeros(2)
    for i in range(G):
        for k in range(G):
            xi = X[a] - X[i, k]
            r = np.hypot(*xi)
            if r > 0:
                dU = -(HP.C_r / HP.sigma_r) * math.exp(-r / HP.sigma_r) + (HP.C_a / HP.sigma_a) * math.exp(-r / HP.sigma_a)
                s += dU * xi / r * float(rho[i, k]) / G ** 2
    np.testing.assert_allclose(fast[a], s, rtol=10 * tol, atol=tol)


def test_convective_on_linear_field():
    G = 10
    X = ref.grid_points(G)
    A = np.array([[0.2, -0.1], [0.05, 0.3]])
    u = X @ A.T  # u = A x, ∇u = A, (u·∇)u = A u
    np.testing.assert_allclose(ref.convective(u, 1 / G), u @ A.T, atol=1e-14)


def test_rbf_basis_indexing():
    G, L = 25, 5  # with G = 25 every centre is a cell centre
    phi = ref.rbf_basis(G, L, 0.2)
    assert phi.shape == (L * L, G, G)
    X = ref.grid_points(G)
    p, q = 1, 3
    m = p * L + q
    c = np.array([(p + 0.5) / L, (q + 0.5) / L])
    np.testing.assert_allclose(phi[m], np.exp(-np.sum((X - c) ** 2, -1) / (2 * 0.04)))
    assert np.unravel_index(np.argmax(phi[m]), (G, G)) == (7, 17)


# ----------------------------------------------------------------------------- controller
def _controller_inputs(seed=0, G=30):
    s = Scenario(humans=60, robots=6)
    st = initial_run(s, seed, 0)
    st["human_vel"] = 0.05 * rng(seed).normal(size=st["human_vel"].shape)
    st["robot_pos"] = 0.15 + 0.7 * rng(seed + 1).random((6, 2))
    st["robot_vel"] = 0.1 * rng(seed + 2).normal(size=(6, 2))
    rho, u = ref.kde(st["human_pos"], st["human_vel"], G, 0.07, 1e-3)
    rs = ref.target_density(s.safe_locations, 0.085, G)
    return s, st, rho, u, rs


def test_paper_direction_identities():
    s, st, rho, u, rs = _controller_inputs()
    w0 = np.zeros((2, 25))
    out = ref.paper_direction(rho, u, rs, st["robot_pos"], st["robot_theta"], st["robot_vel"],
                              w0, None, None, s)
    act = out["active"]
    assert act.any()
    n_act = act.sum()
    # eq:direction controller: Σ_i η_i D_i = -(Σ β_i) A - n' k_η B
    lhs = np.sum(out["eta_raw"] * out["D"])
    assert lhs == pytest.approx(-(out["A"] + n_act * s.gains.k_eta * out["B"]), rel=1e-10)
    assert np.all(out["eta_raw"][~act] == 0)
    assert np.all(np.abs(out["eta"]) <= s.gains.eta_max)
    np.testing.assert_allclose(out["eta"], np.clip(out["eta_raw"], -np.pi, np.pi))
    # eq:ud: |u_d| = k_rho where ∇ρ̃ is not tiny
    gn = np.linalg.norm(ref.grid_gradient(out["rho_tilde"], 1 / 30), axis=-1)
    np.testing.assert_allclose(np.linalg.norm(out["ud"], axis=-1)[gn > 1e-6], 0.05, rtol=1e-10)
    # eq:update law from ŵ = 0: ŵ = dt Γ ∫ φ ũ
    phi = ref.rbf_basis(30, 5, 0.2)
    expect = s.dt * s.gains.Gamma * np.einsum("mik,ikc->cm", phi, out["u_tilde"]) / 900
    np.testing.assert_allclose(out["w_hat"], expect, rtol=1e-12)
    # [S-3]: ∂t terms 0 at the first iteration == previous value equal to the current one
    same = ref.paper_direction(rho, u, rs, st["robot_pos"], st["robot_theta"], st["robot_vel"],
                               w0, out["ud"], None, s)
    np.testing.assert_allclose(same["Fd"], out["Fd"], rtol=1e-13, atol=1e-15)
    # Theorem 2: ŵ ≡ 0
    na = ref.paper_direction(rho, u, rs, st["robot_pos"], st["robot_theta"], st["robot_vel"],
                             np.ones((2, 25)), None, None, s, adaptive=False)
    assert np.all(na["w_hat"] == 0)


def test_paper_direction_Fd_uses_new_w():
    s, st, rho, u, rs = _controller_inputs(3)
    w = 0.01 * rng(9).normal(size=(2, 25))
    a = ref.paper_direction(rho, u, rs, st["robot_pos"], st["robot_theta"], st["robot_vel"],
                            w, None, None, s)
    b = ref.paper_direction(rho, u, rs, st["robot_pos"], st["robot_theta"], st["robot_vel"],
                            w, None, None, s, adaptive=False)
    phi = ref.rbf_basis(30, 5, 0.2)
    diff = b["Fd"] - a["Fd"]  # = φᵀŵ_new - φᵀ0
    np.testing.assert_allclose(diff, np.einsum("cm,mik->ikc", a["w_hat"], phi), atol=1e-14)


# ----------------------------------------------------------------------------- integration
UNIT_WALLS = np.array([[0, 0, 1, 0, 0], [1, 0, 1, 1, 0], [1, 1, 0, 1, 0], [0, 1, 0, 0, 0]], float)


def test_stop_at_walls_units():
    """A move across a wall stops WALL_EPS in front of it, its normal velocity reflected; a move
    inside is left alone."""
    p0 = np.array([[0.1, 0.5], [0.5, 0.5], [0.9, 0.9]])
    p1 = np.array([[-0.3, 0.5], [0.6, 0.55], [1.3, 1.1]])
    v = np.array([[-4.0, 0.0], [1.0, 0.5], [4.0, 2.0]])
    p, v2, hit = ref.stop_at_walls(p0, p1, v, UNIT_WALLS)
    np.testing.assert_array_equal(hit, [True, False, True])
    np.testing.assert_allclose(p[0], [1e-9, 0.5], atol=1e-15)
    np.testing.assert_allclose(v2[0], [4.0, 0.0])
    np.testing.assert_array_equal(p[1], p1[1])
    # the third crosses x = 1 first (at s = 1/4), before y = 1 (at s = 1/2)
    np.testing.assert_allclose(p[2], [1 - 1e-9, 0.9 + 0.05], atol=1e-8)
    np.testing.assert_allclose(v2[2], [-4.0, 2.0])
    assert ref.inside_walkable(p, UNIT_WALLS).all()


def test_stop_at_squares_units():
    """A move into a square stops in front of the face it enters by, carried with the square."""
    c0 = np.array([[0.5, 0.5]])
    c1 = np.array([[0.52, 0.5]])  # the square moves right by 0.02 in the step
    p0 = np.array([[0.44, 0.5], [0.7, 0.7]])
    p1 = np.array([[0.50, 0.5], [0.71, 0.71]])
    v = np.array([[0.6, 0.0], [0.1, 0.1]])
    p, v2, hit = ref.stop_at_obstacles(p0, p1, v, ref.Obstacles.squares(c0, 0.05),
                                       ref.Obstacles.squares(c1, 0.05))
    np.testing.assert_array_equal(hit, [True, False])
    # in the square's frame the human goes from -0.06 to -0.02 and meets the face at -0.025
    np.testing.assert_allclose(p[0], [0.52 - 0.025 - 1e-9, 0.5], atol=1e-12)
    np.testing.assert_allclose(v2[0], [-0.6, 0.0])
    np.testing.assert_array_equal(p[1], p1[1])


def test_walls_confine_short_run():
    s = Scenario(humans=60, robots=4, setup="none", controller="naive")
    st = initial_run(s, 1, 0)
    st["human_vel"] = 2.0 * rng(1).normal(size=st["human_vel"].shape)  # many wall hits
    st["robot_vel"] = 1.0 * rng(2).normal(size=st["robot_vel"].shape)
    cs = {}
    for it in range(15):
        st = ref.step(st, it, s, cs)
        st.pop("diag")
        for key in ("human_pos", "robot_pos"):
            assert np.all((st[key] >= 0) & (st[key] <= 1)), f"{key} left Ω at iteration {it}"


@pytest.mark.parametrize("setup", ["static", "dynamic"])
def test_no_human_inside_obstacle(setup):
    s = Scenario(humans=80, robots=4, setup=setup, controller="none", T=1.5)
    st = initial_run(s, 0, 0)
    st["human_vel"] = 0.5 * rng(3).normal(size=st["human_vel"].shape)
    cs, events = {}, 0
    for it in range(s.steps):
        st = ref.step(st, it, s, cs)
        events += st.pop("diag")["safeguard_events"]
        ob = ref.obstacles_at(st, (it + 1) * s.dt, s)
        inside = ob.inside(st["human_pos"])
        assert not inside.any(), f"{inside.sum()} humans inside a square after iteration {it}"
        assert not ob.inside(st["robot_pos"]).any()
    assert events > 0, "the test should exercise the safeguard"


CONTROLLERS = builtin()
SETUPS = ("none", "static", "dynamic")


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("setup", SETUPS)
def test_simulate_short(controller, setup):
    s = Scenario(humans=50, robots=4, setup=setup, controller=controller, T=2.0)
    out = ref.simulate(s, seed=0, run=1, snapshot_times=(0.0, 1.0, 2.0))
    K = s.steps
    assert out["l2_error"].shape == (K + 1,)
    assert np.all(np.isfinite(out["l2_error"])) and not out["nonfinite"]
    assert 0.0 <= out["evacuation_rate"] <= 1.0
    assert isinstance(out["safeguard_events"], int)
    assert math.isfinite(out["eta_max_raw"])
    if controller in ("naive", "none"):
        assert out["eta_max_raw"] == 0.0
    assert [sn["t"] for sn in out["snapshots"]] == [0.0, 1.0, 2.0]
    L = 0 if setup == "none" else 5
    for sn in out["snapshots"]:
        assert sn["human_pos"].shape == (50, 2) and sn["human_vel"].shape == (50, 2)
        assert sn["robot_pos"].shape == (4, 2) and sn["robot_theta"].shape == (4,)
        assert sn["rho"].shape == (30, 30) and sn["u"].shape == (30, 30, 2)
        assert sn["obs_center"].shape == (L, 2)
        assert np.all(np.isfinite(sn["rho"])) and np.all(np.isfinite(sn["u"]))
    first = out["snapshots"][0]
    init = initial_run(s, 0, 1)
    np.testing.assert_array_equal(first["human_pos"], init["human_pos"])
    rho0, _ = ref.kde(init["human_pos"], init["human_vel"], 30, 0.07, 1e-3)
    np.testing.assert_array_equal(first["rho"], rho0)
    rs = ref.target_density(s.safe_locations, 0.085, 30)
    assert out["l2_error"][0] == pytest.approx(np.sqrt(np.sum((rho0 - rs) ** 2) / 900), rel=1e-12)


def test_simulate_linear_velocity():
    s = Scenario(humans=50, robots=4, setup="static", controller="paper", T=1.0,
                 estimator=EstimatorParams(velocity="linear"))
    out = ref.simulate(s, seed=0, snapshot_times=(0.5,))
    assert not out["nonfinite"] and out["l2_error"].shape == (11,)


@pytest.mark.parametrize("controller", ["paper", "naive"])
def test_float32_end_to_end(controller):
    s = Scenario(humans=50, robots=4, setup="dynamic", controller=controller, T=1.0)
    out = ref.simulate(s, seed=0, snapshot_times=(0.5, 1.0), dtype=np.float32)
    assert not out["nonfinite"]
    for sn in out["snapshots"]:
        for key in ("human_pos", "human_vel", "robot_pos", "robot_theta", "rho", "u"):
            assert sn[key].dtype == np.float32, key
    o64 = ref.simulate(s, seed=0, snapshot_times=(0.5,))
    np.testing.assert_allclose(out["snapshots"][0]["human_pos"], o64["snapshots"][0]["human_pos"], atol=1e-3)


def test_functions_keep_float32():
    f32 = np.float32
    x = rng(8).random((20, 2)).astype(f32)
    v = rng(9).normal(size=(20, 2)).astype(f32)
    r = rng(10).random((3, 2)).astype(f32)
    th = rng(11).random(3).astype(f32)
    ob = ref.Obstacles.squares(np.array([[0.5, 0.5]]), 0.05)
    assert ref.pair_accel(x, HP).dtype == f32
    assert ref.g2(x, ob, OP).dtype == f32
    assert ob.nearest(x).dtype == f32
    assert ref.navigation_force(x, r, th, RP).dtype == f32
    assert ref.robot_accel(r, r, ob, RP).dtype == f32
    rho, u = ref.kde(x, v, 12, 0.07, 1e-3)
    assert rho.dtype == f32 and u.dtype == f32
    assert ref.linear_velocity(x, v, 12).dtype == f32
    assert ref.grid_gradient(rho, 1 / 12).dtype == f32
    assert ref.convective(u, 1 / 12).dtype == f32
    assert ref.naive_theta(r, ((0.8, 0.5),)).dtype == f32
    rs = ref.target_density(((0.8, 0.5),), 0.085, 12, f32)
    out = ref.paper_direction(rho, u, rs, r, th, r, np.zeros((2, 25), f32), None, None,
                              Scenario(grid=12))
    for key in ("eta", "eta_raw", "w_hat", "ud", "Fd", "D", "rho_tilde", "u_tilde"):
        assert out[key].dtype == f32, key
