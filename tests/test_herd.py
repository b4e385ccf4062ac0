"""The herding controllers and the "stable" obstacle contact: physics, determinism, bad values."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import obstacles
from taichi_evac import ConfigError, Scenario, Simulator, runtime, scenario_from_dict, simulate
from taichi_evac import reference as ref
from taichi_evac.params import HerdParams, ObstacleParams


def test_herd_deterministic_across_threads_and_batches():
    """A herd run is a function of (scenario, seed): alone or in a batch, 1 thread or 2."""
    s = Scenario(humans=60, robots=6, setup="dynamic", controller="herd", contact="stable", T=4.0,
                 herd=HerdParams(spread_time=1.0, min_group=0.05, herders=0.5))
    a = simulate(s, runs=6, seed=2)
    alone = simulate(s, runs=1, seed=2, run_indices=[4])
    assert np.array_equal(alone.l2_error[0], a.l2_error[4])
    assert alone.peak_speed[0] == a.peak_speed[4]
    runtime.ensure("cpu", "f64", threads=1)
    try:
        one = simulate(s, runs=6, seed=2)
    finally:
        runtime.ensure("cpu", "f64", threads=2)
    assert np.array_equal(one.l2_error, a.l2_error)
    assert np.array_equal(one.kinetic_energy, a.kinetic_energy)


def test_diagnostics_match_reference():
    """peak_speed and kinetic_energy of a short run, against the reference's own run."""
    s = Scenario(humans=40, robots=4, setup="static", controller="herd", T=1.0,
                 herd=HerdParams(spread_time=0.3, min_group=0.05, herders=0.5))
    r = simulate(s, runs=2, seed=1)
    for b in range(2):
        want = ref.simulate(s, seed=1, run=b)
        np.testing.assert_allclose(r.peak_speed[b], want["peak_speed"], rtol=1e-9)
        np.testing.assert_allclose(r.kinetic_energy[b], want["kinetic_energy"], rtol=1e-9)
        np.testing.assert_allclose(r.evacuation_rate[b], want["evacuation_rate"])


def _one_human_at_a_square(contact, speed=0.3):
    """One human (and no pair, navigation or G1 force) thrown at a static square."""
    s = Scenario(humans=1, robots=1, setup="static", controller="none", contact=contact,
                 T=6.0, human=Scenario().human.__class__(g1_amplitude=0.0),
                 robot=Scenario().robot.__class__(start_origin=0.02))
    sim = Simulator(s, runs=1, seed=0)
    c = sim.obstacle_centers()[0, 0]
    ws = sim.ws
    ws.state.human_pos[0, 0] = c - np.array([0.1, 0.0])  # left of the square, heading for its face
    ws.state.human_vel[0, 0] = [speed, 0.0]
    peak = 0.0
    for _ in range(s.steps):
        sim.step()
        peak = max(peak, float(np.linalg.norm(ws.state.human_vel[0, 0])))
        assert not obstacles(ws, sim.obstacle_centers(), 0, 5).inside(ws.state.human_pos[0]).any()
    return peak, float(np.linalg.norm(ws.state.human_vel[0, 0]))


def test_stable_contact_injects_no_energy():
    """G2 is conservative: with "stable" the human leaves the square at the speed it came with
    (the potential gives back what it took); the explicit step launches it."""
    peak_stable, out_stable = _one_human_at_a_square("stable")
    peak_paper, out_paper = _one_human_at_a_square("paper")
    assert abs(out_stable - 0.3) < 0.01 * 0.3, out_stable
    assert peak_stable < 0.3 * 1.01
    assert out_paper > 1.5 * 0.3, out_paper  # the defect that "stable" removes


@pytest.mark.parametrize("setup", ["static", "dynamic"])
def test_stable_contact_confines_and_bounds_speed(setup):
    """Under "stable" no human is inside a square at any iteration, and the run's peak human
    speed stays within what the model's own forces account for: the runs' peak without obstacles
    (×1.5), or the speed that G2's potential gives a human starting at a square's face,
    √(2 V(0)) with V(0) = 1.5 k/floor - k/range [S-7] (the explicit step: far above)."""
    base = dict(humans=120, robots=6, controller="naive", T=12.0)
    free = simulate(Scenario(**base), runs=4, seed=3).peak_speed
    s = Scenario(**base, setup=setup, contact="stable")
    sim = Simulator(s, runs=4, seed=3)
    for _ in range(s.steps):
        sim.step()
        c = sim.obstacle_centers()[:, : s.n_obstacles]
        inside = np.all(np.abs(sim.state.human_pos[:, :, None, :] - c[:, None]) < s.obstacle.side / 2,
                        axis=-1)
        assert not inside.any(), f"t={sim.t}"
    stable = sim.result().peak_speed
    paper = simulate(Scenario(**base, setup=setup), runs=4, seed=3).peak_speed
    op = s.obstacle
    v_face = np.sqrt(2 * (1.5 * op.g2_strength / op.g2_floor - op.g2_strength / op.g2_range))
    assert np.median(stable) < max(1.5 * np.median(free), 1.1 * v_face), (stable, free, v_face)
    assert np.median(paper) > 2 * np.median(stable), (paper, stable)


def test_herd_gets_a_crowd_out():
    """The herding controller evacuates far more than no guidance in a short run."""
    base = dict(humans=100, robots=10, T=30.0, precision="f32")
    herd = simulate(Scenario(**base, controller="herd"), runs=4, seed=0).evacuation_rate
    none = simulate(Scenario(**base, controller="none"), runs=4, seed=0).evacuation_rate
    assert herd.mean() > none.mean() + 0.3, (herd, none)


def test_user_position_law_plugs_in():
    """A user's controller moves the robots through robot_cmd / robot_cover."""
    from taichi_evac.controllers import Controller, register

    @register("test-to-centre")
    class ToCentre(Controller):
        def update(self, sim, first):
            ws = sim.ws
            ws.control.robot_cover[:] = 0.0  # no coverage repulsion
            ws.control.robot_cmd[:] = 0.5 - ws.state.robot_pos  # a spring to the centre of the room

    s = Scenario(humans=20, robots=3, controller="test-to-centre", T=30.0)
    sim = Simulator(s, runs=1, seed=0)
    sim.run()
    np.testing.assert_allclose(sim.state.robot_pos[0], 0.5, atol=1e-3)


@pytest.mark.parametrize("d, key, allowed", [
    ({"herd": {"sensing_radius": -0.1}}, "herd.sensing_radius", "> 0"),
    ({"herd": {"delta": -0.01}}, "herd.delta", ">= 0"),
    ({"herd": {"radius": 1}}, "herd.radius", "unknown key"),
    ({"contact": "soft"}, "contact", "paper, stable"),
    ({"obstacle": {"contact_substeps": 0}}, "obstacle.contact_substeps", "positive integer"),
])
def test_bad_herd_and_contact_values(d, key, allowed):
    with pytest.raises(ConfigError) as e:
        scenario_from_dict(d)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(key + ":") and allowed in msg, msg


def test_cli_herd_json():
    """`taichi-evac run --controller herd --contact stable --json` with herding options."""
    out = subprocess.run(
        [sys.executable, "-m", "taichi_evac.cli", "run", "--controller", "herd", "--humans", "30",
         "--robots", "4", "--setup", "static", "--contact", "stable", "--T", "2", "--runs", "2",
         "--sensing-radius", "0.3", "--delta", "0.05", "--spread-time", "1", "--json"],
        capture_output=True, text=True, check=True)
    rec = json.loads(out.stdout)
    assert len(rec["peak_speed"]) == 2 and len(rec["kinetic_energy"]) == 2
    assert rec["scenario"]["contact"] == "stable"
    assert rec["scenario"]["herd"]["sensing_radius"] == 0.3
    assert rec["scenario"]["herd"]["spread_time"] == 1.0
    bad = subprocess.run([sys.executable, "-m", "taichi_evac.cli", "run", "--delta", "-1"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.strip().endswith("herd.delta: must be >= 0, got -1.0")
