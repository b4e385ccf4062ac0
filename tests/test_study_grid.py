"""Sweep files -> cells: exact expansion, strict validation, the config hash, chunk planning."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from taichi_evac.config import ConfigError
from taichi_evac.study.grid import load_sweep, parse_sweep
from taichi_evac.study.runner import auto_chunk, plan_chunks

ROOT = Path(__file__).resolve().parents[1]


def sweep_dict(**over):
    d = {"name": "t", "seeds": 3, "base": {"controller": "paper", "T": 2.0},
         "axes": {"humans": [50, 100], "robots": [4, 8, 12], "setup": ["none", "static"]}}
    d.update(over)
    return d


def test_expansion_counts_and_order():
    s = parse_sweep(sweep_dict())
    assert len(s.cells) == 2 * 3 * 2
    assert s.n_runs == 12 * 3
    # the cartesian product in the order the axes are written, last axis fastest
    expected = [(h, n, st) for h in (50, 100) for n in (4, 8, 12) for st in ("none", "static")]
    got = [(c.value("humans"), c.value("robots"), c.value("setup")) for c in s.cells]
    assert got == expected
    assert [c.cell_id for c in s.cells] == [f"c{i:03d}" for i in range(12)]
    assert [c.index for c in s.cells] == list(range(12))
    # every cell's scenario carries its values and the base
    c = s.cells[7]  # (100, 4, static)
    assert (c.scenario.humans, c.scenario.robots, c.scenario.setup) == (100, 4, "static")
    assert c.scenario.T == 2.0 and c.scenario.controller == "paper"
    assert c.label == "humans=100, robots=4, setup=static"
    runs = list(s.runs())
    assert len(runs) == 36 and runs[:4] == [(s.cells[0], 0), (s.cells[0], 1), (s.cells[0], 2), (s.cells[1], 0)]


def test_axis_order_follows_the_file():
    s = parse_sweep(sweep_dict(axes={"setup": ["none", "dynamic"], "humans": [20, 10]}))
    assert [(c.value("setup"), c.value("humans")) for c in s.cells] == [
        ("none", 20), ("none", 10), ("dynamic", 20), ("dynamic", 10)]
    assert s.axis_keys == ("setup", "humans")


def test_no_axes_is_one_cell_and_nested_axes_are_dotted():
    s = parse_sweep({"name": "one", "seeds": 2, "base": {"humans": 20}})
    assert len(s.cells) == 1 and s.cells[0].label == "base" and s.n_runs == 2
    s = parse_sweep({"name": "n", "seeds": 1, "axes": {"friction": [0, 0.5], "gains": {"k_eta": [0.1, 1]}}})
    assert s.axis_keys == ("friction", "gains.k_eta")
    assert [(c.scenario.friction, c.scenario.gains.k_eta) for c in s.cells] == [
        (0.0, 0.1), (0.0, 1.0), (0.5, 0.1), (0.5, 1.0)]
    assert isinstance(s.cells[0].value("friction"), float)


@pytest.mark.parametrize("d, key, words", [
    (sweep_dict(axes={"humans": [50], "robots": []}), "axes.robots", "empty"),
    (sweep_dict(axes={"humans": 50}), "axes.humans", "list"),
    (sweep_dict(axes={"hummans": [50]}), "hummans", "unknown key"),
    (sweep_dict(axes={"humans": [50, 0]}), "humans", "positive"),
    (sweep_dict(axes={"setup": ["none", "stairs"]}), "setup", "stairs"),
    (sweep_dict(base={}, axes={"controller": ["paper", "genius"]}), "axes.controller", "genius"),
    (sweep_dict(axes={"humans": [50, 50]}), "axes.humans", "twice"),
    (sweep_dict(axes={"gains": {"k_eta": [0.1], "k_zeta": [1]}}), "gains.k_zeta", "unknown key"),
    (sweep_dict(base={"robots": 4}, axes={"robots": [4, 8]}), "axes.robots", "[base]"),
    # the base spells human.friction flat: the axis is the same key
    (sweep_dict(base={"friction": 0.1}, axes={"human": {"friction": [0.0, 0.5]}}),
     "axes.human.friction", "[base]"),
    (sweep_dict(base={"humanz": 4}), "humanz", "unknown key"),
    (sweep_dict(base={"T": -1.0}), "T", "> 0"),
    (sweep_dict(frobnicate=1), "frobnicate", "unknown key"),
    (sweep_dict(seeds=0), "seeds", ">= 1"),
    (sweep_dict(seeds=2.5), "seeds", "integer"),
    (sweep_dict(name=""), "name", "name"),
    (sweep_dict(chunk=0), "chunk", ">= 1"),
    (sweep_dict(snapshots=[0, "x"]), "snapshots", "list"),
    ({"name": "t", "axes": {"humans": [1]}}, "seeds", "seeds"),
])
def test_rejected_with_one_line_naming_the_key(d, key, words):
    with pytest.raises(ConfigError) as e:
        parse_sweep(d)
    msg = str(e.value)
    assert "\n" not in msg
    assert key in msg and words in msg, msg


def test_combination_rejected_by_the_simulator_names_the_cell():
    with pytest.raises(ConfigError, match=r"axes.arch = 'cuda': velocity: 'linear'"):
        parse_sweep({"name": "t", "seeds": 1, "base": {"velocity": "linear"},
                     "axes": {"arch": ["cuda", "cpu"]}})


def test_config_hash_identifies_what_decides_results():
    h = parse_sweep(sweep_dict()).config_hash
    assert h == parse_sweep(sweep_dict()).config_hash
    # name, description and chunk size change no number
    assert h == parse_sweep(sweep_dict(name="other", description="x", chunk=2)).config_hash
    # a default written out explicitly resolves to the same scenarios
    base = {"controller": "paper", "T": 2.0, "grid": 30}
    assert h == parse_sweep(sweep_dict(base=base)).config_hash
    assert h != parse_sweep(sweep_dict(seeds=4)).config_hash
    assert h != parse_sweep(sweep_dict(seed=1)).config_hash
    assert h != parse_sweep(sweep_dict(axes={"humans": [50, 100], "robots": [4, 8],
                                             "setup": ["none", "static"]})).config_hash
    assert h != parse_sweep(sweep_dict(base={"controller": "paper", "T": 2.0, "friction": 0.1})).config_hash


def test_snapshot_times():
    s = parse_sweep(sweep_dict(base={"T": 80.0}))
    assert s.cells[0].snapshot_times == (0.0, 20.0, 40.0, 60.0, 80.0)
    s = parse_sweep(sweep_dict())  # T = 2
    assert s.cells[0].snapshot_times == (0.0, 0.5, 1.0, 1.5, 2.0)
    s = parse_sweep(sweep_dict(snapshots=[0, 1, 5]))
    assert s.cells[0].snapshot_times == (0.0, 1.0)  # beyond T dropped


def test_shipped_configs():
    quick = load_sweep(ROOT / "configs" / "quick.toml")
    assert len(quick.cells) == 64 and quick.n_runs == 512 and quick.source_text.startswith("#")
    paper = load_sweep(ROOT / "configs" / "paper.toml")
    assert len(paper.cells) == 105 and paper.seeds == 128 and paper.n_runs == 13_440
    assert sum(c.scenario.steps for c in paper.cells) * paper.seeds == 10_752_000
    assert {c.scenario.T for c in paper.cells} == {80.0}
    assert {c.value("setup") for c in paper.cells} == {"none", "static", "dynamic"}
    base = load_sweep(ROOT / "configs" / "baselines.toml")
    assert [(c.value("controller"), c.value("friction")) for c in base.cells] == [
        (ctrl, g) for ctrl in ("paper", "naive", "none") for g in (0.0, 0.5)]
    assert {(c.scenario.humans, c.scenario.robots, c.scenario.setup) for c in base.cells} == {(250, 16, "none")}


def test_chunk_planning_covers_each_missing_run_once():
    s = parse_sweep(sweep_dict(seeds=10))  # 12 cells × 10 seeds
    chunk = auto_chunk(s, workers=2)
    assert 1 <= chunk <= 10
    tasks = plan_chunks(s, set(), chunk, threads=1)
    pairs = [(t.cell_id, k) for t in tasks for k in t.seed_indices]
    assert sorted(pairs) == sorted((c.cell_id, k) for c, k in s.runs())
    assert all(t.runs <= chunk for t in tasks)
    # resume: done runs are skipped, and holes make contiguous chunks
    done = {("c000", k) for k in (0, 1, 2, 5)} | {(c.cell_id, k) for c in s.cells[1:] for k in range(10)}
    tasks = plan_chunks(s, done, 32, threads=1)
    assert sorted(t.seed_indices for t in tasks) == [(3, 4), (6, 7, 8, 9)]
    assert plan_chunks(s, {(c.cell_id, k) for c, k in s.runs()}, 4, 1) == []
    # an explicit chunk size wins; the automatic one is capped at 32 and keeps every worker busy
    assert auto_chunk(parse_sweep(sweep_dict(chunk=3)), workers=2) == 3
    import tomllib
    paper = tomllib.loads((ROOT / "configs" / "paper.toml").read_text())
    assert paper.pop("chunk") == 128  # the shipped study runs one batch per cell
    assert auto_chunk(parse_sweep(paper), workers=2) == 32
    assert auto_chunk(parse_sweep(sweep_dict(seeds=8, axes={"humans": [50]})), workers=2) == 1


def test_cli_bad_config_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nseeds = 2\n[axes]\nhumans = [50]\nrobots = []\n')
    r = subprocess.run([sys.executable, "-m", "taichi_evac.cli", "sweep", str(bad), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "axes.robots" in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()  # nothing written for a config that fails validation
    r = subprocess.run([sys.executable, "-m", "taichi_evac.cli", "sweep", str(tmp_path / "nope.toml"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and "no such file" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_combination_of_two_valid_axis_values_rejected_names_the_cell():
    with pytest.raises(ConfigError, match=r"cell \(velocity=linear, arch=cuda\): velocity"):
        parse_sweep({"name": "t", "seeds": 1,
                     "axes": {"velocity": ["kernel", "linear"], "arch": ["cpu", "cuda"]}})


def test_exclude_drops_matching_cells():
    from taichi_evac.study.grid import parse_sweep

    sw = parse_sweep({"name": "x", "seeds": 1, "axes": {"setup": ["none", "static"],
                                                          "contact": ["paper", "stable"]},
                      "exclude": [{"setup": "none", "contact": "stable"}]})
    assert [dict(c.values) for c in sw.cells] == [
        {"setup": "none", "contact": "paper"}, {"setup": "static", "contact": "paper"},
        {"setup": "static", "contact": "stable"}]
    for bad, msg in [([{"humans": 5}], "exclude.humans: not an axis"),
                     ({"setup": "none"}, "exclude: expected a list")]:
        with pytest.raises(ConfigError, match=msg):
            parse_sweep({"name": "x", "seeds": 1, "axes": {"setup": ["none", "static"]},
                         "exclude": bad})


#: the shipped sweeps (tune-*.toml and place-*.toml are the search's own format)
SWEEPS = sorted(p.name for p in (ROOT / "configs").glob("*.toml")
                if not p.name.startswith(("tune-", "place-")))


@pytest.mark.parametrize("name", SWEEPS)
def test_every_shipped_sweep_parses(name):
    """Each shipped sweep expands into valid cells (plans read, every cell's scenario checked),
    each cell once."""
    if name == "engines.toml":
        pytest.importorskip("jupedsim")
    sweep = load_sweep(ROOT / "configs" / name)
    assert sweep.cells and sweep.seeds >= 1
    assert len({c.cell_id for c in sweep.cells}) == len(sweep.cells)


def test_walking_targets_config():
    """configs/walking-targets.toml: 6 targets × naive / herd / relay × sfm / cfsm, 8 seeds held
    out from 1000; compliance 1 under "stand" except the two 0.76 cells of the room."""
    sweep = load_sweep(ROOT / "configs" / "walking-targets.toml")
    assert (len(sweep.cells), sweep.seeds, sweep.seed) == (36, 8, 1000)
    g = {(c.value("target"), c.scenario.guidance.compliance, c.scenario.guidance.unguided)
         for c in sweep.cells}
    assert g == {("room-n4", 1.0, "stand"), ("room-n16", 1.0, "stand"),
                 ("building-n8", 1.0, "stand"), ("building-n12", 1.0, "stand"),
                 ("room-n16-stand76", 0.76, "stand"), ("room-n16-follow76", 0.76, "follow")}
    assert {c.scenario.human.model for c in sweep.cells} == {"sfm", "cfsm"}
