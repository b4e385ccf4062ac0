"""RiMEA's goal-directed scenarios on both engines (human.engine = "taichi" and "jupedsim"): the
same people (draws, placement, parameters) walk the same plans under our kernels and under
JuPedSim 1.4, and the measured quantities agree within 5 %: test 4's speeds at a density, test
8's and test 9's evacuation times, test 12's flows through a bottleneck. Test 1 is in
tests/test_jupedsim_engine.py. The SFM takes JuPedSim's wall friction on both sides (the engine
has no other). The default (CI) set is small; the full sizes are ``@pytest.mark.slow``
(``python -m pytest tests/test_rimea_engines.py -m slow -s`` prints every value)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from taichi_evac import Simulator, runtime
from test_rimea import (BUILDING, BUILDING_EXITS, GRID_12, area_density_speed, box,
                        crossing_times, door_radius, leaving_times, plan, room_with_doors,
                        run_out, steady_flow, trajectory, two_rooms, wkt)

pytest.importorskip("jupedsim")

ENGINES = ("taichi", "jupedsim")
MODELS = ("sfm", "cfsm")
#: the agreement asked of goal-directed scenarios: evacuation times and flows within 5 %
AGREE = 0.05
#: test 9's small room: 1 m doors at x in [1, 2] and [8, 9] in both long walls of 10 × 6 m
SMALL_ROOM_DOORS = [("S", 1, 2), ("S", 8, 9), ("N", 1, 2), ("N", 8, 9)]


def on_engine(scenario, engine):
    """`scenario` with its people moved by `engine` (the SFM with JuPedSim's wall friction)."""
    human = dataclasses.replace(scenario.human, engine=engine)
    s = dataclasses.replace(scenario, human=human)
    if s.human.model == "sfm":
        s = dataclasses.replace(s, sfm=dataclasses.replace(s.sfm, wall_friction="jupedsim"))
    return s


def agree(what, model, values):
    """Assert the engines' values (each a number, or per-run numbers of the same people under
    both, compared by their means) within AGREE; print them, with the paired difference's
    standard error when there are several runs."""
    runs = {e: np.atleast_1d(np.asarray(v, float)) for e, v in values.items()}
    a, b = runs["taichi"].mean(), runs["jupedsim"].mean()
    rel = abs(b - a) / abs(a)
    se = ""
    if runs["taichi"].size > 1:
        d = runs["jupedsim"] - runs["taichi"]
        se = f", paired SE {100 * d.std(ddof=1) / np.sqrt(d.size) / a:.1f} %, {d.size} runs"
    print(f"{what} {model}: taichi {a:.3f}, jupedsim {b:.3f} ({100 * (b - a) / a:+.1f} %{se})")
    assert rel <= AGREE, (what, model, values)


# -- test 9: a room's evacuation time, all exits open and two closed ---------------------------------
def room_scenario(model, engine, w, h, doors, humans, *, T):
    walk, safe = room_with_doors(w, h, doors)
    return on_engine(plan(model, walk, safe, humans=humans, T=T, start=[wkt(box(0, 0, w, h))],
                          grid=48), engine)


def room_times(model, engine, w, h, doors, humans, *, T, runs):
    """Each run's evacuation time (the last leaving time) [s]."""
    sim = Simulator(room_scenario(model, engine, w, h, doors, humans, T=T), runs=runs, seed=0)
    r = run_out(sim)
    assert np.all(r.evacuated == 1.0), (model, engine, r.evacuated)
    assert r.violations.sum() == 0
    return leaving_times(sim).max(axis=1)


def check_room(model, w, h, doors, humans, *, T, runs, closing=True):
    """All doors open, then (`closing`) the first two only: each evacuation time within AGREE."""
    for some in (doors, doors[:2]) if closing else (doors,):
        t = {e: room_times(model, e, w, h, some, humans, T=T, runs=runs) for e in ENGINES}
        agree(f"RiMEA 9 ({w:g} x {h:g} m, {len(some)} doors, N {humans}) evacuation time",
              model, t)


def test_rimea_9_small_both_engines():
    """Test 9's small room (10 × 6 m, four 1 m doors, then two; 40 people), the CFSM: the mean
    evacuation time over runs 0-15 within 5 % between the engines. The last person's time is
    a noisy statistic: over runs 0-3 alone the engines differed by 7.8 % with two doors, over
    runs 0-15 by 0.5 % (standard error 2.8 % a side)."""
    runtime.ensure("cpu", "f64")
    check_room("cfsm", 10.0, 6.0, SMALL_ROOM_DOORS, 40, T=60.0, runs=16)


#: test 9's larger room: 20 × 12 m, 1 m doors at x in [2, 3] and [17, 18] in both long walls
LARGE_ROOM_DOORS = [("S", 2, 3), ("S", 17, 18), ("N", 2, 3), ("N", 17, 18)]


@pytest.mark.slow
def test_rimea_9_both_engines():
    """Test 9's small room for the SFM, and a 20 × 12 m room with 200 people and its four
    doors open for the CFSM (runs 0-15 each). With two of them closed the CFSM's crowd freezes
    at the doors under our engine (test_rimea.CFSM_FREEZE: 587 still in at 162 s)."""
    runtime.ensure("cpu", "f64")
    check_room("sfm", 10.0, 6.0, SMALL_ROOM_DOORS, 40, T=60.0, runs=16)
    check_room("cfsm", 20.0, 12.0, LARGE_ROOM_DOORS, 200, T=240.0, runs=16, closing=False)


# -- test 12: the flow through a bottleneck -----------------------------------------------------------
def bottleneck_scenario(model, engine, b, humans, *, T, **human):
    """Test 12 with a corridor b m wide (test_rimea.two_rooms), the crowd in the first room."""
    walk, safe, _ = two_rooms(b)
    return on_engine(plan(model, walk, safe, humans=humans, T=T, exit_radius=door_radius(b),
                          start=[wkt(box(0, 0, 10, 10))], grid=GRID_12, **human), engine)


def bottleneck_flow(model, engine, b, humans, tmp_path, *, T, **human):
    """Run 0's steady flow [1/s] through the corridor's middle (PedPy's N-t, 10-90 % of the
    crowd) and the density before its entrance."""
    _, _, (xc0, xc1) = two_rooms(b)
    s = bottleneck_scenario(model, engine, b, humans, T=T, **human)
    r, traj = trajectory(Simulator(s, runs=1, seed=0),
                         tmp_path / f"b-{model}-{engine}-{b}.sqlite", stall=math.inf)
    assert r.violations[0] == 0
    xm = 0.5 * (xc0 + xc1)
    tb = crossing_times(traj, [(xm, 5 - b / 2), (xm, 5 + b / 2)])
    t0, t1 = tb[math.ceil(0.1 * humans) - 1], tb[math.ceil(0.9 * humans) - 1]
    rho, _ = area_density_speed(traj, "POLYGON ((8 4, 10 4, 10 6, 8 6, 8 4))", t0, t1)
    return steady_flow(tb, humans), rho


def check_bottleneck(model, widths, humans, tmp_path, **kw):
    for b in widths:
        m = {e: bottleneck_flow(model, e, b, humans, tmp_path, **kw) for e in ENGINES}
        print(f"RiMEA 12 {model} b {b:g} m: density before the corridor taichi "
              f"{m['taichi'][1]:.2f}, jupedsim {m['jupedsim'][1]:.2f} /m2")
        agree(f"RiMEA 12 (b {b:g} m, N {humans}) flow [1/s]", model,
              {e: m[e][0] for e in ENGINES})


def test_rimea_12_small_both_engines(tmp_path):
    """Test 12's bottleneck 1.6 m wide, 60 people (the CFSM with JuPedSim's CFSM bodies, r =
    0.2 m, as in test_rimea's small test): the steady flow within 5 % between the engines."""
    runtime.ensure("cpu", "f64")
    check_bottleneck("cfsm", (1.6,), 60, tmp_path, T=120.0, radius=0.2, radius_spread=0.0)


def exit_flows(model, engine, b, humans, *, T, runs, **human):
    """Each run's steady flow [1/s] out of test 12's exit door (as wide as the corridor), from
    the leaving times of the middle 10-90 % of the crowd."""
    sim = Simulator(bottleneck_scenario(model, engine, b, humans, T=T, **human), runs=runs, seed=0)
    r = run_out(sim, stall=math.inf)
    assert r.violations.sum() == 0
    return np.array([steady_flow(np.sort(t), humans) for t in leaving_times(sim)])


def check_exit_flows(widths, runs):
    for b in widths:
        J = {e: exit_flows("cfsm", e, b, 150, T=300.0, runs=runs, radius=0.2, radius_spread=0.0)
             for e in ENGINES}
        agree(f"RiMEA 12 (b {b:g} m, N 150) exit flow [1/s]", "cfsm", J)


@pytest.mark.slow
def test_rimea_12_both_engines():
    """Test 12 with 150 people and b in {1.2, 1.6} m, runs 0-7, the CFSM with r = 0.2 m bodies
    (it freezes before 1.0-1.2 m with the default ones). The flow out of the exit door, which
    the corridor feeds (one run's N-t at the corridor's middle differed by up to 9 % between
    the engines, as one run's does between seeds). The SFM: test_sfm_runs_away_under_both_engines."""
    runtime.ensure("cpu", "f64")
    check_exit_flows((1.2, 1.6), runs=8)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, raises=AssertionError,
                   reason="our CFSM crowd freezes before the corridor in runs 1 and 3 of 4 "
                   "(flow 0), JuPedSim's in none (test_rimea.CFSM_FREEZE)")
def test_rimea_12_narrow_both_engines():
    """Test 12 at b = 1.0 m, as above, runs 0-3."""
    runtime.ensure("cpu", "f64")
    check_exit_flows((1.0,), runs=4)


@pytest.mark.slow
@pytest.mark.parametrize("where", ("test 9's large room", "test 12, b = 1.2 m"))
def test_sfm_runs_away_under_both_engines(where):
    """The SFM's contact friction is stiff at walk_dt = 0.01 s (test_rimea.SFM_STIFF): with 200
    people pressed at the 1 m doors of test 9's 20 × 12 m room, or 150 at test 12's corridor
    of 1.2 m (runs 0-7, 0-3), both engines fail within seconds, ours with non-finite
    velocities in a run, JuPedSim's own integration with a person pushed through a wall (our
    moves are kept inside the walls, JuPedSim's SFM moves are not). The model at this step,
    not our kernels or the coupling."""
    runtime.ensure("cpu", "f64")
    when = {}
    for engine, err in (("taichi", FloatingPointError), ("jupedsim", RuntimeError)):
        if where.startswith("test 9"):
            s = room_scenario("sfm", engine, 20.0, 12.0, LARGE_ROOM_DOORS, 200, T=20.0)
            runs = 8
        else:
            s = bottleneck_scenario("sfm", engine, 1.2, 150, T=20.0)
            runs = 4
        sim = Simulator(s, runs=runs, seed=0)
        with pytest.raises(err, match="not finite|outside of accessible area") as e:
            run_out(sim, chunk=1)
        when[engine] = sim.t
        print(f"SFM, {where}, {engine}: {str(e.value)[:100]}")
    assert max(when.values()) < 10.0, when


# -- test 4: the speed at a density ---------------------------------------------------------------
def speed_at(model, engine, rho, tmp_path, *, width=4.0, block=16.0, t0=2.0, t1=7.0, seed=0):
    """Test 4's corridor as test_rimea.fundamental_point has it: PedPy's density and mean speed
    in the 2 × 2 m area at the block's middle over [t0, t1), run 0 of `seed`."""
    length = block + 60.0
    n = int(round(rho * width * block))
    s = on_engine(plan(model, wkt(box(0, 0, length, width)), [(length - 0.01, width / 2)],
                       humans=n, T=t1, exit_radius=1.0, start=[wkt(box(0, 0, block, width))],
                       grid=30, radius=0.2, radius_spread=0.0), engine)
    r, traj = trajectory(Simulator(s, runs=1, seed=seed),
                         tmp_path / f"fd-{model}-{engine}-{rho}-{seed}.sqlite")
    assert r.violations[0] == 0
    xm, ym = block / 2, width / 2
    area = wkt(box(xm - 1, ym - 1, xm + 1, ym + 1))
    return area_density_speed(traj, area, t0, t1)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_rimea_4_both_engines(model, tmp_path):
    """Test 4's speeds at ρ ∈ {0.5, 1, 2} /m² (a 4 m corridor, a 16 m block; seeds 0-3): the
    measured density and speed within 5 % between the engines. The 2 × 2 m area holds 2-8
    people: one seed's density differed by 10.7 % (CFSM, ρ = 2), less than one person."""
    runtime.ensure("cpu", "f64")
    for rho in (0.5, 1.0, 2.0):
        m = {e: np.array([speed_at(model, e, rho, tmp_path, seed=k) for k in range(4)])
             for e in ENGINES}
        agree(f"RiMEA 4 (rho0 {rho:g}) density [1/m2]", model, {e: m[e][:, 0] for e in ENGINES})
        agree(f"RiMEA 4 (rho0 {rho:g}) speed [m/s]", model, {e: m[e][:, 1] for e in ENGINES})


# -- test 8: the building's evacuation time by desired speed --------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_rimea_8_both_engines(model):
    """Test 8 on the shipped building plan (two rooms, a corridor, pillars; 200 people, exits
    discs of 1 m, runs 0-2) at v0 = 0.8 and 1.4 m/s: the mean evacuation time within 5 %."""
    runtime.ensure("cpu", "f64")
    walk = BUILDING.read_text()
    for v0 in (0.8, 1.4):
        t = {}
        for e in ENGINES:
            s = on_engine(plan(model, walk, BUILDING_EXITS, humans=200, T=120.0,
                               exit_radius=1.0, desired_speed=v0, desired_speed_sd=0.0), e)
            sim = Simulator(s, runs=3, seed=0)
            r = run_out(sim)
            assert np.all(r.evacuated == 1.0) and r.violations.sum() == 0, (e, r.evacuated)
            t[e] = leaving_times(sim).max(axis=1)
        agree(f"RiMEA 8 (v0 {v0:g} m/s, N 200) evacuation time", model, t)
