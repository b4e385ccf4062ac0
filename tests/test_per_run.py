"""Per-run parameters: runs of one batch with their own gains, friction, evacuation radius and
herding values give, bit for bit, what each gives simulated alone."""
import numpy as np
import pytest

from taichi_evac import Scenario, scenario_from_dict
from taichi_evac.params import PER_RUN_KEYS, batch_key
from taichi_evac.simulation import Simulator, simulate, simulate_runs


def _variants(controller):
    base = {"humans": 40, "robots": 5, "setup": "dynamic", "controller": controller, "T": 2.0,
            "contact": "stable" if controller == "herd" else "paper",
            "herd": {"spread_time": 0.5, "herders": 0.5, "min_group": 0.05}}
    changes = [{}, {"gains": {"k_u": 0.4, "k_eta": 0.02, "eta_max": 1.0}},
               {"friction": 0.3, "evac_radius": 0.25},
               {"robot": {"k_r": 0.01, "nu": 2.0}, "herd": {"delta": 0.08, "guide_speed": 0.1}},
               {"robot": {"K_amplitude": 0.08, "K_width": 0.02, "K_radius": 0.2,
                          "start_spacing": 0.06},
                "obstacle": {"g2_strength": 0.001, "g2_range": 0.05, "amplitude": 0.05,
                             "omega": 0.5},
                "estimator": {"bandwidth": 0.05, "velocity_eps": 0.01},
                "human": {"g1_amplitude": 0.02}}]
    out = []
    for c in changes:
        d = {**base, **c}
        if "herd" in c:
            d["herd"] = {**base["herd"], **c["herd"]}
        out.append(scenario_from_dict(d))
    return out


@pytest.mark.parametrize("controller", ["paper", "herd"])
def test_mixed_batch_equals_cells_alone(controller):
    scen = _variants(controller)
    assert len({batch_key(s) for s in scen}) == 1
    runs = [s for s in scen for _ in range(2)]  # two seeds per variant, in one batch
    idx = [k for _ in scen for k in range(2)]
    mixed = simulate_runs(runs, seed=4, run_indices=idx)
    for v, s in enumerate(scen):
        alone = simulate(s, runs=2, seed=4)
        for k in range(2):
            b = 2 * v + k
            assert np.array_equal(mixed.l2_error[b], alone.l2_error[k]), (v, k)
            assert mixed.evacuation_rate[b] == alone.evacuation_rate[k]
            assert mixed.peak_speed[b] == alone.peak_speed[k]
    # and the variants really differ from one another (the herd ignores the paper's gains)
    distinct = {float(mixed.l2_error[2 * v, -1]) for v in range(len(scen))}
    assert len(distinct) == (len(scen) if controller == "paper" else len(scen) - 1)


def test_structural_difference_is_refused():
    a, b = Scenario(humans=30), Scenario(humans=40)
    with pytest.raises(ValueError, match=r"run_scenarios\[1\]: differs .* .humans."):
        Simulator(a, run_scenarios=[a, b])
    assert "gains.k_u" in PER_RUN_KEYS and "humans" not in PER_RUN_KEYS


def test_sweep_over_gains_shares_batches(tmp_path):
    """A sweep whose axes are per-run values runs its cells together in batches, and every run's
    numbers equal those of its cell simulated alone."""
    import pandas as pd

    from taichi_evac.study import run_sweep
    from taichi_evac.study.grid import parse_sweep
    from taichi_evac.study.results import BatchTask
    from taichi_evac.study.runner import plan_chunks

    cfg = {"name": "gains", "seeds": 3, "chunk": 8,
           "base": {"humans": 30, "robots": 4, "T": 1.0, "controller": "paper"},
           "axes": {"gains.k_u": [0.05, 0.1, 0.4], "friction": [0.0, 0.3]}}
    tasks = plan_chunks(parse_sweep(cfg), set(), 8, None)
    assert any(isinstance(t, BatchTask) for t in tasks) and sum(t.runs for t in tasks) == 18
    assert all(t.runs <= 8 for t in tasks)
    out = run_sweep(cfg, tmp_path / "g", workers=0, progress=False)
    assert out.complete
    runs = pd.read_parquet(tmp_path / "g" / "runs.parquet")
    assert len(runs) == 18
    for (k_u, fr), df in runs.groupby(["gains.k_u", "friction"]):
        s = scenario_from_dict({**cfg["base"], "gains": {"k_u": k_u}, "friction": fr})
        alone = simulate(s, runs=3, seed=0)
        got = df.sort_values("seed_index")
        np.testing.assert_array_equal(got["evacuation_rate"].to_numpy(), alone.evacuation_rate)
        np.testing.assert_array_equal(got["l2_error_final"].to_numpy(), alone.l2_error[:, -1])


# Values behind per-run tables (ρ*, the RBF factors) and the obstacles' layout and contact: for
# each key, two values in one batch (two seeds each) against each value simulated alone.
_TABLE_KEYS = [
    ("estimator.target_sigma", (0.085, 0.12), {"controller": "paper"}),
    ("gains.rbf_width", (0.2, 0.3), {"controller": "paper"}),
    ("gains.rbf_width", (0.2, 0.3), {"controller": "paper-herd",
                                     "herd": {"spread_time": 0.5, "herders": 0.5}}),
    ("obstacle.gap", (0.02, 0.06), {"controller": "naive"}),
    ("obstacle.robot_box", (0.35, 0.5), {"controller": "naive"}),
    ("obstacle.contact_substeps", (32, 4), {"controller": "naive", "contact": "stable"}),
    ("obstacle.side", (0.05, 0.09), {"controller": "naive"}),
    ("obstacle.side", (0.05, 0.09), {"controller": "naive", "contact": "stable"}),
    ("human.C_r", (0.02, 0.03), {"controller": "paper"}),
    ("human.C_a", (0.01, 0.005), {"controller": "paper"}),
    # σ_r and σ_a together, keeping σ_a = 2σ_r (the one-exponential path), and apart
    ("human.sigma_r", (0.05, 0.07), {"controller": "paper", "human": {"sigma_a": 0.15}}),
    ("human.sigma_a", (0.1, 0.14), {"controller": "naive", "human": {"sigma_r": 0.06}}),
]

_STATE = ("human_pos", "human_vel", "robot_pos", "robot_vel", "robot_theta", "obs_center0",
          "obs_motion", "obs_edges", "w_hat")


def _with(base: dict, key: str, value) -> dict:
    table, _, name = key.rpartition(".")
    if not table:
        return {**base, key: value}
    return {**base, table: {**base.get(table, {}), name: value}}


@pytest.mark.parametrize("key, values, extra", _TABLE_KEYS,
                         ids=[f"{k}-{x['controller']}" for k, _, x in _TABLE_KEYS])
def test_table_key_mixed_batch_equals_runs_alone(key, values, extra):
    base = {"humans": 30, "robots": 4, "setup": "dynamic", "T": 1.0, **extra}
    scen = [scenario_from_dict(_with(base, key, v)) for v in values]
    assert key in PER_RUN_KEYS and batch_key(scen[0]) == batch_key(scen[1])
    runs = [s for s in scen for _ in range(2)]
    idx = [k for _ in scen for k in range(2)]
    mixed = Simulator(scen[0], seed=5, run_indices=idx, run_scenarios=runs)
    mixed.step(scen[0].steps)
    got = mixed.result()
    finals = []
    for v, s in enumerate(scen):
        alone = Simulator(s, runs=2, seed=5)
        alone.step(s.steps)
        want = alone.result()
        for k in range(2):
            b = 2 * v + k
            for name in _STATE:
                assert np.array_equal(getattr(mixed.state, name)[b],
                                      getattr(alone.state, name)[k]), (key, v, k, name)
            assert np.array_equal(got.l2_error[b], want.l2_error[k]), (key, v, k)
            assert np.array_equal(got.rho_star[b], want.rho_star[k]), (key, v, k)
            assert got.safeguard_events[b] == want.safeguard_events[k]
            assert got.peak_speed[b] == want.peak_speed[k]
        finals.append([getattr(mixed.state, name)[2 * v].copy() for name in _STATE]
                      + [got.l2_error[2 * v]])
    # the two values really give different runs
    assert not all(np.array_equal(x, y) for x, y in zip(*finals)), key


def test_one_exponential_path_defines_the_batch():
    """Runs may differ in C_r, σ_r, C_a, σ_a, but σ_a = 2σ_r must hold in all or none of them."""
    one, two = Scenario(), scenario_from_dict({"human": {"sigma_a": 0.12}})
    assert one.human.one_exponential and not two.human.one_exponential
    assert batch_key(one) != batch_key(two)
    with pytest.raises(ValueError, match=r"run_scenarios\[1\]: σ_a = 2σ_r holds for this run"):
        Simulator(one, run_scenarios=[one, two])


def test_table_keys_share_batches():
    """Cells that differ only in ρ*'s width, the RBF width, the obstacles' layout values and the
    contact sub-steps are planned as one batch."""
    from taichi_evac.study.grid import parse_sweep
    from taichi_evac.study.results import BatchTask
    from taichi_evac.study.runner import plan_chunks

    cfg = {"name": "tables", "seeds": 1, "chunk": 64,
           "base": {"humans": 30, "robots": 4, "T": 1.0, "setup": "dynamic", "contact": "stable"},
           "axes": {"estimator.target_sigma": [0.085, 0.1], "gains.rbf_width": [0.2, 0.3],
                    "obstacle.gap": [0.02, 0.04], "obstacle.robot_box": [0.35, 0.4],
                    "obstacle.contact_substeps": [16, 32]}}
    sweep = parse_sweep(cfg)
    assert len(sweep.cells) == 32 and len({batch_key(c.scenario) for c in sweep.cells}) == 1
    tasks = plan_chunks(sweep, set(), 64, None)
    assert len(tasks) == 1 and isinstance(tasks[0], BatchTask) and tasks[0].runs == 32


def test_each_run_keeps_its_own_rho_star():
    """SimResult.rho_star is (B, G, G); a sweep's representative snapshot takes its run's ρ*."""
    from taichi_evac import tables
    from taichi_evac.study.results import representative_snapshot

    scen = [scenario_from_dict({"humans": 20, "robots": 3, "T": 0.3, "controller": "naive",
                                "estimator": {"target_sigma": sig}}) for sig in (0.085, 0.12)]
    res = simulate_runs(scen, snapshot_times=(0.1,))
    assert res.rho_star.shape == (2, scen[0].grid, scen[0].grid)
    for b, s in enumerate(scen):
        assert np.array_equal(res.rho_star[b], tables.target_density(s))
        assert np.array_equal(representative_snapshot(res, b)["rho_star"],
                              tables.target_density(s))
