"""The report's "Controllers compared" section on synthetic results (no simulator): the bootstrap
interval of a median, the rankings per slice and per setup, the paper's claims per controller, and
that the section appears only where the sweep's controller axis varies."""
from __future__ import annotations

import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import rankdata

from taichi_evac.report.claims import paper_claims
from taichi_evac.report.compare import controller_comparison, controller_order, controllers_vary
from taichi_evac.report.overview import headline
from taichi_evac.report.stats import BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, bootstrap_median_ci, rank_desc
from taichi_evac.report.study_data import load_study
from taichi_evac.report.tables import cell_summary
from taichi_evac.report.render import build_context, render_html
from taichi_evac.study.grid import parse_sweep
from taichi_evac.study.results import ChunkResult, curve_steps
from taichi_evac.study.runner import plan_chunks
from taichi_evac.study.store import Store

CONTROLLERS = ["paper", "naive", "none", "paper-nonadaptive"]


def fake(task, rate_of) -> ChunkResult:
    """A chunk whose runs have the rate ``rate_of(scenario)`` ± a few thousandths (the median of
    an even number of seeds is that rate exactly)."""
    s = task.scenario
    B, steps = task.runs, curve_steps(s.steps)
    k = np.asarray(task.seed_indices, float)
    rate = np.clip(rate_of(s) + 0.002 * (k - k.mean()), 0, 1)
    l2 = np.linspace(3.0, 1.0, len(steps))[None, :] + 0.01 * k[:, None]
    return ChunkResult(
        task=task, evacuation_rate=rate, l2_initial=l2[:, 0], l2_final=l2[:, -1], curve_steps=steps,
        curve_times=steps * s.dt, l2_curve=l2, safeguard_events=np.zeros(B, int),
        eta_max_raw=np.zeros(B), nonfinite=np.zeros(B, bool), seconds=0.01 * B,
        runtime={"arch": "cpu", "precision": "f64", "threads": 1}, host="h", pid=1,
        started_at=time.time(), finished_at=time.time())


def make_study(root, rate_of, axes, base=None, seeds=4):
    sweep = parse_sweep({"name": "controllers", "seeds": seeds, "base": base or {"T": 1.0}, "axes": axes})
    cells = {c.cell_id: c for c in sweep.cells}
    with Store.open(root, sweep) as store:
        for t in [p for b in plan_chunks(sweep, set(), seeds, 1) for p in getattr(b, "parts", (b,))]:
            store.write_chunk(fake(t, rate_of), cells[t.cell_id], "s")
        store.record_session({"id": "s", "started": time.time() - 5, "finished": time.time(),
                              "runs_computed": sweep.n_runs, "runs_before": 0, "status": "finished"})
    return load_study(root)


def paper_rate(s) -> float:
    """Every paper claim holds (as in test_report_analysis.test_claims_that_hold)."""
    if s.humans >= 200 and s.robots >= 10:
        return 0.97 - (0.02 if s.setup != "none" else 0)
    return 0.2 + 0.001 * s.humans + 0.05 * s.robots - (0.05 if s.setup != "none" else 0)


def rate(s) -> float:
    """paper best without obstacles, paper-nonadaptive best with them; naive ties it in one slice."""
    if s.controller == "paper":
        return paper_rate(s)
    if s.controller == "paper-nonadaptive":
        return paper_rate(s) + (0.01 if s.setup == "static" else -0.01)
    if s.controller == "naive":
        if (s.humans, s.robots, s.setup) == (50, 4, "static"):
            return paper_rate(s) + 0.01  # = paper-nonadaptive here: a tie for rank 1
        return 0.3 + 0.001 * s.humans  # rises with N only; obstacles change nothing
    return 0.1 + (0.1 if s.setup == "static" else 0.0)  # none: every claim fails


AXES = {"controller": CONTROLLERS, "humans": [50, 200], "robots": [4, 12], "setup": ["none", "static"]}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    return make_study(tmp_path_factory.mktemp("controllers"), rate, AXES)


@pytest.fixture(scope="module")
def comparison(study):
    return controller_comparison(study, cell_summary(study))


# -- the bootstrap interval ----------------------------------------------------------------------
def test_bootstrap_interval_contains_the_median_and_is_deterministic():
    rng = np.random.default_rng(7)
    samples = [rng.normal(0.5, 0.1, n) for n in (1, 2, 3, 7, 8, 31, 32, 32)]
    samples.append(np.array([0.2, np.nan, 0.4, np.inf, 0.3]))  # non-finite values are dropped
    samples.append(np.array([]))
    med, lo, hi = bootstrap_median_ci(samples)
    finite = [x[np.isfinite(x)] for x in samples[:-1]]
    np.testing.assert_array_equal(med[:-1], [np.median(x) for x in finite])
    assert np.all(lo[:-1] <= med[:-1]) and np.all(med[:-1] <= hi[:-1])
    assert np.all(lo[:-1] >= [x.min() for x in finite]) and np.all(hi[:-1] <= [x.max() for x in finite])
    assert np.isnan(med[-1]) and np.isnan(lo[-1]) and np.isnan(hi[-1])
    assert lo[0] == hi[0] == samples[0][0]  # one run: nothing to resample
    assert hi[6] - lo[6] > 0.01
    # deterministic, and a sample's interval does not depend on the other samples
    again = bootstrap_median_ci(samples)
    for a, b in zip((med, lo, hi), again):
        np.testing.assert_array_equal(a, b)
    alone = bootstrap_median_ci([samples[6]])
    assert (alone[1][0], alone[2][0]) == (lo[6], hi[6])


def test_bootstrap_matches_the_plain_resampling():
    """The sorted-index shortcut gives exactly the quantiles of the medians of the resamples."""
    rng = np.random.default_rng(3)
    for n in (5, 6, 32):
        x = np.sort(rng.uniform(0, 1, n))  # the draws index the sorted sample
        draws = np.random.default_rng([BOOTSTRAP_SEED, n]).integers(
            0, n, size=(BOOTSTRAP_RESAMPLES, n))
        want = np.quantile(np.median(x[draws], axis=1), [0.025, 0.975])
        _, lo, hi = bootstrap_median_ci([x])
        np.testing.assert_allclose([lo[0], hi[0]], want, rtol=0, atol=1e-12)


def test_bootstrap_width_and_speed():
    # 400 cells x 32 seeds: vectorised, well under a second (the bound is loose for a busy machine)
    rng = np.random.default_rng(0)
    samples = list(rng.normal(0.0, 1.0, (400, 32)))
    t0 = time.perf_counter()
    med, lo, hi = bootstrap_median_ci(samples)
    assert time.perf_counter() - t0 < 5.0
    # the median of 32 standard normals: standard error ≈ 1.2533/√32 ≈ 0.22, a 95% interval ≈ 0.87 wide
    width = np.mean(hi - lo)
    assert 0.6 < width < 1.2, width
    # and it covers the true median 0 about 95% of the time
    assert 0.88 < np.mean((lo <= 0) & (0 <= hi)) <= 1.0
    # another seed: other intervals, but close ones
    _, lo1, hi1 = bootstrap_median_ci(samples, seed=1)
    assert np.any(lo1 != lo) and np.any(hi1 != hi)
    assert np.mean(np.abs(lo1 - lo)) < 0.05 and np.mean(np.abs(hi1 - hi)) < 0.05


# -- rankings ------------------------------------------------------------------------------------
def test_rank_desc_ties_share_the_best_rank():
    r = rank_desc([0.5, 0.9, 0.5, 0.1, np.nan, 0.9 + 1e-12])
    np.testing.assert_array_equal(r[[0, 1, 2, 3, 5]], [3, 1, 3, 5, 1])
    assert np.isnan(r[4])


def test_controller_order():
    assert controller_order(["zeta", "paper", "none", "alpha", "paper-herd", "paper"]) == [
        "none", "paper", "paper-herd", "alpha", "zeta"]


def test_slices_medians_and_ranks(study, comparison):
    cmp = comparison
    assert cmp.controllers == ["none", "naive", "paper", "paper-nonadaptive"]
    assert cmp.slice_keys == ["humans", "robots", "setup"]
    t = cmp.table
    assert len(t) == 8 * 4 and set(t["runs"]) == {4}
    # every slice: the medians are the known rates, the ranks those of scipy's "min" ranking
    for (h, n, s), sl in t.groupby(["humans", "robots", "setup"]):
        want = {c: rate(SimpleNamespace(controller=c, humans=h, robots=n, setup=s)) for c in CONTROLLERS}
        np.testing.assert_allclose(sl["median"], [want[c] for c in sl["controller"]], atol=1e-12)
        expect = rankdata([-round(want[c], 9) for c in sl["controller"]], method="min")
        np.testing.assert_array_equal(sl["rank"], expect)
        assert np.all(sl["lo"] <= sl["median"]) and np.all(sl["median"] <= sl["hi"])
    tie = t[(t["humans"] == 50) & (t["robots"] == 4) & (t["setup"] == "static")].set_index("controller")
    assert tie.loc["naive", "rank"] == tie.loc["paper-nonadaptive", "rank"] == 1
    assert tie.loc["paper", "rank"] == 3 and tie.loc["none", "rank"] == 4
    row = next(r for r in cmp.slice_rows() if r["slice"] == "humans=50, robots=4, setup=static")
    assert row["by"]["naive"]["rank"] == 1 and row["values"] == {"humans": 50, "robots": 4, "setup": "static"}
    assert [p.slices for p in cmp.panels][0] == ["N=50, n=4", "N=50, n=12", "N=200, n=4", "N=200, n=12"]


def test_ranking_per_setup_and_headline(study, comparison):
    cmp = comparison
    assert cmp.best == {"none": ["paper"], "static": ["paper-nonadaptive"]}
    o = cmp.overall.set_index(["setup", "controller"])
    assert o.loc[("none", "paper"), "mean_rank"] == 1 and o.loc[("none", "paper"), "wins"] == 4
    assert o.loc[("none", "paper-nonadaptive"), "mean_rank"] == 2
    assert o.loc[("static", "paper-nonadaptive"), "wins"] == 4 and o.loc[("static", "naive"), "wins"] == 1
    assert o.loc[("static", "paper"), "mean_rank"] == pytest.approx((2 + 2 + 2 + 3) / 4)
    assert list(cmp.overall[cmp.overall["setup"] == "none"]["controller"]) == [
        "paper", "paper-nonadaptive", "naive", "none"]
    summary = cell_summary(study)
    head = headline(study, summary, paper_claims(study, summary))
    assert [(b["setup"], b["best"]) for b in head["controllers"]] == [
        ("none", ["paper"]), ("static", ["paper-nonadaptive"])]
    assert head["controllers"][0]["slices"] == 4


def test_best_names_every_tied_controller(tmp_path):
    # two controllers identical everywhere: both are best; a third is worse
    study = make_study(tmp_path, lambda s: 0.4 if s.controller == "none" else 0.8,
                       axes={"controller": ["paper", "naive", "none"], "robots": [4, 8]},
                       base={"T": 1.0, "humans": 50})
    cmp = controller_comparison(study, claims=False)
    assert cmp.best == {"none": ["naive", "paper"]}  # setup "none" (the base's), controllers in display order
    assert set(cmp.table.loc[cmp.table["controller"] != "none", "rank"]) == {1}
    assert cmp.slice_keys == ["robots"] and [r["slice"] for r in cmp.slice_rows()] == ["robots=4", "robots=8"]
    html = render_html(build_context(study))
    assert "naive = paper" in html


def test_incomplete_slices_are_left_out_of_the_overall_ranking(study):
    # drop paper's runs in one slice: that slice is ranked without it but not in the mean ranks
    cell = study.cells[(study.cells["controller"] == "paper") & (study.cells["humans"] == 50)
                       & (study.cells["robots"] == 4) & (study.cells["setup"] == "none")]["cell_id"].iloc[0]
    partial = replace(study, runs=study.runs[study.runs["cell_id"] != cell].reset_index(drop=True))
    cmp = controller_comparison(partial, claims=False)
    t = cmp.table.set_index(["slice", "controller"])
    assert np.isnan(t.loc[("humans=50, robots=4, setup=none", "paper"), "rank"])
    assert t.loc[("humans=50, robots=4, setup=none", "paper-nonadaptive"), "rank"] == 1
    o = cmp.overall.set_index(["setup", "controller"])
    assert o.loc[("none", "paper"), "slices"] == 3 and o.loc[("none", "paper"), "slices_total"] == 4
    assert o.loc[("none", "paper"), "mean_rank"] == 1 and cmp.best["none"] == ["paper"]
    html = render_html(build_context(partial))
    assert 'title="0 runs">—</td>' in html and "3 / 3 (4 planned)" in html


def test_axis_missing_from_some_cells_is_its_own_slice(study):
    # an axis that only some cells have (a later column): cells without it make their own slices
    cells = study.cells.copy()
    cells["contact"] = np.where(cells["humans"] == 200, "stable", None)
    config = dict(study.config, axes={**study.config["axes"], "contact": ["stable"]})
    cmp = controller_comparison(replace(study, cells=cells, config=config), claims=False)
    labels = [r["slice"] for r in cmp.slice_rows()]
    assert len(labels) == 8
    assert "humans=50, robots=4, setup=none" in labels
    assert "humans=200, robots=4, setup=none, contact=stable" in labels


# -- paper claims per controller -----------------------------------------------------------------
def test_paper_claims_per_controller(comparison):
    m = {row["claim"]: row["by"] for row in comparison.claim_matrix()}
    assert len(m) == 5
    assert [m[c]["paper"].verdict for c in m] == ["holds"] * 5
    assert [m[c]["none"].verdict for c in m] == ["fails"] * 5
    naive = [m[c]["naive"].verdict for c in m]
    assert naive[0] == "holds" and naive[1] == "fails" and naive[2] == "fails"
    assert "rises in 4/4 slices" in m["Evacuation rate rises with the number of humans N"]["naive"].detail


def test_claims_per_controller_in_groups_and_not_testable(tmp_path):
    # friction makes two groups; with one humans value the trend in N is not testable
    study = make_study(tmp_path, lambda s: {"paper": 0.95 if s.friction > 0 else 0.5,
                                            "naive": 0.5, "none": 0.95}[s.controller],
                       axes={"controller": ["paper", "naive", "none"], "friction": [0.0, 0.5]},
                       base={"T": 1.0, "humans": 250, "robots": 16})
    cmp = controller_comparison(study)
    m = {row["claim"]: row["by"] for row in cmp.claim_matrix()}
    high = m["For N ≥ 200 and n ≥ 10, over 90% are evacuated"]
    assert (high["paper"].verdict, high["paper"].held, high["paper"].tested) == ("partly", 1, 2)
    assert high["naive"].verdict == "fails" and high["none"].verdict == "holds"
    assert "friction=0.5: holds" in high["paper"].detail
    trend = m["Evacuation rate rises with the number of humans N"]
    assert {c: v.verdict for c, v in trend.items()} == dict.fromkeys(["none", "naive", "paper"], "not testable")
    assert cmp.slice_keys == ["friction"]


# -- the report ----------------------------------------------------------------------------------
def test_section_in_the_report(study):
    ctx = build_context(study)
    assert ctx["controllers"] is not None and "controllers" in ctx["figs"]
    html = render_html(ctx)
    assert html.count("Controllers compared") == 1 and 'href="#controllers"' in html
    assert 'id="controller-slices"' in html and "<details>" in html
    assert "Best controller · setup none" in html and "Best controller · setup static" in html
    card = html[html.index("Best controller · setup static"):]
    assert card[: card.index("</div></div>")].count("paper-nonadaptive") == 1
    assert "not testable" not in html.split('id="controller-claims"')[1].split("</table>")[0]


@pytest.mark.parametrize("axes, base", [
    ({"humans": [50, 200], "setup": ["none", "static"]}, {"T": 1.0, "robots": 4}),
    ({"controller": ["paper"], "friction": [0.0, 0.5]}, {"T": 1.0, "humans": 50, "robots": 4}),
    ({"friction": [0.0, 0.5]}, {"T": 1.0, "humans": 50, "robots": 4, "controller": "naive"}),
])
def test_no_section_without_a_varying_controller(tmp_path, axes, base):
    study = make_study(tmp_path, lambda s: 0.5, axes=axes, base=base)
    assert not controllers_vary(study) and controller_comparison(study) is None
    summary = cell_summary(study)
    assert headline(study, summary, paper_claims(study, summary))["controllers"] is None
    ctx = build_context(study)
    assert ctx["controllers"] is None and "controllers" not in ctx["figs"]
    html = render_html(ctx)
    for text in ("Controllers compared", 'id="controllers"', "#controllers", "Best controller", "bootstrap"):
        assert text not in html
