"""JuPedSim as the walking pedestrians' engine (human.engine = "jupedsim"): the config's checks
(without JuPedSim too), the coupling against our Taichi engine (exact at one sub-step a control
step, RiMEA test 1, a room left through a door), determinism, the plan as JuPedSim's geometry,
sweeps with the engine on an axis, and the command line."""
import json
import sys

import numpy as np
import pytest

from conftest import assert_config_error
from taichi_evac import HumanParams, Scenario, Simulator, runtime
from taichi_evac.config import scenario_from_dict
from taichi_evac.geometry import Geometry
from taichi_evac.human_models import SfmParams

MODELS = ("sfm", "cfsm")
#: a convex room in metres, its exit's disc (1 m) about (9.5, 4)
CONVEX = "POLYGON ((0 0, 10 0, 10 8, 0 8, 0 0))"


def door_room(width: float) -> str:
    """A 10 × 10 m room whose door (``width`` m, in a 0.2 m thick wall) opens on a 3.8 × 6 m
    hall holding the exit (13, 5)."""
    lo, hi = 5 - width / 2, 5 + width / 2
    return (f"POLYGON ((0 0, 10 0, 10 {lo}, 10.2 {lo}, 10.2 2, 14 2, 14 8, 10.2 8, 10.2 {hi}, "
            f"10 {hi}, 10 10, 0 10, 0 0))")


def room_scenario(model, engine, humans, T, walkable=CONVEX, safe=(9.5, 4.0), radius_m=1.0,
                  start=None, precision="f64", dt=0.1, **human):
    extent = 14.0 if walkable != CONVEX else 10.0
    # JuPedSim's SFM has its own wall friction (+v_i): the Taichi engine takes it too, to compare
    tables = dict(sfm=SfmParams(wall_friction="jupedsim")) if model == "sfm" else {}
    return Scenario(humans=humans, robots=1, T=T, dt=dt, controller="none", precision=precision,
                    safe_locations=(safe,), evac_radius=radius_m / extent,
                    geometry=Geometry(walkable=walkable, robot_start=(1.0, 1.0),
                                      start=(start,) if start else ()),
                    human=HumanParams(model=model, engine=engine, **human), **tables)


# ----------------------------------------------------------------------------- config
def test_config_without_jupedsim(monkeypatch):
    """Without JuPedSim, engine = "jupedsim" fails at config time with one line saying how to
    install it (and the Simulator refuses it the same way); the Taichi engine is unaffected."""
    monkeypatch.setitem(sys.modules, "jupedsim", None)  # find_spec: not installed
    assert_config_error({"human": {"model": "sfm", "engine": "jupedsim"}}, "human.engine",
                        "pip install 'taichi-evac[jupedsim]'")
    s = Scenario(humans=5, robots=1, human=HumanParams(model="sfm", engine="jupedsim"))
    with pytest.raises(ValueError, match="needs JuPedSim 1.4"):
        Simulator(s)
    assert scenario_from_dict({"human": {"model": "sfm"}}).human.engine == "taichi"


def test_config_checks():
    assert_config_error({"human": {"model": "sfm", "engine": "vadere"}}, "human.engine",
                        "allowed: taichi, jupedsim")
    pytest.importorskip("jupedsim")
    assert_config_error({"human": {"engine": "jupedsim"}}, "human.engine",
                        "human.model = sfm | cfsm")
    assert_config_error({"human": {"model": "sfm", "engine": "jupedsim"}, "setup": "static"},
                        "human.engine", "no moving obstacles")
    assert_config_error({"human": {"model": "sfm", "engine": "jupedsim"},
                         "sfm": {"cutoff": 3.0}}, "sfm.cutoff", "JuPedSim fixes it at 2.5 m")
    # JuPedSim's SFM has its own wall friction: Helbing's (the default) cannot be asked of it
    assert_config_error({"human": {"model": "sfm", "engine": "jupedsim"}}, "sfm.wall_friction",
                        "'jupedsim'")
    assert_config_error({"human": {"model": "sfm"}, "sfm": {"wall_friction": "+v"}},
                        "sfm.wall_friction", "helbing, jupedsim")
    assert scenario_from_dict({"human": {"model": "sfm", "engine": "jupedsim"},
                               "sfm": {"wall_friction": "jupedsim"}}).sfm.wall_friction \
        == "jupedsim"
    assert_config_error({"human": {"model": "cfsm", "engine": "jupedsim"},
                         "cfsm": {"time_gap": 0.05}}, "cfsm.time_gap", "[0.1, 10] s")
    s = scenario_from_dict({"human": {"model": "cfsm", "engine": "jupedsim"}})
    assert s.human.engine == "jupedsim"
    from taichi_evac.config import scenario_to_dict

    assert scenario_to_dict(s)["human"]["engine"] == "jupedsim"
    # the default stays out of scenario dicts (and of the study's hashes)
    assert "engine" not in scenario_to_dict(scenario_from_dict({"human": {"model": "cfsm"}}))[
        "human"]


# ----------------------------------------------------------------------------- the coupling
def _walk(model, engine, **kw):
    s = room_scenario(model, engine, **kw)
    sim = Simulator(s, runs=2, seed=0)
    hist = []
    for _ in range(s.steps):
        sim.step(1)
        hist.append(sim.ws.download(sim.ws.walk.walk_pos))
    return sim, np.array(hist)


@pytest.mark.parametrize("model", MODELS)
def test_exact_at_one_substep(model):
    """With dt = walk_dt (one JuPedSim iteration a control step, so the desired direction is
    refreshed as often as in our kernels) in a convex room, JuPedSim's people follow the Taichi
    engine's to round-off and leave at the same times: the coupling (draws, placement,
    parameters, targets, exits, removal) adds nothing."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    kw = dict(humans=10, T=3.0, dt=0.01, radius_m=2.0)
    ours, a = _walk(model, "taichi", **kw)
    theirs, b = _walk(model, "jupedsim", **kw)
    g_a = ours.ws.walk.walk_gone
    assert np.array_equal(g_a, theirs.ws.walk.walk_gone)
    assert 0 < g_a.sum() < g_a.size, "some leave, some are still walking"
    np.testing.assert_array_equal(ours.ws.walk.walk_t_out, theirs.ws.walk.walk_t_out)
    assert np.max(np.abs(a - b)) <= 1e-12, np.max(np.abs(a - b))
    np.testing.assert_allclose(theirs.ws.state.human_pos, ours.ws.state.human_pos, atol=1e-13)
    assert theirs.result().violations.sum() == 0 and theirs.engine.late_exits == 0


@pytest.mark.parametrize("model", MODELS)
def test_rimea_1_corridor_both_engines(model):
    """RiMEA 4.1.1 test 1 (one person, v0 = 1.33 m/s, 40 m of a 2 m corridor) in JuPedSim
    through the coupling at dt = 0.1 s: ~30 s, within 5 % of the Taichi engine's (in fact
    within one sub-step)."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    t = {}
    for engine in ("taichi", "jupedsim"):
        s = Scenario(humans=1, robots=1, T=40.0, controller="none", precision="f64",
                     safe_locations=((41.0, 1.0),), evac_radius=0.5 / 41,
                     geometry=Geometry(walkable="POLYGON ((0 0, 41 0, 41 2, 0 2, 0 0))",
                                       robot_start=(20.0, 1.0),
                                       start=("POLYGON ((0 0, 1 0, 1 2, 0 2, 0 0))",)),
                     human=HumanParams(model=model, desired_speed=1.33, desired_speed_sd=0.0,
                                       engine=engine),
                     **(dict(sfm=SfmParams(wall_friction="jupedsim")) if model == "sfm" else {}))
        r = Simulator(s, runs=1, seed=0).run()
        assert r.evacuated[0] == 1.0 and r.violations[0] == 0
        t[engine] = r.exit_times[0, 0]
    print(f"RiMEA 1 {model}: taichi {t['taichi']:.2f} s, jupedsim {t['jupedsim']:.2f} s")
    assert 26.0 <= t["jupedsim"] <= 34.0
    assert abs(t["jupedsim"] - t["taichi"]) <= 0.05 * t["taichi"]
    assert abs(t["jupedsim"] - t["taichi"]) <= 0.01 + 1e-9


@pytest.mark.parametrize("model", MODELS)
def test_bookkeeping(model):
    """After each control step (10 JuPedSim iterations, people leaving in between) the engine's
    people are JuPedSim's, looked up by id: the positions (and the SFM's velocities) it hands to
    the Simulator, nobody still in stands in an exit's disc, who left is gone from JuPedSim (or
    marked, until its next iteration) with a leaving time on a sub-step."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    s = room_scenario(model, "jupedsim", humans=25, T=4.0, radius_m=2.5)
    sim = Simulator(s, runs=2, seed=3)
    eng = sim.engine
    h = s.human.walk_dt
    for _ in range(s.steps):
        sim.step(1)
        for b, run in enumerate(eng.runs):
            ids = {a.id for a in run.sim._obj.agents()}
            for i in range(s.humans):
                if eng.gone[b, i]:
                    assert int(run.ids[i]) not in ids or i in run.pending
                    k = eng.t_out[b, i] / h
                    assert abs(k - round(k)) < 1e-6 and eng.t_out[b, i] <= sim.t + 1e-12
                    continue
                a = run.sim._obj.agent(int(run.ids[i]))
                assert tuple(eng.pos[b, i]) == a.position
                if model == "sfm":
                    assert tuple(eng.vel[b, i]) == a.model.velocity
            q = (eng.pos[b][eng.gone[b] == 0] - eng._origin) / eng.wi.unit
            d = np.hypot(*(q - sim.ws.info.layout.safe[0]).T)
            assert np.all(d >= eng.exit_r[b])
        np.testing.assert_array_equal(sim.ws.walk.walk_pos[eng.gone == 0], eng.pos[eng.gone == 0])
    assert 0.2 < eng.gone.mean() < 1 and eng.late_exits == 0


def test_late_exits_still_leave(monkeypatch):
    """Someone who reaches an exit's disc without having been near it at the control step's
    start (faster than REACH_SPEED) still leaves, at the step's end, and is counted: here
    nobody is read between the iterations."""
    pytest.importorskip("jupedsim")
    from taichi_evac import jupedsim_engine

    runtime.ensure("cpu", "f64")
    s = room_scenario("cfsm", "jupedsim", humans=15, T=3.0, radius_m=2.5)
    # the disc grown by REACH_SPEED dt: no larger than the disc itself, so nobody is near
    monkeypatch.setattr(jupedsim_engine, "REACH_SPEED", -2.5 / s.dt)
    sim = Simulator(s, runs=1, seed=3)
    r = sim.run()
    gone = sim.engine.gone[0] != 0
    assert sim.engine.late_exits == gone.sum() > 0 and r.evacuated[0] == gone.mean()
    k = sim.engine.t_out[0][gone] / s.dt
    assert np.allclose(k, np.round(k))


def _door_times(model, engine, humans, width, runs, T):
    s = room_scenario(model, engine, humans=humans, T=T, walkable=door_room(width),
                      safe=(13.0, 5.0), start="POLYGON ((0 0, 10 0, 10 10, 0 10, 0 0))")
    sim = Simulator(s, runs=runs, seed=0)
    r = sim.run()
    assert r.violations.sum() == 0
    if engine == "jupedsim":
        assert sim.engine.late_exits == 0
    return r


@pytest.mark.parametrize("model", MODELS)
def test_room_through_a_door(model):
    """20 people leave a 10 × 10 m room by a 2 m door: both engines get everybody out, and the
    mean time until 95 % are out agrees within 10 % (seed 0, runs 0-3; measured: 1 % SFM, 3 %
    CFSM). Trajectories split by centimetres where the routes turn (JuPedSim's direction is
    refreshed once a control step and its navigation mesh keeps paths off the door's corners)."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    a = _door_times(model, "taichi", 20, 2.0, 4, 24.0)
    b = _door_times(model, "jupedsim", 20, 2.0, 4, 24.0)
    assert np.all(a.evacuated == 1.0) and np.all(b.evacuated == 1.0)
    ta, tb = a.exit_times[:, 2].mean(), b.exit_times[:, 2].mean()
    print(f"door {model}: t95 taichi {ta:.2f} s, jupedsim {tb:.2f} s")
    assert abs(tb - ta) <= 0.10 * ta, (ta, tb)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_room_through_a_narrow_door(model):
    """60 people through a 1.2 m door (clogging), runs 0-7: the median t90 within 10 % (a run
    whose crowd jams, as the CFSM's may, counts as never: inf; at most two such a side)."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    a = _door_times(model, "taichi", 60, 1.2, 8, 120.0)
    b = _door_times(model, "jupedsim", 60, 1.2, 8, 120.0)
    t90 = [np.where(np.isnan(r.exit_times[:, 1]), np.inf, r.exit_times[:, 1]) for r in (a, b)]
    ta, tb = (float(np.median(t)) for t in t90)
    print(f"narrow door {model}: median t90 taichi {ta:.2f} s, jupedsim {tb:.2f} s; "
          f"mean evacuated {a.evacuated.mean():.3f}, {b.evacuated.mean():.3f}")
    assert all(np.isfinite(t).sum() >= 6 for t in t90), t90
    assert abs(tb - ta) <= 0.10 * ta, (ta, tb)


# ----------------------------------------------------------------------------- determinism
def test_deterministic():
    """Same seed, same result, bit for bit: twice, after a reset, and a run alone or in a batch
    (each run is its own JuPedSim simulation)."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    s = room_scenario("sfm", "jupedsim", humans=15, T=3.0, radius_m=2.0)
    keys = ("walk_pos", "walk_vel", "walk_gone", "walk_t_out")

    def arrays(sim):
        return {k: sim.ws.download(getattr(sim.ws.walk, k)).copy() for k in keys}

    one = Simulator(s, runs=3, seed=5)
    r1 = one.run()
    first = arrays(one)
    one.reset()
    r2 = one.run()
    again = Simulator(s, runs=3, seed=5)
    r3 = again.run()
    alone = Simulator(s, run_indices=[2], seed=5)
    alone.run()
    for k in keys:
        assert np.array_equal(first[k], arrays(one)[k]), k
        assert np.array_equal(first[k], arrays(again)[k]), k
        assert np.array_equal(first[k][2], arrays(alone)[k][0]), k
    for r in (r2, r3):
        np.testing.assert_array_equal(r.exit_times, r1.exit_times)
        np.testing.assert_array_equal(r.evacuated, r1.evacuated)
    assert 0 < r1.evacuated.mean() < 1


def test_stand_and_the_image_in_model_units():
    """guidance.unguided = "stand": nobody is driven (v0 = 0, no direction), so people stay
    near where they were placed; those who leave sit at their exit in model units."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    s = scenario_from_dict({"humans": 10, "robots": 1, "T": 1.0, "controller": "none",
                            "human": {"model": "sfm", "engine": "jupedsim"},
                            "sfm": {"wall_friction": "jupedsim"},
                            "guidance": {"unguided": "stand"}})
    sim = Simulator(s, runs=1, seed=0)
    x0 = sim.ws.walk.walk_pos.copy()
    sim.run()
    assert not sim.ws.walk.walk_v0_now.any() and not sim.ws.walk.walk_e0.any()
    still = sim.ws.walk.walk_gone[0] == 0
    assert np.abs(sim.ws.walk.walk_pos[0][still] - x0[0][still]).max() < 1.0
    gone = ~still
    assert np.allclose(sim.ws.state.human_pos[0][gone], s.safe_locations[0])


def test_plan_with_holes_is_the_geometry():
    """The building plan (four pillars as holes) is JuPedSim's walkable area: the same area
    and holes; people walk round the partitions toward the exits and nobody is found outside."""
    pytest.importorskip("jupedsim")
    import shapely

    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    wkt = (root / "configs/plans/building.wkt").read_text()
    runtime.ensure("cpu", "f32")
    s = scenario_from_dict({
        "humans": 40, "robots": 4, "T": 5.0, "controller": "none", "precision": "f32",
        "grid": 40, "evac_radius": 0.1, "safe_locations": [[1.5, 7.0], [38.5, 7.0]],
        "geometry": {"walkable": wkt, "length_unit": 40.0, "robot_start": [17.5, 5.3]},
        "robot": {"start_spacing": 0.02}, "human": {"model": "cfsm", "engine": "jupedsim"}})
    sim = Simulator(s, runs=1, seed=1)
    g = sim.engine.runs[0].sim.get_geometry()
    plan = shapely.from_wkt(wkt)
    ours = sim.engine.polygon
    assert len(g.holes()) == len(plan.interiors) == 4
    assert abs(shapely.Polygon(g.boundary(), g.holes()).area - plan.area) < 1e-6 * plan.area
    assert ours.symmetric_difference(shapely.Polygon(g.boundary(), g.holes())).area < 1e-9
    r = sim.run()
    assert r.violations.sum() == 0
    assert np.all(np.isfinite(sim.ws.state.human_pos))
    moved = np.hypot(*(sim.ws.walk.walk_vel[0].T)).max()
    assert moved > 0.5  # people walk


# ----------------------------------------------------------------------------- studies, CLI
def test_sweep_with_engine_axis(tmp_path):
    """human.engine on a sweep's axis: two cells, runs.parquet holds evacuated, t50/t90/t95 of
    each, the jupedsim cell's equal to the Simulator's own; a second call resumes (nothing
    to do) and leaves the table as it was."""
    pytest.importorskip("jupedsim")
    import pandas as pd

    from taichi_evac.study.grid import parse_sweep
    from taichi_evac.study.runner import run_sweep

    runtime.ensure("cpu", "f64")
    cfg = {"name": "engines", "seeds": 2, "chunk": 2,
           "base": {"humans": 10, "robots": 1, "T": 4.0, "controller": "none",
                    "evac_radius": 0.3, "human": {"model": "cfsm"}},
           "axes": {"human.engine": ["taichi", "jupedsim"]}}
    sweep = parse_sweep(cfg)
    assert [c.value("human.engine") for c in sweep.cells] == ["taichi", "jupedsim"]
    run_sweep(cfg, tmp_path, workers=1, progress=False)
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert len(runs) == 4 and set(runs["human.engine"]) == {"taichi", "jupedsim"}
    mine = runs[runs["human.engine"] == "jupedsim"].sort_values("seed_index")
    s = sweep.cells[1].scenario
    r = Simulator(s, runs=2, seed=0).run()
    np.testing.assert_array_equal(mine["evacuated"].to_numpy(), r.evacuated)
    for k, name in enumerate(("t50", "t90", "t95")):
        np.testing.assert_array_equal(mine[name].to_numpy(), r.exit_times[:, k])
    assert (mine["evacuated"] > 0).all()  # some left: the exit times were exercised
    run_sweep(cfg, tmp_path, workers=1, progress=False)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "runs.parquet"), runs)


def test_cli_run_engine(capsys):
    pytest.importorskip("jupedsim")
    from taichi_evac.cli import main

    rc = main(["run", "--human-model", "cfsm", "--engine", "jupedsim", "--humans", "8",
               "--robots", "1", "--controller", "none", "--T", "1", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"]["human"]["engine"] == "jupedsim"
    assert len(out["evacuated"]) == 1 and "t95" in out


def test_engines_config_loads():
    """configs/engines.toml: none / naive / herd × n ∈ {4, 16} × engine × room / building, N =
    250, 32 seeds, every cell valid (parsed only here)."""
    pytest.importorskip("jupedsim")
    from pathlib import Path

    from taichi_evac.study.grid import load_sweep

    sweep = load_sweep(Path(__file__).resolve().parents[1] / "configs/engines.toml")
    assert sweep.seeds == 32
    engines = {c.scenario.human.engine for c in sweep.cells}
    assert engines == {"taichi", "jupedsim"}
    assert {c.scenario.controller for c in sweep.cells} == {"none", "naive", "herd"}
    assert {c.scenario.robots for c in sweep.cells} == {4, 16}
    assert {c.scenario.humans for c in sweep.cells} == {250}
    assert len({c.scenario.geometry.walkable for c in sweep.cells}) == 2
    assert len(sweep.cells) == 3 * 2 * 2 * 2
    # a plan on an axis is labelled by its file's name, not its resolved path
    assert sweep.cells[0].value("geometry.file").endswith("/configs/plans/hall.dxf")
    assert sweep.cells[0].label.endswith("geometry.file=hall.dxf"), sweep.cells[0].label


def test_robots_move_alike_under_both_engines():
    """The robots' move is the Taichi engine's under JuPedSim too (no faster than
    robot.max_speed): with controller none they feel no person, so their paths are the same."""
    import dataclasses

    pytest.importorskip("jupedsim")
    pos = {}
    for engine in ("taichi", "jupedsim"):
        s = dataclasses.replace(room_scenario("sfm", engine, humans=6, T=2.0), robots=3)
        sim = Simulator(s, runs=2, seed=4)
        start = sim.ws.download(sim.ws.state.robot_pos).astype(np.float64)
        sim.step(20)
        pos[engine] = sim.ws.download(sim.ws.state.robot_pos).astype(np.float64)
    assert np.abs(pos["jupedsim"] - start).max() > 1e-3  # they moved
    np.testing.assert_allclose(pos["jupedsim"], pos["taichi"], rtol=0, atol=1e-12)


# ----------------------------------------------------------------------------- the robots' signs
#: a 10 × 2 m hall, its exit's disc (1.2 m) about (9.5, 1) across its end (whoever walks along
#: it gets there); the people start in its left half
HALL = "POLYGON ((0 0, 10 0, 10 2, 0 2, 0 0))"
HALL_START = "POLYGON ((0.5 0.3, 5 0.3, 5 1.7, 0.5 1.7, 0.5 0.3))"


def hall_scenario(engine, humans=10, T=8.0, robots=1, controller="naive", **guidance):
    from taichi_evac.human_models import GuidanceParams

    return Scenario(humans=humans, robots=robots, T=T, controller=controller, precision="f64",
                    safe_locations=((9.5, 1.0),), evac_radius=0.12,
                    geometry=Geometry(walkable=HALL, robot_start=(3.0, 1.0), start=(HALL_START,)),
                    human=HumanParams(model="sfm", engine=engine),
                    sfm=SfmParams(wall_friction="jupedsim"), guidance=GuidanceParams(**guidance))


@pytest.mark.parametrize("response", ("direction", "force"))
@pytest.mark.parametrize("unguided", ("nearest-exit", "stand", "wander", "follow"))
def test_directions_are_the_taichi_engines_rule(unguided, response):
    """Each control step's desired directions and speeds (as uploaded to ws.walk) and the signs
    remembered are reference/guidance.desired_directions' from the engine's people, draws and
    memory and the robots at the step's start; the draws are the Taichi engine's for the same
    scenario, seed and runs (who complies, the wander headings)."""
    pytest.importorskip("jupedsim")
    from taichi_evac.reference import guidance as rg

    runtime.ensure("cpu", "f64")
    kw = dict(humans=15, T=1.5, robots=3, unguided=unguided, response=response,
              compliance=0.6, visibility=4.0, memory=0.5)
    sim = Simulator(hall_scenario("jupedsim", **kw), run_indices=[1, 3], seed=7)
    ours = Simulator(hall_scenario("taichi", **kw), run_indices=[1, 3], seed=7)
    eng, ws = sim.engine, sim.ws
    np.testing.assert_array_equal(eng.comply, ours.ws.walk.walk_comply)
    np.testing.assert_array_equal(eng.wander, ours.ws.walk.walk_wander)
    complier = eng.comply < 0.6
    assert complier.any() and (~complier).any()
    guided = 0
    for _ in range(sim.scenario.steps):
        t = sim.t
        before = [a.copy() for a in (eng.pos, eng.vel, eng.gone, eng.sign, eng.seen)]
        sim.controller.update(sim, sim.iteration == 0)  # the arrows the step will read
        robots = ws.state.robot_pos.copy(), ws.state.robot_theta.copy()
        sim.step(1)
        for b in range(2):
            pos, vel, gone, sign, seen = (a[b] for a in before)
            e0, v0, sign, seen = rg.desired_directions(
                sim.run_scenarios[b], ws.info.walk, ws.info.layout, pos, vel, gone, eng.v0[b],
                eng.comply[b], eng.wander[b], sign, seen, robots[0][b], robots[1][b], t, True)
            np.testing.assert_array_equal(ws.walk.walk_e0[b], e0)
            np.testing.assert_array_equal(ws.walk.walk_v0_now[b], v0)
            np.testing.assert_array_equal(eng.sign[b], sign)
            np.testing.assert_array_equal(eng.seen[b], seen)
            np.testing.assert_array_equal(ws.walk.walk_seen[b], seen)
            guided += int((seen == t).sum())
    if response == "direction":
        assert guided > 0, "nobody read a sign"


@pytest.mark.parametrize("engine", ("taichi", "jupedsim"))
def test_people_follow_the_robots_signs(engine):
    """One naive robot among people who would otherwise stand (unguided = "stand"): under both
    engines everybody leaves by the exit its arrow points at when all comply, and nobody moves
    off when none does."""
    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    out = {}
    for compliance in (1.0, 0.0):
        sim = Simulator(hall_scenario(engine, unguided="stand", compliance=compliance), runs=1,
                        seed=0)
        r = sim.run()
        assert r.violations[0] == 0
        out[compliance] = r.evacuated[0]
    print(f"signs {engine}: evacuated {out[1.0]:.2f} (compliance 1), {out[0.0]:.2f} (0)")
    assert out[1.0] == 1.0 and out[0.0] == 0.0


@pytest.mark.parametrize("unguided,response", (("stand", "direction"), ("follow", "direction"),
                                               ("wander", "direction"),
                                               ("nearest-exit", "force")))
def test_signs_exact_at_one_substep(unguided, response):
    """With dt = walk_dt (both engines look once a JuPedSim iteration) and robots whose signs
    some people read and forget, JuPedSim's people follow the Taichi engine's to round-off:
    the same people leave, the same signs are remembered at the same times."""
    import dataclasses

    from taichi_evac.human_models import NEVER

    pytest.importorskip("jupedsim")
    runtime.ensure("cpu", "f64")
    out = {}
    for engine in ("taichi", "jupedsim"):
        s = dataclasses.replace(hall_scenario(engine, T=2.0, robots=2, unguided=unguided,
                                              response=response, compliance=0.6, memory=0.5,
                                              visibility=4.0), dt=0.01)
        sim = Simulator(s, runs=2, seed=0)
        sim.run()
        w = sim.ws.walk
        out[engine] = w.walk_pos.copy(), w.walk_gone.copy(), w.walk_seen.copy()
        # exercised: somebody read a sign, or (force) felt the robots (v0_now is not v0)
        inn = w.walk_gone == 0
        assert (w.walk_seen > NEVER).any() if response == "direction" else \
            (w.walk_v0_now != w.walk_v0)[inn].any()
    (pa, ga, sa), (pb, gb, sb) = out["taichi"], out["jupedsim"]
    assert np.array_equal(ga, gb) and np.array_equal(sa, sb)
    assert np.abs(pa - pb)[inn].max() <= 1e-12
