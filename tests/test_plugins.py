"""A controller plugin written in this file, registered as the built-ins are: its parameter table
(one per-run parameter), its array part, its Taichi kernel and its NumPy reference. The simulator,
the config loader, PER_RUN_KEYS and the CLI find it through the registries alone."""
from dataclasses import dataclass, replace

import numpy as np
import pytest
import taichi as ti
from conftest import assert_config_error, assert_steps_match_reference

from taichi_evac import Scenario, Simulator, scenario_from_dict, scenario_to_dict
from taichi_evac.controllers import Controller, available, builtin, register
from taichi_evac.geometry import layout
from taichi_evac.model import Arrays
from taichi_evac.params import PER_RUN_KEYS, batch_key
from taichi_evac.plugins import param, param_table
from taichi_evac.reference.control import RefController, reference
from taichi_evac.simulation import simulate_runs


@param_table("turn", title="turning arrows")
@dataclass(frozen=True, kw_only=True)
class TurnParams:
    """Arrows that turn toward the nearest safe location: η = rate · sin(φ - θ)."""

    rate: float = param(0.8, gt=0)  # rad/s at a right angle; per run; its own column


TURN = TurnParams.ROWS


@dataclass
class TurnArrays(Arrays):
    turn_par: object  # the parameter row (TURN), per run
    turn_goal: object  # φ: the direction of each robot's nearest safe location

    SHAPES = {"turn_par": f"B, {len(TURN)}", "turn_goal": "B, n"}
    ROWS = (TURN,)


@ti.kernel
def turn_kernel(
    robot_pos: ti.types.ndarray(ndim=3),  # (B, n, 2)
    robot_theta: ti.types.ndarray(ndim=2),  # (B, n)
    safe: ti.types.ndarray(ndim=2),  # (S, 2)
    par: ti.types.ndarray(ndim=2),  # (B, 1) TURN
    # outputs
    goal: ti.types.ndarray(ndim=2),  # (B, n) φ
    robot_eta: ti.types.ndarray(ndim=2),  # (B, n)
):
    for b, i in ti.ndrange(robot_pos.shape[0], robot_pos.shape[1]):
        best, bd = 0, 0.0
        for k in range(safe.shape[0]):
            dx, dy = safe[k, 0] - robot_pos[b, i, 0], safe[k, 1] - robot_pos[b, i, 1]
            d2 = dx * dx + dy * dy
            if k == 0 or d2 < bd:
                best, bd = k, d2
        phi = ti.atan2(safe[best, 1] - robot_pos[b, i, 1], safe[best, 0] - robot_pos[b, i, 0])
        goal[b, i] = phi
        robot_eta[b, i] = par[b, TURN.rate] * ti.sin(phi - robot_theta[b, i])


@register("turn", params=(TurnParams,), parts={"turn": TurnArrays})
class Turn(Controller):
    def update(self, sim, first):
        ws = sim.ws
        turn_kernel(ws.state.robot_pos, ws.state.robot_theta, ws.model.safe, ws.turn.turn_par,
                    ws.turn.turn_goal, ws.control.robot_eta)


def turn_goal(robot_pos, safe):
    """φ_i toward the nearest safe location, (n, 2) -> (n,)."""
    d = np.asarray(safe, robot_pos.dtype)[None] - robot_pos[:, None]  # (n, S, 2)
    v = d[np.arange(len(robot_pos)), np.argmin(np.sum(d * d, axis=-1), axis=1)]
    return np.arctan2(v[:, 1], v[:, 0])


@reference("turn")
class RefTurn(RefController):
    def update(self, obs):
        out = super().update(obs)
        th = obs["robot_theta"]
        phi = turn_goal(obs["robot_pos"], layout(self.scenario).safe)
        out["eta"] = (self.scenario.turn.rate * np.sin(phi - th)).astype(th.dtype)
        return out


def _scenario(precision="f64", rate=1.3, **kw):
    return Scenario(humans=40, robots=5, controller="turn", T=1.0, precision=precision,
                    turn=TurnParams(rate=rate), **kw)


def test_registered_like_a_builtin():
    assert "turn" in available() and "turn" not in builtin()
    assert "turn.rate" in PER_RUN_KEYS
    assert Scenario().turn == TurnParams() and _scenario().turn.rate == 1.3
    assert replace(_scenario(), turn=TurnParams()) == replace(_scenario(), turn=TurnParams())
    assert replace(_scenario(), turn=TurnParams()).turn.rate == 0.8
    # the per-run value leaves the batch key alone
    assert batch_key(_scenario(rate=0.5)) == batch_key(_scenario(rate=2.0))


def test_config_reads_its_table():
    s = scenario_from_dict({"controller": "turn", "turn": {"rate": 2.5}})
    assert s.controller == "turn" and s.turn.rate == 2.5
    assert scenario_to_dict(s)["turn"] == {"rate": 2.5}
    assert scenario_from_dict(scenario_to_dict(s)) == s


def test_a_plugin_at_its_defaults_leaves_other_scenarios_dicts_alone():
    """Importing a plugin must not change the dict (and so a study's config hash) of a scenario
    that leaves its table at the defaults: a spawned worker without the plugin gets the same."""
    d = scenario_to_dict(Scenario(controller="paper"))
    assert "turn" not in d and "herd" in d  # the package's own tables are always there
    assert scenario_from_dict(d) == Scenario(controller="paper")
    assert scenario_to_dict(Scenario(turn=TurnParams(rate=2.0)))["turn"] == {"rate": 2.0}


@pytest.mark.parametrize("d, key, says", [
    ({"turn": {"rate": -1.0}}, "turn.rate", "must be > 0"),
    ({"turn": {"rate": 0}}, "turn.rate", "must be > 0"),
    ({"turn": {"rate": "fast"}}, "turn.rate", "expected a number"),
    ({"turn": {"speed": 1.0}}, "turn.speed", "unknown key; allowed: rate"),
])
def test_config_rejects_bad_values(d, key, says):
    assert_config_error(d, key, says)


def test_cli_options_of_its_table(capsys):
    from taichi_evac.cli import main

    assert main(["run", "--controller", "turn", "--rate", "-2", "--T", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("turn.rate: must be > 0, got -2.0") and "\n" not in err, err


def test_steps_match_reference(precision):
    assert_steps_match_reference(_scenario(precision), precision)


def test_its_part_and_row(precision):
    """The workspace allocates the plugin's part and fills its row; the arrows turn toward the
    nearest safe location (|φ - θ| shrinks), and φ is the reference's."""
    sim = Simulator(_scenario(precision), runs=2, seed=1)
    ws = sim.ws
    assert ws.parts["turn"] is TurnArrays and not hasattr(ws, "turn_par")
    assert ws.turn.turn_par.shape == (2, 1)
    assert (ws.turn.turn_par[:, TURN.rate] == 1.3).all()
    gap0 = np.abs(np.angle(np.exp(1j * (turn_goal(ws.state.robot_pos[0], ws.model.safe)
                                         - ws.state.robot_theta[0]))))
    sim.step(9)
    before = ws.state.robot_pos[0].copy()  # the kernel reads the positions at the step's start
    sim.step(1)
    tol = 1e-12 if precision == "f64" else 1e-5
    want = turn_goal(before, ws.model.safe)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ws.turn.turn_goal[0] - want))), 0, atol=tol)
    phi = turn_goal(ws.state.robot_pos[0], ws.model.safe)
    gap = np.abs(np.angle(np.exp(1j * (phi - ws.state.robot_theta[0]))))
    assert (gap[gap0 > 0.1] < gap0[gap0 > 0.1]).all(), (gap0, gap)


def test_per_run_rate_is_bit_identical_to_alone():
    runs = [_scenario(rate=r) for r in (0.3, 2.0)]
    both = simulate_runs(runs, seed=2)
    for b, s in enumerate(runs):
        alone = simulate_runs([s], seed=2, run_indices=[b])
        np.testing.assert_array_equal(both.l2_error[b], alone.l2_error[0])
        np.testing.assert_array_equal(both.evacuation_rate[b], alone.evacuation_rate[0])
    assert not np.array_equal(both.l2_error[0], both.l2_error[1])
