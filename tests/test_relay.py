"""The relay controller: kernel against its reference over seeds (f64, f32), the whole step, the
exploration of every room from any start, determinism, bad values."""
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from conftest import SEEDS, assert_config_error, assert_steps_match_reference, close
from taichi_evac import Simulator, scenario_from_dict, simulate
from taichi_evac.controllers.relay import RELAY
from taichi_evac.geometry import layout
from taichi_evac.kernels import relay as krelay
from taichi_evac.reference import relay as rrelay

PLANS = Path(__file__).resolve().parents[1] / "configs" / "plans"
BUILDING = dict(geometry=dict(file=str(PLANS / "building.wkt"), length_unit=40.0,
                              robot_start=[17.5, 5.3]),
                safe_locations=[[1.5, 7.0], [38.5, 7.0]], grid=40, evac_radius=0.1,
                robot=dict(start_spacing=0.02))


def _row_wkt(k, side=6.0, wall=0.3, width=1.2, ys=(1.0, 3.5, 2.2)):
    """k square rooms of side `side` m in a row, walls `wall` thick, each pair joined by a door
    `width` wide (as tests/test_routegraph.py makes them)."""
    parts = []
    for i in range(k):
        x = i * (side + wall)
        parts.append(box(x, 0, x + side, side))
        if i < k - 1:
            y = ys[i % len(ys)]
            parts.append(box(x + side - 1e-9, y, x + side + wall + 1e-9, y + width))
    return shapely.to_wkt(shapely.union_all(parts).simplify(1e-7), rounding_precision=6)


ROW = dict(geometry=dict(walkable=_row_wkt(4), length_unit=25.0, robot_start=[3.0, 3.0]),
           safe_locations=[[1.0, 3.0]], grid=40, evac_radius=0.1, robot=dict(start_spacing=0.01))


def _scenario(plan, **kw):
    d = {**plan, "controller": "relay", "geometry": dict(plan["geometry"]), **kw}
    return scenario_from_dict(d)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("every", [1, 5])
def test_steps_match_reference(precision, seed, every):
    """Whole iterations on the building plan against the reference step (the host assignment
    shared, the per-robot law in each), the roles given each step (every = 1) or once."""
    s = _scenario(BUILDING, humans=60, robots=6, precision=precision,
                  human=dict(friction=0.5), relay=dict(every=every))
    assert_steps_match_reference(s, precision, seed=seed)


def _spread_state(sim, seed):
    """Humans over the walkable area in clumps, robots at random walkable points, moving."""
    rng = np.random.default_rng(seed)
    ws, dt = sim.ws, sim.ws.info.dtype
    lay = ws.info.layout
    B, N = ws.state.human_pos.shape[:2]
    n = ws.state.robot_pos.shape[1]

    def walkable(k):
        out = []
        while len(out) < k:
            p = rng.random((4 * k, 2)) * [1.0, 0.35]
            out += list(p[lay.contains(p)])
        return np.array(out[:k])

    centres = walkable(B * 6).reshape(B, 6, 2)
    pick = rng.integers(0, 6, (B, N))
    pos = centres[np.arange(B)[:, None], pick] + 0.01 * rng.standard_normal((B, N, 2))
    for b in range(B):
        bad = ~lay.contains(pos[b])
        pos[b, bad] = centres[b, pick[b, bad]]
    ws.state.human_pos[:] = pos.astype(dt)
    ws.state.human_vel[:] = (0.05 * rng.standard_normal((B, N, 2))).astype(dt)
    ws.state.robot_pos[:] = walkable(B * n).reshape(B, n, 2).astype(dt)
    ws.state.robot_theta[:] = (2 * np.pi * rng.random((B, n))).astype(dt)


@pytest.mark.parametrize("seed", SEEDS)
def test_relay_command_matches_reference(precision, seed):
    """The kernel's waypoints, modes, targets, commands, coverage weights and arrows against
    relay_command, on roles from the host assignment (random crowds and robots)."""
    s = _scenario(BUILDING, humans=200, robots=10, precision=precision,
                  relay=dict(sensing_radius=0.15))
    sim = Simulator(s, runs=3, seed=seed)
    _spread_state(sim, seed)
    ws = sim.ws
    plan = rrelay.relay_plan(ws.info.layout)
    B = ws.info.dims.B
    th0 = ws.state.robot_theta.copy()
    want_in = []
    for b in range(B):
        p = rrelay.scenario_params(s, ws.info.dtype)
        a = rrelay.assign(plan, rrelay.RoomMemory(plan), None,
                          ws.state.human_pos[b].astype(float), ws.state.robot_pos[b].astype(float),
                          p)
        ws.relay.robot_role[b], ws.relay.robot_room[b] = a["role"], a["room"]
        ws.relay.robot_path[b], ws.relay.robot_path_len[b] = a["path"], a["path_len"]
        ws.relay.robot_wp[b] = 0
        want_in.append(a)
    krelay.relay(RELAY, ws.info, ws.model, ws.state, ws.control, ws.relay, 0.0)
    modes = set()
    for b, a in enumerate(want_in):
        want = rrelay.relay_command(ws.state.human_pos[b], ws.state.human_vel[b],
                                    ws.state.robot_pos[b], th0[b], a["role"], a["room"],
                                    a["path"].astype(ws.info.dtype), a["path_len"],
                                    np.zeros(10, np.int32), plan.cell_room, s)
        what = f"seed {seed} run {b}"
        np.testing.assert_array_equal(ws.relay.robot_wp[b], want["wp"], err_msg=what)
        np.testing.assert_array_equal(ws.relay.robot_mode[b], want["mode"], err_msg=what)
        # a drive point lies 2 R behind the group, R² = E|x|² - |c|² (cancels in f32): atol 2e-5
        close(ws.relay.robot_target[b], want["target"], precision, what=what)
        close(ws.control.robot_cmd[b], want["cmd"], precision, what=what)
        close(ws.control.robot_cover[b], want["cover"], precision, what=what)
        d = np.angle(np.exp(1j * (ws.state.robot_theta[b] - want["theta"])))
        close(d, np.zeros_like(d), precision, scale=10, what=f"theta {what}")
        modes |= set(want["mode"].tolist())
    assert {krelay.TRAVEL, krelay.COLLECT} <= modes, modes


def _first_visits(s, T):
    """The first time (s) each room of the plan holds a robot, inf if none did by T."""
    sim = Simulator(s, runs=1, seed=0)
    plan = rrelay.relay_plan(layout(s))
    first = np.full(plan.R, np.inf)
    while sim.t <= T:
        q = plan.cell_room.reshape(-1)[plan.cells(sim.state.robot_pos[0].astype(float))]
        first[q] = np.minimum(first[q], sim.t)
        if np.isfinite(first).all() or sim.iteration >= s.steps:
            break
        sim.step()
    return first


#: every room holds a robot within this time (s), from any start, with one robot
EXPLORE_T = 30.0


@pytest.mark.parametrize("plan,rooms", [(BUILDING, 5), (ROW, 4)], ids=["building", "row-of-4"])
def test_every_room_is_reached_from_any_start(plan, rooms):
    """Exploration on the walkable area as a graph: one robot started at any room's centre, with
    a sensing radius too short to see a room whole from outside it (2 m in the building, 1.25 m
    in the row), passes the doors and stands in every room within EXPLORE_T (measured: at most
    24.6 s, the row started in its second room)."""
    base = _scenario(plan, humans=1, robots=1, T=EXPLORE_T + 1, precision="f32",
                     relay=dict(sensing_radius=0.05))
    lay = layout(base)
    centres = rrelay.relay_plan(lay).centres
    assert len(centres) == rooms
    for c in centres:
        geo = {**plan["geometry"], "robot_start": list(lay.to_plan(c))}
        s = _scenario(plan, humans=1, robots=1, T=EXPLORE_T + 1, precision="f32",
                      relay=dict(sensing_radius=0.05), geometry=geo)
        first = _first_visits(s, EXPLORE_T)
        assert np.all(first <= EXPLORE_T), (np.round(lay.to_plan(c), 1), first)


def test_deterministic_alone_or_in_a_batch():
    """A relay run is a function of (scenario, seed): the same twice on the building plan, and
    alone or in a batch (on the unit square: the plan's masked KDE rounds differently with the
    batch's size, for every controller)."""
    s = _scenario(BUILDING, humans=80, robots=4, T=3.0)
    a, b = simulate(s, runs=2, seed=5), simulate(s, runs=2, seed=5)
    assert np.array_equal(a.l2_error, b.l2_error)
    assert np.array_equal(a.kinetic_energy, b.kinetic_energy)
    s = scenario_from_dict(dict(controller="relay", humans=80, robots=4, T=3.0))
    a = simulate(s, runs=3, seed=5)
    alone = simulate(s, runs=1, seed=5, run_indices=[2])
    assert np.array_equal(alone.l2_error[0], a.l2_error[2])
    assert alone.kinetic_energy[0] == a.kinetic_energy[2]


@pytest.mark.parametrize("key,value,says", [
    ("signposts", 2, "<= 1"), ("every", 0, ">= 1"), ("sensing_radius", 0, "> 0"),
    ("keepers", -1, ">= 0")])
def test_bad_values(key, value, says):
    assert_config_error({"controller": "relay", "relay": {key: value}}, f"relay.{key}", says)
