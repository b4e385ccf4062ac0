"""``taichi-evac tune``: config validation, a search that must improve, SIGKILL + resume, best.toml.

Tiny problems (N = 20, n = 3, T = 2, 2-3 generations of 4 candidates, 2 seeds): seconds each.
"""
from __future__ import annotations

import copy
import math
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from taichi_evac.config import ConfigError, load_toml, scenario_from_dict
from taichi_evac.report.tune import render_tune_report
from taichi_evac.study import tune as tn

ROOT = Path(__file__).resolve().parents[1]

TINY = {
    "name": "tiny",
    "seeds": 2,
    "holdout_seeds": 3,
    "budget": 2,
    "population": 4,
    "seed": 0,
    "base": {"controller": "paper", "humans": 20, "robots": 3, "T": 2.0, "precision": "f32"},
    # evac_radius: the rate at T only grows with it (the dynamics do not depend on it), so a
    # search from the default 0.15 (the lower bound) must find better values
    "search": {"evac_radius": [0.15, 0.45, "linear"], "gains.k_u": [0.01, 1.0, "log"]},
    "cells": {"setup": ["none", "static"]},
}


def tiny(**changes) -> dict:
    d = copy.deepcopy(TINY)
    d.update(changes)
    return d


def write_toml(path: Path, d: dict) -> Path:
    path.write_text(tn.to_toml({k: v for k, v in d.items() if not isinstance(v, dict)})
                    + "".join(_table(k, v) for k, v in d.items() if isinstance(v, dict)))
    return path


def _table(name: str, t: dict) -> str:
    lines = [f"\n[{name}]"]
    for k, v in t.items():
        lines.append(f"{tn._toml_key(k)} = {tn._toml_value(v)}")
    return "\n".join(lines) + "\n"


# -- validation --------------------------------------------------------------------------------
@pytest.mark.parametrize("key, spec, needle", [
    ("gains.nope", [0.1, 1.0, "log"], "unknown key"),
    ("nope", [0.1, 1.0, "linear"], "unknown key"),
    ("humans", [10, 100, "linear"], "not a per-run value"),
    ("robots", [2, 8, "linear"], "not a per-run value"),
    ("grid", [10, 40, "linear"], "not a per-run value"),
    ("gains.rbf_lattice", [3, 7, "linear"], "not a per-run value"),
    ("dt", [0.05, 0.2, "linear"], "not a per-run value"),
    ("T", [1.0, 10.0, "linear"], "not a per-run value"),
    ("gains.k_u", [1.0, 1.0, "log"], "must be < upper"),
    ("gains.k_u", [1.0, 0.5, "linear"], "must be < upper"),
    ("gains.k_u", [0.0, 1.0, "log"], "log scale needs bounds > 0"),
    ("gains.k_u", [-1.0, 1.0, "log"], "log scale needs bounds > 0"),
    ("gains.k_u", [-1.0, 1.0, "linear"], "not a valid value"),
    ("gains.k_u", [0.1, 1.0, "cubic"], "unknown scale"),
    ("gains.k_u", [0.1], "expected [lower, upper"),
])
def test_bad_search_entry_is_one_line_error_naming_the_key(key, spec, needle):
    d = tiny(search={key: spec})
    with pytest.raises(ConfigError) as e:
        tn.parse_tune(d)
    msg = str(e.value)
    assert msg.startswith(f"search.{key}: "), msg
    assert needle in msg and "\n" not in msg


@pytest.mark.parametrize("key", ["setup", "controller", "precision"])
def test_structural_keys_refused_by_name(key):
    # string-valued structural keys fail on their name, before their bounds are looked at
    with pytest.raises(ConfigError, match=rf"^search\.{key}: not a per-run value"):
        tn.parse_tune(tiny(search={key: [0.1, 1.0, "linear"]}))


def test_other_bad_entries():
    for d, start in [
        (tiny(objective="quantile:2"), "objective:"),
        (tiny(objective="median"), "objective:"),
        (tiny(budget=0), "budget:"),
        (tiny(budget={"steps": 3}), "budget:"),
        (tiny(extra=1), "extra:"),
        (tiny(cells={"gains": {"k_u": [0.1, 0.2]}}), "cells.gains.k_u:"),  # also searched
        (tiny(cells={"humans": [20, 20]}), "cells.humans:"),
        (tiny(cells={"robots": [3]}), "cells.robots:"),  # also in [base]
        (tiny(base={**TINY["base"], "humans": 0}), "[base] humans:"),
    ]:
        with pytest.raises(ConfigError) as e:
            tn.parse_tune(d)
        assert str(e.value).startswith(start) and "\n" not in str(e.value), str(e.value)


def test_cli_error_is_one_line(tmp_path, capsys):
    from taichi_evac.cli import main

    cfg = write_toml(tmp_path / "bad.toml", tiny(search={"humans": [10, 100, "linear"]}))
    assert main(["tune", str(cfg), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("taichi-evac tune: error: search.humans: ") and "\n" not in err


def test_parsing_resolves_schema():
    c = tn.parse_tune(tiny(budget={"candidates": 10}, objective="quantile:0.1",
                           search={"friction": [0.0, 1.0], "herd.delta": [0.01, 0.1, "log"]}))
    assert c.generations == 3  # ceil(10 / 4)
    assert c.keys == ("human.friction", "herd.delta")  # the flat alias -> its table key
    assert [p.scale for p in c.params] == ["linear", "log"]
    assert c.statistic(np.array([0.0, 1.0])) == pytest.approx(0.1)
    assert [cell.label for cell in c.cells] == ["setup=none", "setup=static"]
    assert tn.parse_tune(tiny(budget=5)).config_hash == tn.parse_tune(tiny()).config_hash
    assert tn.parse_tune(tiny(seeds=3)).config_hash != tn.parse_tune(tiny()).config_hash
    # default population: cmaes's
    assert tn.parse_tune({k: v for k, v in TINY.items() if k != "population"}).population == 4 + 2
    p = c.params[1]
    for v in (0.01, 0.03, 0.1):
        assert p.from_unit(p.to_unit(v)) == pytest.approx(v)
    for key in ("configs/tune-paper.toml", "configs/tune-herd.toml"):
        cfg = tn.load_tune(ROOT / key)
        assert cfg.generations == 20 and cfg.population == 16 and cfg.holdout_seeds == 32


# -- the search ---------------------------------------------------------------------------------
def test_synthetic_objective_finds_the_optimum(tmp_path):
    """The optimiser, the log mapping and the bookkeeping, on an objective with a known optimum
    (k_u = 10^-0.5, k_eta = 0.02); no simulation."""
    def evaluate(scenarios, seed, run_indices):
        ku = np.array([s.gains.k_u for s in scenarios])
        ke = np.array([s.gains.k_eta for s in scenarios])
        r = np.exp(-((np.log10(ku) + 0.5) ** 2 + (np.log10(ke / 0.02)) ** 2))
        z = np.zeros(len(scenarios))
        return {"evacuation_rate": r, "peak_speed": z, "kinetic_energy": z, "l2_final": z,
                "nonfinite": z.astype(bool)}

    d = tiny(budget=25, population=6, cells={},
             search={"gains.k_u": [0.001, 10.0, "log"], "gains.k_eta": [0.001, 1.0, "log"]})
    out = tn.run_tune(d, tmp_path / "s", progress=False, evaluate=evaluate)
    best = out.best["values"]
    assert math.log10(best["gains.k_u"]) == pytest.approx(-0.5, abs=0.1)
    assert math.log10(best["gains.k_eta"] / 0.02) == pytest.approx(0.0, abs=0.1)
    o = out.holdout["overall"]
    assert o["best"][0] > 0.95 > o["default"][0]
    gens = pd.read_parquet(tmp_path / "s" / "generations.parquet")
    assert list(gens["generation"]) == list(range(25))
    assert (np.diff(gens["best_so_far"]) >= 0).all()


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    """An uninterrupted tiny search with the simulator (report included)."""
    root = tmp_path_factory.mktemp("tune")
    cfg = write_toml(root / "tiny.toml", tiny(budget=3))
    t0 = time.perf_counter()
    out = tn.run_tune(cfg, root / "ref", progress=False, render=render_tune_report)
    out.elapsed = time.perf_counter() - t0
    return root, cfg, out


def test_search_improves_on_the_default(searched):
    root, cfg, out = searched
    assert out.generations_done == 3 and out.generations_computed == 3
    trials = pd.read_parquet(out.out_dir / "trials.parquet")
    assert len(trials) == 3 * 4 * 2 * 2  # generations × candidates × cells × seeds
    for col in ("generation", "candidate", "cell", "setup", "evac_radius", "gains.k_u", "seed",
                "evacuation_rate", "peak_speed", "kinetic_energy", "objective"):
        assert col in trials.columns
    # the objective is the mean over seeds, then cells, of each candidate's rates
    g = trials.groupby(["generation", "candidate"])
    np.testing.assert_allclose(g["evacuation_rate"].mean(), g["objective"].first())
    assert out.best["objective"] == pytest.approx(trials["objective"].max())
    # a wider evacuation radius than the default 0.15 can only help: the search must beat it
    assert out.best["values"]["evac_radius"] > 0.15
    assert out.best["objective"] > out.holdout["overall"]["objective_default_training"]
    for row in out.holdout["cells"]:
        assert row["best"][0] > row["default"][0], row
        assert row["worse_seeds"] == 0
    hold = pd.read_parquet(out.out_dir / "holdout.parquet")
    held = hold[hold["arm"] != "default-training"]
    assert set(held["run_index"]) == {10_000, 10_001, 10_002}
    assert not set(held["run_index"]) & set(trials["run_index"])
    html = (out.out_dir / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 3
    assert "Held-out result" in html and "training seeds" in html
    assert "src=\"http" not in html and "<link rel=\"stylesheet\"" not in html
    text = tn.format_outcome(out)
    assert "held out (3 seeds" in text and str(out.report_path) in text


def test_best_toml_is_a_scenario_file(searched, capsys):
    from taichi_evac.cli import main
    from taichi_evac.study.grid import parse_sweep

    root, cfg, out = searched
    d = load_toml(out.best_toml)
    c = tn.load_tune(cfg)
    # exactly the base plus the best values
    expect = copy.deepcopy(c.base)
    expect["evac_radius"] = out.best["values"]["evac_radius"]
    expect["gains"] = {"k_u": out.best["values"]["gains.k_u"]}
    assert d == expect
    s = scenario_from_dict(d)
    assert s.evac_radius == out.best["values"]["evac_radius"]
    assert s.gains.k_u == out.best["values"]["gains.k_u"]
    parse_sweep({"name": "b", "seeds": 1, "base": d})  # a sweep's [base] takes the same keys
    rc = main(["run", "--config", str(out.best_toml), "--T", "1", "--humans", "10", "--robots", "2"])
    assert rc == 0
    assert "evacuation rate" in capsys.readouterr().out


def test_directory_of_another_config_is_refused(searched, tmp_path):
    root, cfg, out = searched
    with pytest.raises(ConfigError, match="another config"):
        tn.run_tune(tiny(seeds=3), out.out_dir, progress=False)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "config.json").write_text("{}")
    with pytest.raises(ConfigError, match="not a tune directory"):
        tn.run_tune(tiny(), tmp_path / "x", progress=False)
    # the same config again: nothing to compute
    again = tn.run_tune(cfg, out.out_dir, progress=False)
    assert again.generations_computed == 0 and again.best == out.best


def _same_trace(a: Path, b: Path) -> None:
    pd.testing.assert_frame_equal(pd.read_parquet(a / "trials.parquet"),
                                  pd.read_parquet(b / "trials.parquet"))
    ga, gb = (pd.read_parquet(p / "generations.parquet").drop(columns="seconds") for p in (a, b))
    pd.testing.assert_frame_equal(ga, gb)
    sa, sb = (pickle.loads((p / "state.pkl").read_bytes()) for p in (a, b))
    assert sa["best"] == sb["best"] and sa["generation"] == sb["generation"]
    np.testing.assert_array_equal(pickle.loads(sa["cma"]).mean, pickle.loads(sb["cma"]).mean)
    pd.testing.assert_frame_equal(pd.read_parquet(a / "holdout.parquet"),
                                  pd.read_parquet(b / "holdout.parquet"))


def test_sigkill_then_resume_gives_the_same_trace(searched, tmp_path):
    root, cfg, out = searched
    d = tmp_path / "killed"
    env = {**os.environ, tn._SLEEP_ENV: "1.5"}  # each generation waits before it is saved
    proc = subprocess.Popen([sys.executable, "-m", "taichi_evac.cli", "tune", str(cfg), "--out",
                             str(d), "--no-progress", "--no-report"], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    state = d / "state.pkl"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if state.is_file() and pickle.loads(state.read_bytes())["generation"] >= 1:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)  # in generation 2, simulating or about to save it
    finally:
        proc.kill()
        proc.wait()
    done = pickle.loads(state.read_bytes())["generation"]
    assert 1 <= done < 3
    assert not (d / "best.toml").exists()
    resumed = tn.run_tune(cfg, d, progress=False)
    assert resumed.generations_computed == 3 - done
    _same_trace(out.out_dir, d)


def test_resume_after_a_save_cut_between_trace_and_state(searched, tmp_path):
    """Killed after trials.parquet was replaced but before state.pkl: the extra rows are dropped.
    Also: a larger budget continues a finished search (the budget is not part of its identity)."""
    root, cfg, out = searched
    d = tmp_path / "cut"
    one = write_toml(tmp_path / "one.toml", tiny(budget=1))
    tn.run_tune(one, d, progress=False)
    old_state = (d / "state.pkl").read_bytes()
    assert pickle.loads(old_state)["generation"] == 1
    tn.run_tune(write_toml(tmp_path / "two.toml", tiny(budget=2)), d, progress=False)
    assert pd.read_parquet(d / "trials.parquet")["generation"].max() == 1
    (d / "state.pkl").write_bytes(old_state)  # as if killed between the two writes
    final = tn.run_tune(cfg, d, progress=False)
    assert final.generations_computed == 2
    _same_trace(out.out_dir, d)


def test_report_command_renders_a_search(searched, capsys):
    """`taichi-evac report DIR` on a search's directory writes the search's report again."""
    from taichi_evac.cli import main

    root, cfg, out = searched
    report = out.out_dir / "report.html"
    report.unlink()
    assert main(["report", str(out.out_dir)]) == 0
    html = report.read_text(encoding="utf-8")
    assert "tune report" in html and "Held-out result" in html
