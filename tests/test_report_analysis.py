"""The report's numbers on synthetic results (no simulator): the paper-claim checks and a partial
study's report."""
from __future__ import annotations

import time

import numpy as np

from taichi_evac.report.claims import paper_claims
from taichi_evac.report.study_data import load_study
from taichi_evac.report.tables import cell_summary
from taichi_evac.report.render import build_context, render_html, render_report
from taichi_evac.study.grid import parse_sweep
from taichi_evac.study.results import ChunkResult, curve_steps
from taichi_evac.study.runner import plan_chunks
from taichi_evac.study.store import Store


def fake(task, rate_of) -> ChunkResult:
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


def make_study(tmp_path, rate_of, axes=None, base=None, fraction=1.0):
    sweep = parse_sweep({"name": "synthetic", "seeds": 4, "base": base or {"T": 1.0},
                         "axes": axes or {"humans": [50, 200, 250], "robots": [4, 10, 12],
                                          "setup": ["none", "static"]}})
    cells = {c.cell_id: c for c in sweep.cells}
    with Store.open(tmp_path, sweep) as store:
        tasks = [p for t in plan_chunks(sweep, set(), 4, 1) for p in getattr(t, "parts", (t,))]
        for t in tasks[: int(round(fraction * len(tasks)))]:
            store.write_chunk(fake(t, rate_of), cells[t.cell_id], "s")
        store.record_session({"id": "s", "started": time.time() - 5, "finished": time.time(),
                              "runs_computed": sweep.n_runs, "runs_before": 0, "status": "finished"})
    return load_study(tmp_path)


def verdicts(study):
    summary = cell_summary(study)
    return [(c.claim.split(" ")[0:5], c.verdict) for c in paper_claims(study, summary)], summary


def test_claims_that_hold(tmp_path):
    # rises with N and n; obstacles cost 5 points, 2 where N >= 200 and n >= 10 (> 90 % there)
    def rate(s):
        big = s.humans >= 200 and s.robots >= 10
        if big:
            return 0.97 - (0.02 if s.setup != "none" else 0)
        return 0.2 + 0.001 * s.humans + 0.05 * s.robots - (0.05 if s.setup != "none" else 0)

    study = make_study(tmp_path, rate)
    claims = paper_claims(study, cell_summary(study))
    assert [c.verdict for c in claims] == ["holds"] * 5, [(c.claim, c.measured) for c in claims]
    assert "250: " in claims[0].measured and "rises in 6/6 slices" in claims[0].measured


def test_claims_that_do_not_hold(tmp_path):
    def rate(s):  # flat in N and n, obstacles *raise* it by 0.1, far from 90 %
        return 0.1 + (0.1 if s.setup == "static" else 0.0)

    study = make_study(tmp_path, rate)
    claims = paper_claims(study, cell_summary(study))
    assert [c.verdict for c in claims] == ["does not hold"] * 5, [(c.claim, c.measured) for c in claims]
    assert "largest gap 0.100" in claims[4].measured


def test_claims_not_covered_and_per_group(tmp_path):
    study = make_study(tmp_path, lambda s: 0.55 + 0.4 * (s.controller == "paper"),
                       axes={"controller": ["paper", "none"], "friction": [0.0, 0.5]},
                       base={"T": 1.0, "humans": 250, "robots": 16})
    claims = paper_claims(study, cell_summary(study))
    assert [c.verdict for c in claims[:3]] == ["not covered"] * 3
    assert "one humans value (250)" in claims[0].measured
    # the 90 % claim is measured in each group (controller × friction)
    high = [c for c in claims if "over 90%" in c.claim]
    assert [(c.scope, c.verdict) for c in high] == [
        ("controller=paper, friction=0", "holds"), ("controller=paper, friction=0.5", "holds"),
        ("controller=none, friction=0", "does not hold"), ("controller=none, friction=0.5", "does not hold")]
    assert claims[-1].verdict == "not covered"
    ctx = build_context(study)
    assert "comparison" in ctx["figs"] and "heatmap" not in ctx["figs"]


def test_partial_study_report(tmp_path):
    study = make_study(tmp_path, lambda s: 0.3, fraction=0.5)
    summary = cell_summary(study)
    assert (summary["runs"] == 0).sum() == 9 and (summary["runs"] == 4).sum() == 9
    html = render_html(build_context(study))
    assert "Incomplete study: 36 of 72 runs" in html
    assert "No snapshot stored yet" in html
    assert render_report(tmp_path).exists()
