"""Walking pedestrians (kernels/pedestrians.py): the social force model and the collision-free
speed model against their NumPy reference, the third law, the cutoff's bound, determinism, a free
walker, bad input, and JuPedSim 1.4 itself on the same scenarios."""
import math

import numpy as np
import pytest

from conftest import SEEDS, TOL, close, dtype_of
from taichi_evac import runtime
from taichi_evac.kernels import pedestrians as kp
from taichi_evac.kernels.neighbours import cell_grid, grid_for_walls
from taichi_evac.reference import pedestrians as rp
from taichi_evac.reference import pedestrians_params as pp

ROOM = [(0.0, 0.0), (10.0, 0.0), (10.0, 8.0), (0.0, 8.0)]
PILLAR = [(4.0, 3.5), (5.0, 3.5), (5.0, 4.5), (4.0, 4.5)]
WALLS = pp.walls_table([ROOM, PILLAR])
PARAMS = {"sfm": pp.SocialForceParams(), "cfsm": pp.CollisionFreeSpeedParams()}


def scene(seed, N=70, spacing=0.72, jitter=0.12):
    """A run's people in the room with a pillar: a jittered lattice (some pairs in contact),
    at least 0.4 m from every wall, random velocities, desired directions to the exit (9.5, 4),
    v0 and radii drawn per run (pp.draw_people)."""
    g = np.random.default_rng(seed)
    xs = np.arange(0.6, 9.5, spacing)
    ys = np.arange(0.6, 7.5, spacing)
    lat = np.array([(x, y) for x in xs for y in ys])
    lat = lat[~((lat[:, 0] > 3.6) & (lat[:, 0] < 5.4) & (lat[:, 1] > 3.1) & (lat[:, 1] < 4.9))]
    pos = lat[g.choice(len(lat), N, replace=False)] + g.uniform(-jitter, jitter, (N, 2))
    vel = g.normal(0.0, 0.6, (N, 2))
    v0, r = pp.draw_people(seed, 1, N)
    pos[0] = (g.uniform(1.0, 9.0), r[0, 0] - 0.03)  # in contact with the bottom wall (SFM's
    vel[0] = (1.0, -0.2)  # wall body force and friction)
    e0 = pp.desired_directions(pos, np.array([9.5, 4.0]))
    orient = pp.desired_directions(pos, pos + g.normal(size=(N, 2)))
    return dict(pos=pos, vel=vel, v0=v0[0], radius=r[0], e0=e0, orientation=orient)


def batch(seeds, dtype, **kw):
    """The scenes of several seeds as (B, ...) arrays of one dtype."""
    scenes = [scene(s, **kw) for s in seeds]
    return {k: np.ascontiguousarray(np.stack([s[k] for s in scenes]), dtype) for k in scenes[0]}


def workspace(model, B, N, walls=WALLS):
    return kp.PedestrianWorkspace(model, B, N, grid_for_walls(walls, PARAMS[model].cutoff))


def run_sfm(ws, a, walls, steps=0, dt=pp.DT):
    row = pp.rows("sfm", [PARAMS["sfm"]] * a["pos"].shape[0])
    if steps == 0:
        kp.sfm_accel(ws, a["pos"], a["vel"], a["v0"], a["radius"], a["e0"], walls, row)
    for _ in range(steps):
        kp.sfm_step(ws, a["pos"], a["vel"], a["v0"], a["radius"], a["e0"], walls, row, dt)


def run_cfsm(ws, a, walls, steps=0, dt=pp.DT):
    row = pp.rows("cfsm", [PARAMS["cfsm"]] * a["pos"].shape[0])
    if steps == 0:
        kp.cfsm_velocity(ws, a["pos"], a["orientation"], a["v0"], a["radius"], a["e0"], walls,
                         row)
    for _ in range(steps):
        kp.cfsm_step(ws, a["pos"], a["orientation"], a["v0"], a["radius"], a["e0"], walls, row,
                     dt)


# ----------------------------------------------------------------------------- vs reference
def test_sfm_matches_reference(precision):
    """Accelerations and pair forces at a state, then 3 steps, run by run over seeds 0-2."""
    dt = dtype_of(precision)
    a = batch(SEEDS, dt)
    w = np.ascontiguousarray(WALLS, dt)
    ws = workspace("sfm", len(SEEDS), a["pos"].shape[1])
    run_sfm(ws, a, w)
    for b, seed in enumerate(SEEDS):
        args = [a[k][b] for k in ("pos", "vel", "v0", "radius", "e0")]
        want = rp.sfm_forces(*args, w, PARAMS["sfm"])
        assert want["acc"].dtype == dt
        scale = np.abs(want["acc"]).max()
        close(ws.acc[b], want["acc"], precision, scale=scale, what=f"sfm acc, seed {seed}")
        close(ws.pair[b], want["pair"], precision, scale=np.abs(want["pair"]).max(),
              what=f"sfm pair, seed {seed}")
    start = {k: v.copy() for k, v in a.items()}
    run_sfm(ws, a, w, steps=3)
    for b, seed in enumerate(SEEDS):
        x, v = start["pos"][b], start["vel"][b]
        for _ in range(3):
            x, v = rp.sfm_step(x, v, start["v0"][b], start["radius"][b], start["e0"][b], w,
                               PARAMS["sfm"], pp.DT)
        close(a["pos"][b], x, precision, scale=10.0, what=f"sfm pos after 3 steps, seed {seed}")
        close(a["vel"][b], v, precision, scale=np.abs(v).max(),
              what=f"sfm vel after 3 steps, seed {seed}")


def test_cfsm_matches_reference(precision):
    """Directions, speeds and velocities at a state, then 3 steps, over seeds 0-2 (the pillar
    hides some neighbours)."""
    dt = dtype_of(precision)
    a = batch(SEEDS, dt)
    w = np.ascontiguousarray(WALLS, dt)
    ws = workspace("cfsm", len(SEEDS), a["pos"].shape[1])
    run_cfsm(ws, a, w)
    kinds = np.zeros(3, int)  # stopped, slowed, free
    for b, seed in enumerate(SEEDS):
        args = [a[k][b] for k in ("pos", "orientation", "v0", "radius", "e0")]
        d, s, v = rp.cfsm_velocity(*args, w, PARAMS["cfsm"])
        close(ws.direction[b], d, precision, what=f"cfsm direction, seed {seed}")
        close(ws.speed[b], s, precision, what=f"cfsm speed, seed {seed}")
        close(ws.vel[b], v, precision, what=f"cfsm velocity, seed {seed}")
        kinds += [np.sum(s == 0), np.sum((s > 0) & (s < a["v0"][b])), np.sum(s == a["v0"][b])]
        x = a["pos"][b].astype(float)
        close_pairs = np.sum((x[:, None] - x[None]) ** 2, -1) <= PARAMS["cfsm"].cutoff ** 2
        hidden = rp.segments_meet(x[:, None, None], x[None, :, None], WALLS[None, None, :, 0:2],
                                  WALLS[None, None, :, 2:4]).any(-1)
        assert np.sum(close_pairs & hidden) > 0, f"seed {seed}: the pillar hides nobody"
    assert np.all(kinds > 0), f"the scenes should hold stopped, slowed and free walkers: {kinds}"
    start = {k: v.copy() for k, v in a.items()}
    run_cfsm(ws, a, w, steps=3)
    for b, seed in enumerate(SEEDS):
        x, o = start["pos"][b], start["orientation"][b]
        for _ in range(3):
            x, o, _v = rp.cfsm_step(x, o, start["v0"][b], start["radius"][b], start["e0"][b], w,
                                    PARAMS["cfsm"], pp.DT)
        close(a["pos"][b], x, precision, scale=10.0, what=f"cfsm pos after 3 steps, seed {seed}")
        close(a["orientation"][b], o, precision, what=f"cfsm orientation, seed {seed}")


def test_sfm_third_law(precision):
    """The pair forces cancel: |Σ_i F_i| is round-off of Σ_i |F_i| (f_ij = -f_ji, friction
    included)."""
    dt = dtype_of(precision)
    a = batch(SEEDS, dt)
    ws = workspace("sfm", len(SEEDS), a["pos"].shape[1])
    run_sfm(ws, a, np.ascontiguousarray(WALLS, dt))
    eps = np.finfo(dt).eps
    for b, seed in enumerate(SEEDS):
        total = np.abs(ws.pair[b].astype(float).sum(0)).max()
        size = np.abs(ws.pair[b].astype(float)).sum()
        assert size > 1e3, f"seed {seed}: no contact forces to test ({size} N)"
        assert total <= 50 * eps * size, f"seed {seed}: Σ F = {total} N of Σ|F| = {size} N"


# ----------------------------------------------------------------------------- cutoff
def test_cutoff_within_bound():
    """The cell-list kernels (cutoff R_c) against the all-pairs reference: each person's error is
    at most (people beyond R_c) × the far term of pedestrians_params (sfm_far_term,
    cfsm_far_term), and the truncation is really there (the two differ)."""
    runtime.ensure("cpu", "f64")
    for seed in SEEDS:
        a = batch([seed], np.float64, N=120, spacing=0.6, jitter=0.1)
        r_max = float(a["radius"].max())
        x = a["pos"][0]
        far = (np.sqrt(np.sum((x[:, None] - x[None]) ** 2, -1)) > PARAMS["sfm"].cutoff).sum(1)
        ws = workspace("sfm", 1, len(x))
        run_sfm(ws, a, WALLS)
        args = [a[k][0] for k in ("pos", "vel", "v0", "radius", "e0")]
        full = rp.sfm_forces(*args, WALLS, PARAMS["sfm"], cutoff=False)["acc"]
        err = np.sqrt(np.sum((ws.acc[0] - full) ** 2, -1))
        bound = far * pp.sfm_far_term(PARAMS["sfm"], r_max) + 1e-12 * np.abs(full).max()
        assert np.all(err <= bound), f"seed {seed}: sfm error {err.max()} over bound"
        assert err.max() > 1e3 * 1e-16 * np.abs(full).max(), f"seed {seed}: no truncation seen"

        pc = PARAMS["cfsm"]
        farc = (np.sqrt(np.sum((x[:, None] - x[None]) ** 2, -1)) > pc.cutoff).sum(1)
        ws = workspace("cfsm", 1, len(x))
        run_cfsm(ws, a, WALLS)
        args = [a[k][0] for k in ("pos", "v0", "radius", "e0")]
        u, _ = rp.cfsm_steering(*args, WALLS, pc, cutoff=False)
        d, s, _ = rp.cfsm_velocity(a["pos"][0], a["orientation"][0], *args[1:], WALLS, pc,
                                   cutoff=False)
        err = np.sqrt(np.sum((ws.direction[0] - d) ** 2, -1))
        un = np.sqrt(np.sum(u * u, -1))
        bound = 2 * farc * pp.cfsm_far_term(pc, r_max) / un + 1e-12
        assert np.all(err <= bound), f"seed {seed}: cfsm direction error {err.max()} over bound"
        assert err.max() > 0, f"seed {seed}: no truncation seen"
        # v0 T < R_c - 2 r_max: the far people never cap a speed
        assert a["v0"].max() * pc.time_gap < pc.cutoff - 2 * r_max
        np.testing.assert_allclose(ws.speed[0], s, rtol=1e-9, atol=1e-12,
                                   err_msg=f"cfsm speed, seed {seed}")


def test_cutoff_bound_values():
    """The stated bounds (docs/model.md): per far neighbour and in a crowd of 8 people/m²."""
    sfm, cfsm = PARAMS["sfm"], PARAMS["cfsm"]
    assert math.isclose(pp.sfm_far_term(sfm, 0.35), 2000 * math.exp(-1.8 / 0.08) / 80)
    assert pp.sfm_far_term(sfm, 0.35) < 4.3e-9
    assert pp.sfm_far_bound_density(sfm, 0.35, 8.0) < 4.5e-8
    assert pp.cfsm_far_term(cfsm, 0.35) < 8.5e-10
    with pytest.raises(ValueError, match="r_max"):
        pp.sfm_far_term(sfm, 1.3)


# ----------------------------------------------------------------------------- determinism
def test_deterministic_across_threads_and_batches():
    """A run's trajectory is a function of its own inputs: alone or in a batch of 3, 1 thread or
    2, bit for bit (both models, 5 steps, 200 people)."""
    def go(model, seeds):
        a = batch(seeds, np.float64, N=200, spacing=0.5, jitter=0.05)
        ws = workspace(model, len(seeds), 200)
        (run_sfm if model == "sfm" else run_cfsm)(ws, a, WALLS, steps=5)
        return a

    runtime.ensure("cpu", "f64", threads=2)
    for model in ("sfm", "cfsm"):
        together = go(model, SEEDS)
        alone = go(model, [SEEDS[1]])
        for k in ("pos", "vel", "orientation"):
            assert np.array_equal(alone[k][0], together[k][1]), f"{model} {k}: batch changed it"
        runtime.ensure("cpu", "f64", threads=1)
        try:
            one = go(model, SEEDS)
        finally:
            runtime.ensure("cpu", "f64", threads=2)
        for k in ("pos", "vel", "orientation"):
            assert np.array_equal(one[k], together[k]), f"{model} {k}: threads changed it"


# ----------------------------------------------------------------------------- free walkers
def test_free_walker(precision):
    """One person alone: the SFM relaxes as v_k = v0 (1 - (1 - dt/τ)^k) (the scheme's exact
    solution), within dt/(2eτ) v0 of the analytic v0 (1 - e^{-t/τ}); the CFSM walks at v0."""
    dt = dtype_of(precision)
    p = PARAMS["sfm"]
    v0, steps = 1.34, 300
    a = {"pos": np.array([[[3.0, 2.0]]], dt), "vel": np.zeros((1, 1, 2), dt),
         "v0": np.array([[v0]], dt), "radius": np.array([[0.3]], dt),
         "e0": np.array([[[0.6, 0.8]]], dt), "orientation": np.zeros((1, 1, 2), dt)}
    ws = kp.PedestrianWorkspace("sfm", 1, 1, cell_grid([0, 0], [10, 10], p.cutoff))
    h = pp.DT / p.reaction_time
    speeds = []
    for _ in range(steps):
        run_sfm(ws, a, None, steps=1)
        speeds.append(float(np.hypot(*a["vel"][0, 0])))
    k = np.arange(1, steps + 1)
    scheme = v0 * (1 - (1 - h) ** k)
    close(speeds, scheme, precision, scale=v0, what="sfm free relaxation")
    analytic = v0 * (1 - np.exp(-k * pp.DT / p.reaction_time))
    gap = np.abs(np.array(speeds) - analytic).max()
    assert gap <= v0 * h / (2 * math.e) * (1 + 2 * h), f"sfm: {gap} from the exponential"
    pos = np.array([3.0, 2.0]) + np.array([0.6, 0.8]) * pp.DT * scheme.sum()
    close(a["pos"][0, 0], pos, precision, scale=10.0, what="sfm free position")

    ws = kp.PedestrianWorkspace("cfsm", 1, 1, cell_grid([0, 0], [10, 10], 3.0))
    a["pos"][:] = [3.0, 2.0]
    run_cfsm(ws, a, None, steps=steps)
    close(ws.speed[0, 0], v0, precision, what="cfsm free speed")
    close(a["pos"][0, 0], np.array([3.0, 2.0]) + np.array([0.6, 0.8]) * v0 * pp.DT * steps,
          precision, scale=10.0, what="cfsm free position")


# ----------------------------------------------------------------------------- bad input
def test_bad_input_is_one_line():
    runtime.ensure("cpu", "f64")
    a = batch([0], np.float64)
    ws = workspace("sfm", 1, a["pos"].shape[1])
    row = pp.rows("sfm", PARAMS["sfm"])
    cases = [
        (dict(a, pos=a["pos"][:, :-1].copy()), row, "pos:"),
        (dict(a, v0=a["v0"].astype(np.float32)), row, "v0:"),
        (a, row[:, :-1].copy(), "sfm_par:"),
        (a, pp.rows("sfm", pp.SocialForceParams(cutoff=3.0)), "sfm_par: cutoff"),
    ]
    for arrays, r, says in cases:
        with pytest.raises(ValueError) as e:
            kp.sfm_accel(ws, arrays["pos"], arrays["vel"], arrays["v0"], arrays["radius"],
                         arrays["e0"], WALLS, r)
        assert "\n" not in str(e.value) and str(e.value).startswith(says), str(e.value)
    for call, says in [(lambda: pp.rows("sph", PARAMS["sfm"]), "model:"),
                       (lambda: pp.rows("sfm", pp.SocialForceParams(mass=-1.0)), "mass:"),
                       (lambda: kp.PedestrianWorkspace("sph", 1, 1, ws.cells.grid), "model:"),
                       (lambda: pp.rows("cfsm", PARAMS["sfm"]), "params:")]:
        with pytest.raises(ValueError) as e:
            call()
        assert "\n" not in str(e.value) and str(e.value).startswith(says), str(e.value)


def test_draw_people():
    """Per-run draws: a run's people do not depend on the batch; v0 within mean ± 3 sd with the
    normal's moments; radii in the range."""
    v0, r = pp.draw_people(7, 4, 20000)
    v1, r1 = pp.draw_people(7, 1, 20000, first_run=2)
    assert np.array_equal(v0[2], v1[0]) and np.array_equal(r[2], r1[0])
    assert np.all(np.abs(v0 - 1.34) <= 3 * 0.26 + 1e-12)
    assert abs(v0.mean() - 1.34) < 0.01 and abs(v0.std() - 0.26 * 0.986) < 0.01
    assert r.min() >= 0.25 and r.max() <= 0.35
    assert not np.array_equal(v0[0], v0[1])


# ----------------------------------------------------------------------------- JuPedSim
def both(model, ring, exits, starts, targets, v0, radius, steps, precision="f64"):
    """The same scenario in JuPedSim 1.4 and in our kernels (B = 1): people start at rest at
    `starts` and head for the centroid of their exit box (x0, y0, x1, y1); one who is inside
    it at the start of a step leaves after that step (JuPedSim's removal order). Returns the
    positions of both per step (T, N, 2) (NaN once gone) and each person's leaving time [s]."""
    jps = pytest.importorskip("jupedsim")
    shapely = pytest.importorskip("shapely")
    runtime.ensure("cpu", precision)
    dt = dtype_of(precision)
    N = len(starts)
    jm = jps.SocialForceModel() if model == "sfm" else jps.CollisionFreeSpeedModel()
    sim = jps.Simulation(model=jm, geometry=shapely.Polygon(ring), dt=pp.DT)
    boxes = [shapely.box(*e) for e in exits]
    stages = [sim.add_exit_stage(p) for p in boxes]
    journeys = [sim.add_journey(jps.JourneyDescription([s])) for s in stages]
    Agent = (jps.SocialForceModelAgentParameters if model == "sfm"
             else jps.CollisionFreeSpeedModelAgentParameters)
    ids = [sim.add_agent(Agent(position=tuple(map(float, starts[k])),
                               journey_id=journeys[targets[k]], stage_id=stages[targets[k]],
                               desired_speed=float(v0[k]), radius=float(radius[k])))
           for k in range(N)]
    walls = np.ascontiguousarray(pp.walls_table([ring]), dt)
    p = PARAMS[model]
    ws = kp.PedestrianWorkspace(model, 1, N, grid_for_walls(walls, p.cutoff))
    row = pp.rows(model, p)
    a = {"pos": np.array([starts], dt), "vel": np.zeros((1, N, 2), dt),
         "orientation": np.zeros((1, N, 2), dt), "v0": np.array([v0], dt),
         "radius": np.array([radius], dt)}
    goal = np.array([[(e[0] + e[2]) / 2, (e[1] + e[3]) / 2] for e in exits])[list(targets)]
    gone = np.zeros(N, bool)
    t_ours, t_jps = np.full(N, np.nan), np.full(N, np.nan)
    ours, theirs = [], []
    for it in range(steps):
        leave = ~gone & np.array([boxes[targets[k]].contains(shapely.Point(a["pos"][0, k]))
                                  for k in range(N)])
        a["e0"] = np.ascontiguousarray(pp.desired_directions(a["pos"], goal[None]))
        a["e0"][0, gone] = 0
        (run_sfm if model == "sfm" else run_cfsm)(ws, a, walls, steps=1)
        for k in np.nonzero(leave)[0]:  # gone: far away and at rest
            gone[k], t_ours[k] = True, it * pp.DT
            a["pos"][0, k] = (1e4 + 10 * k, 1e4)
            a["vel"][0, k] = 0
            a["v0"][0, k] = 0
        sim.iterate()
        live = {ag.id: ag.position for ag in sim.agents()}
        here = np.full((N, 2), np.nan)
        for k, i in enumerate(ids):
            if i in live:
                here[k] = live[i]
            elif np.isnan(t_jps[k]):
                t_jps[k] = (it - 1) * pp.DT
        theirs.append(here)
        ours.append(np.where(gone[:, None], np.nan, a["pos"][0]))
        if gone.all() and sim.agent_count() == 0:
            break
    return np.array(ours), np.array(theirs), t_ours, t_jps


def deviation(ours, theirs):
    return float(np.nanmax(np.sqrt(np.sum((ours - theirs) ** 2, -1))))


@pytest.mark.parametrize("model,radius", [("sfm", 0.3), ("cfsm", 0.2)])
def test_jupedsim_corridor(model, radius):
    """RiMEA test 1: one person, 1.33 m/s, 40 m along a 2 m wide corridor in 26-34 s; our
    kernels follow JuPedSim step by step (f64) and give its travel time; in f32 within 2 steps."""
    ring = [(0, 0), (42, 0), (42, 2), (0, 2)]
    ours, theirs, t_o, t_j = both(model, ring, [(41, 0, 42, 2)], [(1.0, 1.0)], [0], [1.33],
                                  [radius], 4000)
    assert deviation(ours[:10], theirs[:10]) <= 1e-13
    assert deviation(ours, theirs) <= 1e-11, f"{model}: {deviation(ours, theirs)} m"
    assert t_o[0] == t_j[0] and 26 <= t_j[0] <= 34, (t_o, t_j)
    ours32, _, t32, _ = both(model, ring, [(41, 0, 42, 2)], [(1.0, 1.0)], [0], [1.33], [radius],
                             4000, precision="f32")
    assert abs(t32[0] - t_j[0]) <= 2 * pp.DT + 1e-9, (t32, t_j)


@pytest.mark.parametrize("model", ["sfm", "cfsm"])
def test_jupedsim_head_on(model):
    """Two people walking at each other in a 20 × 4 m corridor, 0.2 m off axis: they pass, and
    both trajectories follow JuPedSim's to round-off, leaving times equal."""
    ring = [(0, 0), (20, 0), (20, 4), (0, 4)]
    r = PARAMS[model].radius
    ours, theirs, t_o, t_j = both(model, ring, [(19, 0, 20, 4), (0, 0, 1, 4)],
                                  [(2.0, 1.9), (18.0, 2.1)], [0, 1], [1.2, 1.4], [r, r], 3000)
    assert np.all(np.isfinite(t_j)), t_j
    assert deviation(ours[:10], theirs[:10]) <= 1e-13
    assert deviation(ours, theirs) <= 1e-9, f"{model}: {deviation(ours, theirs)} m"
    assert np.array_equal(t_o, t_j), (t_o, t_j)


@pytest.mark.parametrize("model", ["sfm", "cfsm"])
def test_jupedsim_room(model):
    """60 people (drawn v0 and radii) leave a 10 × 8 m room by a 2 m exit: every trajectory
    follows JuPedSim's within 1e-7 m (chaotic contacts amplify round-off) and every leaving time
    is JuPedSim's."""
    g = np.random.default_rng(2)
    lat = np.array([(x, y) for x in np.arange(0.8, 8.5, 0.75) for y in np.arange(0.8, 7.4, 0.75)])
    starts = lat[g.choice(len(lat), 60, replace=False)] + g.uniform(-0.05, 0.05, (60, 2))
    v0, r = pp.draw_people(0, 1, 60)
    ours, theirs, t_o, t_j = both(model, [(0, 0), (10, 0), (10, 8), (0, 8)], [(9, 3, 10, 5)],
                                  starts, [0] * 60, v0[0], r[0], 3000)
    assert np.all(np.isfinite(t_j)), "everyone leaves"
    assert deviation(ours[:10], theirs[:10]) <= 1e-13
    assert deviation(ours, theirs) <= 1e-7, f"{model}: {deviation(ours, theirs)} m"
    assert np.array_equal(t_o, t_j), np.abs(t_o - t_j).max()
