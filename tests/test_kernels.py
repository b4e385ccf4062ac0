"""Every Taichi kernel against the NumPy reference (taichi_evac.reference), several seeds, f64 and
f32, and the whole step against the reference step for a few iterations."""
import dataclasses
import numpy as np
import pytest

from conftest import SEEDS, assert_steps_match_reference, close, dtype_of, obstacles
from taichi_evac import Scenario, Simulator
from taichi_evac.controllers import builtin
from taichi_evac.controllers.herd import HERD, HerdParams
from taichi_evac.controllers.paper import cells
from taichi_evac import reference as ref
from taichi_evac.kernels import control as kc
from taichi_evac.kernels import fields as kf
from taichi_evac.kernels import herd as kherd
from taichi_evac.kernels import humans as kh
from taichi_evac.kernels import integrate as ki
from taichi_evac.kernels import robots as kr


def _sim(precision, B=3, **kw):
    s = Scenario(precision=precision, **{"humans": 40, "robots": 5, **kw})
    return Simulator(s, runs=B, seed=7)


def _random_state(sim, seed):
    """Random positions/velocities/arrows in the workspace, returned as float64 copies."""
    rng = np.random.default_rng(seed)
    ws, dt = sim.ws, sim.ws.info.dtype
    ws.state.human_pos[:] = rng.random(ws.state.human_pos.shape).astype(dt)
    ws.state.human_vel[:] = (0.1 * rng.standard_normal(ws.state.human_vel.shape)).astype(dt)
    ws.state.robot_pos[:] = rng.random(ws.state.robot_pos.shape).astype(dt)
    ws.state.robot_vel[:] = (0.05 * rng.standard_normal(ws.state.robot_vel.shape)).astype(dt)
    ws.state.robot_theta[:] = (2 * np.pi * rng.random(ws.state.robot_theta.shape)).astype(dt)


@pytest.mark.parametrize("seed", SEEDS)
def test_pair_forces(precision, seed):
    sim = _sim(precision)
    _random_state(sim, seed)
    ws, hp = sim.ws, sim.scenario.human
    out = np.zeros_like(ws.state.human_pos)
    kh.pair_accel_kernel(ws.state.human_pos, hp.C_r, hp.sigma_r, hp.C_a, hp.sigma_a, out)
    for b in range(ws.info.dims.B):
        want = ref.pair_accel(ws.state.human_pos[b].astype(float), hp)
        close(out[b], want, precision, scale=np.abs(want).max(), what=f"seed {seed} run {b}")


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("setup", ["none", "dynamic"])
def test_human_accel(precision, seed, setup):
    """Pair forces (one-exp path) + G1 + G2 + navigation force + friction."""
    sim = _sim(precision, setup=setup, human=Scenario().human.__class__(friction=0.3))
    _random_state(sim, seed)
    s, ws = sim.scenario, sim.ws
    t = 3.7
    sim.obstacle_centers()
    from taichi_evac.kernels import obstacles as ko
    ko.obstacle_centers(ws.model, ws.outputs, t, ws.outputs.obs_center)
    kh.human_accel(ws.info, ws.model, ws.state, ws.scratch, ws.outputs, t, nav_on=True)
    for b in range(ws.info.dims.B):
        x, v = ws.state.human_pos[b].astype(float), ws.state.human_vel[b].astype(float)
        st = {k: getattr(ws.model, k)[b].astype(float) for k in ("obs_center0", "obs_motion",
                                                                     "obs_edges")}
        want = ref.pair_accel(x, s.human) + ref.g1(t, s.human)
        if setup != "none":
            want = want + ref.g2(x, ref.obstacles_at(st, t, s), s.obstacle)
        want = want + ref.navigation_force(x, ws.state.robot_pos[b].astype(float),
                                           ws.state.robot_theta[b].astype(float), s.robot)
        want = want - s.human.friction * v
        close(ws.outputs.human_acc[b], want, precision, scale=np.abs(want).max(), what=f"seed {seed}")


@pytest.mark.parametrize("seed", SEEDS)
def test_robot_accel(precision, seed):
    sim = _sim(precision, setup="static", robots=9)
    _random_state(sim, seed)
    s, ws = sim.scenario, sim.ws
    sim.obstacle_centers()
    kr.robot_accel(ws.info, ws.model, ws.state, ws.control, ws.outputs)
    for b in range(ws.info.dims.B):
        want = ref.robot_accel(ws.state.robot_pos[b].astype(float), ws.state.robot_vel[b].astype(float),
                               obstacles(ws, ws.outputs.obs_center, b, s.n_obstacles, float), s.robot)
        close(ws.outputs.robot_acc[b], want, precision, scale=np.abs(want).max(), what=f"seed {seed}")


@pytest.mark.parametrize("seed", SEEDS)
def test_kde_and_velocity_field(precision, seed):
    sim = _sim(precision, humans=120)
    _random_state(sim, seed)
    s, ws = sim.scenario, sim.ws
    kf.estimate(ws.info, ws.model, ws.state, ws.scratch, ws.outputs)
    for b in range(ws.info.dims.B):
        rho, u = ref.kde(ws.state.human_pos[b].astype(float), ws.state.human_vel[b].astype(float), s.grid,
                         s.estimator.bandwidth, s.estimator.velocity_eps)
        close(ws.outputs.rho[b], rho, precision, scale=rho.max(), what=f"rho seed {seed}")
        close(ws.outputs.u[b], u, precision, scale=np.abs(u).max(), what=f"u seed {seed}")


@pytest.mark.parametrize("seed", SEEDS)
def test_grid_gradient_and_convolution(precision, seed):
    sim = _sim(precision)
    rng = np.random.default_rng(seed)
    ws, s = sim.ws, sim.scenario
    ws.outputs.rho[:] = rng.random(ws.outputs.rho.shape).astype(ws.info.dtype) * 5
    grad = np.zeros(ws.outputs.rho.shape + (2,), ws.info.dtype)
    conv = np.zeros_like(grad)
    kf.gradient_kernel(ws.outputs.rho, grad)
    kf.conv_gradU_kernel(ws.outputs.rho, ws.model.gradU_tab, conv)
    for b in range(ws.info.dims.B):
        r = ws.outputs.rho[b].astype(float)
        g = ref.grid_gradient(r, 1.0 / s.grid)
        close(grad[b], g, precision, scale=np.abs(g).max(), what="gradient")
        c = ref.conv_gradU(r, s.human, s.grid)
        close(conv[b], c, precision, scale=np.abs(c).max(), what="conv")


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("controller", ["paper", "paper-nonadaptive"])
def test_direction_controller(precision, seed, controller):
    """u_d, ŵ, F_d, D_i, active set and η over two iterations (the second has ∂t terms)."""
    _check_direction_controller(precision, seed, controller)


@pytest.mark.parametrize("controller", ["paper", "paper-nonadaptive"])
def test_fused_controller_equals_stages(controller):
    """paper_controller_kernel (one launch, one thread per run) = the stage kernels, bit for bit,
    over three iterations (f64 only: the stage kernels are compiled for this test alone), with
    gains and K̄ that differ from run to run (both read each run's rows)."""
    base = Scenario(precision="f64", humans=90, robots=7, controller=controller)
    runs = [dataclasses.replace(
        base, gains=dataclasses.replace(base.gains, k_rho=0.05 * (1 + k), k_u=0.1 * (1 + k),
                                        Gamma=0.1 + 0.2 * k, k_eta=0.1 / (1 + k)),
        robot=dataclasses.replace(base.robot, K_radius=0.15 + 0.05 * k)) for k in range(3)]
    sims = [Simulator(base, runs=3, seed=7, run_scenarios=runs) for _ in range(2)]
    names = ("ud", "w_hat", "Fd", "Ft", "robot_D", "robot_active", "robot_eta", "eta_max_raw",
             "conv", "g_est")
    for it in range(3):
        for sim, staged in zip(sims, (False, True)):
            _random_state(sim, 40 + it)
            kf.estimate(sim.ws.info, sim.ws.model, sim.ws.state, sim.ws.scratch, sim.ws.outputs)
            (sim.controller.update_staged if staged else sim.controller.update)(sim, it == 0)
        for name in names:
            a, b = sims[0].ws.arrays()[name], sims[1].ws.arrays()[name]
            assert np.array_equal(a, b), f"{name} differs at iteration {it}"


@pytest.mark.slow  # G = 41 compiles ∇U∗ρ's FFT for P = 128: ~100 s a precision
def test_direction_controller_long_rows(precision):
    """Grid rows longer than the stages' local rows (control.ROW) go in segments: G = 41 is one
    full segment and a short one, with an edge cell in each."""
    from taichi_evac.kernels import control

    assert control.ROW < 41 < 2 * control.ROW
    _check_direction_controller(precision, 3, "paper", grid=41)


def test_direction_controller_other_lattice(precision):
    """The separable RBF contractions index ŵ as the reference does for another lattice."""
    from taichi_evac.params import ControllerGains

    _check_direction_controller(precision, 5, "paper",
                                gains=ControllerGains(rbf_lattice=3, rbf_width=0.3))


def test_rbf_factors_are_the_basis():
    from taichi_evac import tables

    s = Scenario(grid=17)
    e = tables.rbf_factors(s)  # (L, G)
    L, G = e.shape
    outer = np.einsum("pi,qk->pqik", e, e).reshape(L * L, G, G)
    np.testing.assert_allclose(outer, tables.rbf_basis(s), rtol=1e-14, atol=0)


def _check_direction_controller(precision, seed, controller, **kw):
    sim = _sim(precision, humans=150, robots=12, controller=controller, **kw)
    s, ws = sim.scenario, sim.ws
    M = s.gains.rbf_lattice ** 2
    ctrl = [dict(w=np.zeros((2, M)), ud=None, Fd=None) for _ in range(ws.info.dims.B)]
    for it in range(2):
        _random_state(sim, 100 * seed + it)
        kf.estimate(ws.info, ws.model, ws.state, ws.scratch, ws.outputs)
        sim.controller.update(sim, first=(it == 0))
        for b in range(ws.info.dims.B):
            c = ctrl[b]
            out = ref.paper_direction(ws.outputs.rho[b].astype(float), ws.outputs.u[b].astype(float),
                                      ws.rho_star_host[b], ws.state.robot_pos[b].astype(float),
                                      ws.state.robot_theta[b].astype(float), ws.state.robot_vel[b].astype(float),
                                      c["w"], c["ud"], c["Fd"], s, adaptive=(controller == "paper"))
            c.update(w=out["w_hat"], ud=out["ud"], Fd=out["Fd"])
            what = f"seed {seed} it {it} run {b}"
            close(cells(ws.paper.ud, s.grid)[b], out["ud"], precision, scale=np.abs(out["ud"]).max(), what="ud " + what)
            close(ws.state.w_hat[b], out["w_hat"], precision, scale=max(np.abs(out["w_hat"]).max(), 1e-3),
                  what="w " + what)
            close(cells(ws.paper.Fd, s.grid)[b], out["Fd"], precision, scale=np.abs(out["Fd"]).max(), what="Fd " + what)
            close(ws.paper.robot_D[b], out["D"], precision, scale=np.abs(out["D"]).max(), what="D " + what)
            # the active test and η are ill-conditioned where |D_i| is tiny: compare robots
            # that are clearly active in both
            clear = out["active"] & (np.abs(out["D"]) > 1e-3 * np.abs(out["D"]).max())
            assert np.array_equal(ws.paper.robot_active[b].astype(bool)[clear], out["active"][clear]), what
            close(ws.control.robot_eta[b][clear], out["eta"][clear], precision,
                  scale=s.gains.eta_max * (1 if precision == "f64" else 10), what="eta " + what)


@pytest.mark.parametrize("seed", SEEDS)
def test_naive_arrows(precision, seed):
    sim = _sim(precision, controller="naive",
               safe_locations=((0.8, 0.5), (0.2, 0.9)))
    _random_state(sim, seed)
    sim.controller.update(sim, first=True)
    for b in range(sim.ws.info.dims.B):
        want = ref.naive_theta(sim.ws.state.robot_pos[b].astype(float), sim.scenario.safe_locations)
        d = np.angle(np.exp(1j * (sim.ws.state.robot_theta[b] - want)))  # compare on the circle
        close(d, np.zeros_like(d), precision, scale=10, what=f"seed {seed}")


def _move_humans(ws, s, n_obs, dt):
    """The humans' move kernel; returns its events and violations (B, N)."""
    events = np.zeros(ws.state.human_pos.shape[:2], np.int32)
    viol = np.zeros_like(events)
    ki.move_humans_kernel(ws.model, ws.state, dataclasses.replace(
        ws.outputs, human_events=events, human_violations=viol, speed_peak=np.zeros(ws.info.dims.B, ws.info.dtype),
        ke_sum=np.zeros(ws.info.dims.B, ws.info.dtype)), n_obs, dt)
    return events, viol


@pytest.mark.parametrize("seed", SEEDS)
def test_integrate_walls(precision, seed):
    """Euler, then the walls' crossing check, against the reference; accelerations large enough
    that many humans would leave the room in one step."""
    sim = _sim(precision)
    _random_state(sim, seed)
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(seed + 50)
    ws.outputs.human_acc[:] = (30 * rng.standard_normal(ws.outputs.human_acc.shape)).astype(ws.info.dtype)
    x0, v0 = ws.state.human_pos.astype(float), ws.state.human_vel.astype(float)
    events, viol = _move_humans(ws, s, 0, s.dt)
    ft = dtype_of(precision)
    stopped = 0
    for b in range(ws.info.dims.B):
        v = (v0[b] + s.dt * ws.outputs.human_acc[b].astype(float)).astype(ft)
        x = (x0[b] + s.dt * v).astype(ft)
        x, v, hit = ref.stop_at_walls(x0[b].astype(ft), x, v, ws.model.walls.astype(ft))
        stopped += hit.sum()
        close(ws.state.human_pos[b], x, precision, scale=10, what=f"pos seed {seed}")
        close(ws.state.human_vel[b], v, precision, scale=np.abs(v).max(), what=f"vel seed {seed}")
        assert ((ws.state.human_pos[b] > 0) & (ws.state.human_pos[b] < 1)).all()
    assert stopped > 0 and viol.sum() == 0


_CONTROLLERS = builtin()


@pytest.mark.parametrize("controller,setup,contact", [
    *((c, setup, "paper") for c in _CONTROLLERS for setup in ("none", "dynamic")),
    ("paper", "dynamic", "stable"), ("herd", "dynamic", "stable"),  # contact is controller-blind
])
def test_whole_step_matches_reference(precision, controller, setup, contact):
    """A few whole iterations of the batched simulator against the reference step, run by run,
    for every built-in controller (the reference has each behind the same interface). The herd's
    spread phase ends after the first step, so both of its phases are compared."""
    s = Scenario(humans=60, robots=6, setup=setup, controller=controller, precision=precision,
                 contact=contact, human=Scenario().human.__class__(friction=0.2),
                 herd=HerdParams(spread_time=0.1, min_group=0.05, herders=0.5))
    assert_steps_match_reference(s, precision)


@pytest.mark.parametrize("seed", SEEDS)
def test_squares_stop_moves_as_reference(precision, seed):
    """Moves that would enter a moving square stop in front of the face they would enter by,
    carried with the square, as in the reference; none ends inside one."""
    sim = _sim(precision, setup="dynamic", humans=400)
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(seed)
    from taichi_evac.kernels import obstacles as ko
    t = 3.7
    ko.obstacle_centers(ws.model, ws.outputs, t, ws.outputs.obs_center)
    ko.obstacle_centers(ws.model, ws.outputs, t + s.dt, ws.outputs.obs_next)
    # humans around the squares (outside them) with velocities that carry many inside
    c = ws.outputs.obs_center[:, rng.integers(0, 5, 400)]
    p = c + rng.uniform(-0.06, 0.06, c.shape)
    for b in range(ws.info.dims.B):
        inside = obstacles(ws, ws.outputs.obs_center, b, 5, float).inside(p[b])
        p[b, inside] = ws.outputs.obs_center[b, 0] + 2 * s.obstacle.side
    ws.state.human_pos[:] = np.clip(p, 0.01, 0.99).astype(ws.info.dtype)
    ws.state.human_vel[:] = (0.3 * rng.standard_normal(ws.state.human_vel.shape)).astype(ws.info.dtype)
    ws.outputs.human_acc[:] = 0
    x0, v0 = ws.state.human_pos.copy(), ws.state.human_vel.copy()
    events, viol = _move_humans(ws, s, 5, s.dt)
    total = 0
    for b in range(ws.info.dims.B):
        x = x0[b] + s.dt * v0[b]
        x, v, hit = ref.stop_at_obstacles(x0[b], x, v0[b], obstacles(ws, ws.outputs.obs_center, b, 5),
                                          obstacles(ws, ws.outputs.obs_next, b, 5))
        x, v, _ = ref.stop_at_walls(x0[b], x, v, ws.model.walls.astype(x.dtype))
        assert hit.sum() == events[b].sum() and hit.sum() > 0
        total += hit.sum()
        close(ws.state.human_pos[b], x, precision, scale=10, what=f"pos seed {seed}")
        close(ws.state.human_vel[b], v, precision, scale=np.abs(v).max(), what=f"vel seed {seed}")
        assert not obstacles(ws, ws.outputs.obs_next, b, 5).inside(ws.state.human_pos[b]).any()
    assert viol.sum() == 0


@pytest.mark.parametrize("seed", SEEDS)
def test_robot_accel_with_command(precision, seed):
    """τ = (c f + u - ν ṙ)/m with a controller's command u and coverage weight c."""
    sim = _sim(precision, setup="static", robots=9)
    _random_state(sim, seed)
    s, ws = sim.scenario, sim.ws
    rng = np.random.default_rng(seed + 9)
    ws.control.robot_cmd[:] = (0.2 * rng.standard_normal(ws.control.robot_cmd.shape)).astype(ws.info.dtype)
    ws.control.robot_cover[:] = rng.random(ws.control.robot_cover.shape).astype(ws.info.dtype)
    sim.obstacle_centers()
    kr.robot_accel(ws.info, ws.model, ws.state, ws.control, ws.outputs)
    for b in range(ws.info.dims.B):
        want = ref.robot_accel(ws.state.robot_pos[b].astype(float), ws.state.robot_vel[b].astype(float),
                               obstacles(ws, ws.outputs.obs_center, b, s.n_obstacles, float), s.robot,
                               cmd=ws.control.robot_cmd[b].astype(float),
                               cover=ws.control.robot_cover[b].astype(float), walls=ws.model.walls)
        close(ws.outputs.robot_acc[b], want, precision, scale=np.abs(want).max(), what=f"seed {seed}")


def _herd_state(sim, seed):
    """A crowd in clumps around the room, robots scattered, humans moving: every herding mode."""
    rng = np.random.default_rng(seed)
    ws, dt = sim.ws, sim.ws.info.dtype
    B, N, n = ws.state.human_pos.shape[0], ws.state.human_pos.shape[1], ws.state.robot_pos.shape[1]
    centres = rng.random((B, 4, 2))
    spread = np.array([0.01, 0.03, 0.08, 0.2])
    k = rng.integers(0, 4, (B, N))
    pos = centres[np.arange(B)[:, None], k] + spread[k][..., None] * rng.standard_normal((B, N, 2))
    ws.state.human_pos[:] = np.clip(pos, 0, 1).astype(dt)
    ws.state.human_vel[:] = (0.05 * rng.standard_normal(ws.state.human_vel.shape)).astype(dt)
    ws.state.robot_pos[:] = rng.random((B, n, 2)).astype(dt)
    ws.state.robot_theta[:] = (2 * np.pi * rng.random((B, n))).astype(dt)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("set_arrows", [True, False])
@pytest.mark.parametrize("t", [0.0, 12.0])
def test_herd_command(precision, seed, set_arrows, t):
    """The herding law (groups, modes, herding points, spring, arrows) against the reference."""
    h = HerdParams(min_group=0.02, compact_radius=0.1, sensing_radius=0.35, herders=0.75)
    sim = _sim(precision, humans=150, robots=8, controller="herd", herd=h)
    _herd_state(sim, seed)
    s, ws = sim.scenario, sim.ws
    th0 = ws.state.robot_theta.copy()
    kherd.herd(HERD, ws.info, ws.model, ws.state, ws.control, ws.herd, t, set_arrows=set_arrows)
    modes = set()
    for b in range(ws.info.dims.B):
        want = ref.herd_command(ws.state.human_pos[b].astype(float), ws.state.human_vel[b].astype(float),
                                ws.state.robot_pos[b].astype(float), th0[b].astype(float), t, s,
                                set_arrows=set_arrows)
        what = f"seed {seed} run {b}"
        np.testing.assert_array_equal(ws.herd.robot_mode[b], want["mode"], err_msg=what)
        np.testing.assert_array_equal(ws.herd.human_reached[b].astype(bool), want["reached"],
                                      err_msg=what)
        close(ws.herd.robot_target[b], want["target"], precision, what=what)
        close(ws.control.robot_cmd[b], want["cmd"], precision, scale=0.2, what=what)
        close(ws.control.robot_cover[b], want["cover"], precision, what=what)
        d = np.angle(np.exp(1j * (ws.state.robot_theta[b] - want["theta"])))
        close(d, np.zeros_like(d), precision, scale=10, what=f"theta {what}")
        modes |= set(want["mode"].tolist())
    assert modes == ({0} if t < s.herd.spread_time else {1, 2, 3}), modes


@pytest.mark.parametrize("seed", SEEDS)
def test_stable_contact_move(precision, seed):
    """contact = "stable": the sub-stepped move near moving squares against the reference."""
    sim = _sim(precision, setup="dynamic", humans=300, contact="stable")
    ws, s = sim.ws, sim.scenario
    rng = np.random.default_rng(seed)
    t = 4.3
    from taichi_evac.kernels import obstacles as ko
    ko.obstacle_centers(ws.model, ws.outputs, t, ws.outputs.obs_center)
    ko.obstacle_centers(ws.model, ws.outputs, t + s.dt, ws.outputs.obs_next)
    c = ws.outputs.obs_center[:, rng.integers(0, 5, 300)]  # humans around the squares, and far away
    near = c + rng.uniform(-0.07, 0.07, c.shape)
    far = rng.random(c.shape)
    p = np.clip(np.where(rng.random(c.shape[:2])[..., None] < 0.7, near, far), 0.01, 0.99)
    ws.state.human_pos[:] = p.astype(ws.info.dtype)
    for b in range(ws.info.dims.B):  # start outside the squares, as the simulator keeps them
        inside = obstacles(ws, ws.outputs.obs_center, b, 5).inside(ws.state.human_pos[b])
        ws.state.human_pos[b, inside] = ws.outputs.obs_center[b, 0] + s.obstacle.side
    ws.state.human_vel[:] = (0.3 * rng.standard_normal(ws.state.human_vel.shape)).astype(ws.info.dtype)
    ws.outputs.human_acc[:] = (0.05 * rng.standard_normal(ws.outputs.human_acc.shape)).astype(ws.info.dtype)
    x0, v0, a0 = ws.state.human_pos.copy(), ws.state.human_vel.copy(), ws.outputs.human_acc.copy()
    events = np.zeros(ws.state.human_pos.shape[:2], np.int32)
    viol = np.zeros_like(events)
    ki.integrate_humans_stable_kernel(ws.model, ws.state, dataclasses.replace(
        ws.outputs, human_events=events, human_violations=viol,
        speed_peak=np.zeros(ws.info.dims.B, ws.info.dtype),
        ke_sum=np.zeros(ws.info.dims.B, ws.info.dtype)), 5, t, s.dt)
    assert viol.sum() == 0
    for b in range(ws.info.dims.B):
        st = {k: getattr(ws.model, k)[b].astype(x0.dtype) for k in ("obs_center0", "obs_motion",
                                                                      "obs_edges")}
        x, v = ref.stable_contact(x0[b], v0[b], a0[b], st, t, s)
        x, v, _ = ref.stop_at_obstacles(x0[b], x, v, obstacles(ws, ws.outputs.obs_center, b, 5),
                                        obstacles(ws, ws.outputs.obs_next, b, 5))
        x, v, _ = ref.stop_at_walls(x0[b], x, v, ws.model.walls.astype(x.dtype))
        # the sub-steps accumulate rounding near the stiff squares: a few more ulps in f32
        close(ws.state.human_pos[b], x, precision, scale=10, what=f"pos seed {seed}")
        close(ws.state.human_vel[b], v, precision, scale=10 * np.abs(v).max(), what=f"vel seed {seed}")
