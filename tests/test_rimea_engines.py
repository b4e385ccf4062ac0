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
    a, b = values["taichi"], values["jupedsim"]
    rel = abs(b - a) / abs(a)
    print(f"{what} {model}: taichi {a:.3f}, jupedsim {b:.3f} ({100 * (b - a) / a:+.1f} %)")
    assert rel <= AGREE, (what, model, values)


# -- test 9: a room's evacuation time, all exits open and two closed ---------------------------------
def room_times(model, engine, w, h, doors, humans, *, T, runs):
    walk, safe = room_with_doors(w, h, doors)
    s = on_engine(plan(model, walk, safe, humans=humans, T=T, start=[wkt(box(0, 0, w, h))],
                       grid=48), engine)
    sim = Simulator(s, runs=runs, seed=0)
    r = run_out(sim)
    assert np.all(r.evacuated == 1.0), (model, engine, r.evacuated)
    assert r.violations.sum() == 0
    return float(leaving_times(sim).max(axis=1).mean())


def check_room(model, w, h, doors, humans, *, T, runs):
    for some in (doors, doors[:2]):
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


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_rimea_9_both_engines(model):
    """Test 9's small room as above for both models, and a 20 × 12 m room with 200 people
    (1 m doors at x in [2, 3] and [17, 18] in both long walls; runs 0-7)."""
    runtime.ensure("cpu", "f64")
    check_room(model, 10.0, 6.0, SMALL_ROOM_DOORS, 40, T=60.0, runs=16)
    doors = [("S", 2, 3), ("S", 17, 18), ("N", 2, 3), ("N", 17, 18)]
    check_room(model, 20.0, 12.0, doors, 200, T=240.0, runs=8)


# -- test 12: the flow through a bottleneck -----------------------------------------------------------
def bottleneck_flow(model, engine, b, humans, tmp_path, *, T, **human):
    """The steady flow [1/s] through the corridor's middle (PedPy's N-t, 10-90 % of the crowd)
    and the density before its entrance, run 0."""
    walk, safe, (xc0, xc1) = two_rooms(b)
    s = on_engine(plan(model, walk, safe, humans=humans, T=T, exit_radius=door_radius(b),
                       start=[wkt(box(0, 0, 10, 10))], grid=GRID_12, **human), engine)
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


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_rimea_12_both_engines(model, tmp_path):
    """Test 12 with 150 people and b in {1.0, 1.2, 1.6} m (at 0.8 m the SFM's posts hold wide
    people and the CFSM's crowd freezes: test_rimea's xfails); the CFSM with r = 0.2 m bodies
    (it freezes before 1.0-1.2 m with the default ones)."""
    runtime.ensure("cpu", "f64")
    bodies = dict(radius=0.2, radius_spread=0.0) if model == "cfsm" else {}
    check_bottleneck(model, (1.0, 1.2, 1.6), 150, tmp_path, T=300.0, **bodies)


# -- test 4: the speed at a density ---------------------------------------------------------------
def speed_at(model, engine, rho, tmp_path, *, width=4.0, block=16.0, t0=2.0, t1=7.0):
    """Test 4's corridor as test_rimea.fundamental_point has it: PedPy's density and mean speed
    in the 2 × 2 m area at the block's middle over [t0, t1)."""
    length = block + 60.0
    n = int(round(rho * width * block))
    s = on_engine(plan(model, wkt(box(0, 0, length, width)), [(length - 0.01, width / 2)],
                       humans=n, T=t1, exit_radius=1.0, start=[wkt(box(0, 0, block, width))],
                       grid=30, radius=0.2, radius_spread=0.0), engine)
    r, traj = trajectory(Simulator(s, runs=1, seed=0),
                         tmp_path / f"fd-{model}-{engine}-{rho}.sqlite")
    assert r.violations[0] == 0
    xm, ym = block / 2, width / 2
    area = wkt(box(xm - 1, ym - 1, xm + 1, ym + 1))
    return area_density_speed(traj, area, t0, t1)


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_rimea_4_both_engines(model, tmp_path):
    """Test 4's speeds at ρ ∈ {0.5, 1, 2} /m² (a 4 m corridor, a 16 m block): the measured
    density and speed within 5 % between the engines."""
    runtime.ensure("cpu", "f64")
    for rho in (0.5, 1.0, 2.0):
        m = {e: speed_at(model, e, rho, tmp_path) for e in ENGINES}
        agree(f"RiMEA 4 (rho0 {rho:g}) density [1/m2]", model, {e: m[e][0] for e in ENGINES})
        agree(f"RiMEA 4 (rho0 {rho:g}) speed [m/s]", model, {e: m[e][1] for e in ENGINES})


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
            t[e] = float(leaving_times(sim).max(axis=1).mean())
        agree(f"RiMEA 8 (v0 {v0:g} m/s, N 200) evacuation time", model, t)
