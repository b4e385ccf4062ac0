"""Fidelity: the batched Taichi simulator and the independent NumPy reference agree in
distribution. Trajectories are chaotic (the f64 and f32 paths part after a few hundred steps), so
the test compares the mean evacuation rate over 32 seeds: within 3 standard errors."""
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from taichi_evac import HumanParams, Scenario, simulate

RUNS = 32


def _reference_rate(args):
    scenario, seed, run = args
    from taichi_evac import reference

    return reference.simulate(scenario, seed=seed, run=run)["evacuation_rate"]


@pytest.mark.slow
@pytest.mark.parametrize("controller, friction, humans, robots, T", [
    # CI's cell: the same comparison on a smaller crowd over half the horizon (the reference's
    # pair loop is O(N²) a step: about a tenth of the full cell's time)
    pytest.param("naive", 0.5, 100, 8, 40.0, marks=pytest.mark.ci),
    ("naive", 0.5, 250, 16, 80.0),
    ("naive", 0.0, 250, 16, 80.0),
    ("paper", 0.5, 250, 16, 80.0),
    ("paper", 0.0, 250, 16, 80.0),
])
def test_mean_evacuation_rate_matches_reference(controller, friction, humans, robots, T):
    s = Scenario(humans=humans, robots=robots, setup="none", controller=controller, T=T,
                 human=HumanParams(friction=friction))
    ti = simulate(s, runs=RUNS, seed=2024).evacuation_rate
    with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn")) as pool:
        ref = np.array(list(pool.map(_reference_rate, [(s, 2024, k) for k in range(RUNS)])))
    se = np.sqrt(ti.var(ddof=1) / RUNS + ref.var(ddof=1) / RUNS)
    diff = ti.mean() - ref.mean()
    msg = (f"{controller} γ={friction} N={humans} n={robots} T={T}: taichi {ti.mean():.4f} ± {ti.std(ddof=1) / RUNS**.5:.4f}, "
           f"reference {ref.mean():.4f} ± {ref.std(ddof=1) / RUNS**.5:.4f}, diff {diff:+.4f}, "
           f"3 s.e. = {3 * se:.4f}")
    print(msg)
    assert abs(diff) <= 3 * se + 1e-12, msg
