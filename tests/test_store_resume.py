"""The store never loses a finished run: atomic parts, resume, refusal of another sweep's directory,
and a real sweep killed with SIGKILL and started again."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from taichi_evac.config import ConfigError
from taichi_evac.study.grid import parse_sweep
from taichi_evac.study.results import ChunkResult, curve_steps
from taichi_evac.study.runner import plan_chunks, run_sweep
from taichi_evac.study.store import TIMING_COLUMNS, Store, StoreError

ROOT = Path(__file__).resolve().parents[1]


def tiny(seeds=3, humans=20, **over):
    d = {"name": "tiny", "seeds": seeds, "base": {"humans": humans, "robots": 2, "T": 1.0},
         "axes": {"setup": ["none", "static"]}}
    d.update(over)
    return d


def fake_result(task, value=0.5) -> ChunkResult:
    """What a worker would send back, without simulating (for the store's own tests)."""
    B, K = task.runs, task.scenario.steps
    steps = curve_steps(K)
    k = np.asarray(task.seed_indices, float)
    l2 = 1.0 + 0.01 * k[:, None] + 0.0 * steps[None, :]
    return ChunkResult(
        task=task, evacuation_rate=value + 0.01 * k, l2_initial=l2[:, 0], l2_final=l2[:, -1],
        curve_steps=steps, curve_times=steps * task.scenario.dt, l2_curve=l2,
        safeguard_events=np.zeros(B, int), eta_max_raw=np.zeros(B), nonfinite=np.zeros(B, bool),
        seconds=0.1 * B, runtime={"arch": "cpu", "precision": "f64", "threads": 1}, host="h",
        pid=1, started_at=time.time(), finished_at=time.time(), snapshot=None)


def test_parts_resume_and_consolidation_with_fake_results(tmp_path):
    sweep = parse_sweep(tiny(seeds=4))
    cells = {c.cell_id: c for c in sweep.cells}
    with Store.open(tmp_path, sweep) as store:
        tasks = plan_chunks(sweep, set(), 2, 1)
        assert len(tasks) == 4
        for t in tasks[:3]:
            store.write_chunk(fake_result(t), cells[t.cell_id], "s1")
        done = store.done()
        assert len(done) == 6
        # resume plans exactly the missing runs
        rest = plan_chunks(sweep, done, 2, 1)
        assert [(t.cell_id, t.seed_indices) for t in rest] == [(tasks[3].cell_id, tasks[3].seed_indices)]
        # a chunk written twice (e.g. an overlapping plan) is kept once
        store.write_chunk(fake_result(rest[0]), cells[rest[0].cell_id], "s2")
        dup = plan_chunks(sweep, set(), 1, 1)[0]
        store.write_chunk(fake_result(dup, value=0.9), cells[dup.cell_id], "s2")
        runs, curves = store.consolidate()
    assert len(runs) == 8 and not runs.duplicated(["cell_id", "seed_index"]).any()
    assert list(zip(runs["cell_id"], runs["seed_index"])) == [(c, k) for c in ("c000", "c001") for k in range(4)]
    assert len(curves) == 8 * len(curve_steps(10))
    assert not curves.duplicated(["cell_id", "seed_index", "step"]).any()
    # every scenario value of the cell is a column
    for col in ("humans", "robots", "setup", "controller", "friction", "velocity", "T", "gains.k_eta",
                "obstacle.side", "safe_locations"):
        assert col in runs.columns, col
    assert set(runs["setup"]) == {"none", "static"} and set(runs["humans"]) == {20}
    on_disk = pd.read_parquet(tmp_path / "runs.parquet")
    pd.testing.assert_frame_equal(on_disk, runs)
    # no temporary file is left behind
    assert not list(tmp_path.rglob(".*.tmp-*"))


def test_directory_of_another_sweep_is_refused(tmp_path):
    Store.open(tmp_path / "d", parse_sweep(tiny())).close()
    Store.open(tmp_path / "d", parse_sweep(tiny(name="renamed"))).close()  # same results: fine
    with pytest.raises(StoreError, match="different sweep"):
        Store.open(tmp_path / "d", parse_sweep(tiny(humans=30)))
    with pytest.raises(StoreError, match="holds 3 seeds of this sweep.*seeds >= 3"):
        Store.open(tmp_path / "d", parse_sweep(tiny(seeds=2)))
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "thesis.tex").write_text("x")
    with pytest.raises(StoreError, match="not empty"):
        Store.open(tmp_path / "junk", parse_sweep(tiny()))


def test_unwritable_directory_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError) as e:
        Store.open(tmp_path / "file" / "out", parse_sweep(tiny()))
    assert "cannot write" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(StoreError, match="not a directory"):
        Store.open(tmp_path / "file", parse_sweep(tiny()))


def test_one_sweep_at_a_time_per_directory(tmp_path):
    sweep = parse_sweep(tiny())
    with Store.open(tmp_path, sweep):
        with pytest.raises(StoreError, match="another sweep"):
            Store.open(tmp_path, sweep)
    Store.open(tmp_path, sweep).close()  # released


def test_store_error_is_a_config_error():
    assert issubclass(StoreError, ConfigError)


# -- a real sweep, killed and resumed ----------------------------------------------------------------
KILL_TOML = """
name = "killme"
seeds = 6
chunk = 1
[base]
humans = 20
robots = 2
T = 2.0
[axes]
setup = ["none", "static"]
"""


def _sweep_cmd(config: Path, out: Path, workers: int = 1) -> list:
    return [sys.executable, "-m", "taichi_evac.cli", "sweep", str(config), "--out", str(out),
            "--workers", str(workers), "--no-progress", "--no-report"]


def _group_alive(pgid: int) -> bool:
    """Whether a process of group ``pgid`` still runs (zombies awaiting their reaper do not count)."""
    if not Path("/proc/self/stat").exists():
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return False
        return True
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] not in "ZX":
            return True
    return False


def _results(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in (*TIMING_COLUMNS, "session") if c in df.columns])


def test_sigkill_mid_sweep_then_resume_matches_uninterrupted(tmp_path):
    config = tmp_path / "killme.toml"
    config.write_text(KILL_TOML)
    out = tmp_path / "interrupted"
    total = 12
    proc = subprocess.Popen(_sweep_cmd(config, out), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    parts = out / "parts"
    deadline = time.time() + 240
    try:
        while time.time() < deadline and proc.poll() is None:
            if parts.is_dir() and len(list(parts.glob("*.runs.parquet"))) >= 2:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be killed: " + proc.stderr.read().decode()
        os.kill(proc.pid, signal.SIGKILL)  # the parent only: its worker must notice and stop
        proc.wait(timeout=30)
        t_kill = time.time()
        while _group_alive(proc.pid) and time.time() - t_kill < 20:
            time.sleep(0.2)
        assert not _group_alive(proc.pid), "a worker outlived its killed parent"
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    kept = {p.name: p.stat().st_mtime_ns for p in parts.glob("*.runs.parquet")}
    assert 2 <= len(kept) < total, f"{len(kept)} chunks finished before the kill"
    assert not (out / "runs.parquet").exists()

    # the same command again: computes only what is missing
    r = subprocess.run(_sweep_cmd(config, out), cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{total}/{total} runs" in r.stdout and f"{total - len(kept)} computed now" in r.stdout, r.stdout
    for name, mtime in kept.items():  # nothing finished was rewritten
        assert (parts / name).stat().st_mtime_ns == mtime, name
    sessions = Store.read(out).sessions()
    assert [s["runs_before"] for s in sessions] == [0, len(kept)]
    assert sessions[-1]["runs_computed"] == total - len(kept) and sessions[-1]["status"] == "finished"
    assert sessions[0]["status"] == "running"  # the killed session could not close its record

    # an uninterrupted sweep (in this process) gives the same table
    ref = tmp_path / "uninterrupted"
    outcome = run_sweep(config, ref, workers=0, progress=False)
    assert outcome.runs_computed == total and outcome.complete
    a = pd.read_parquet(out / "runs.parquet")
    b = pd.read_parquet(ref / "runs.parquet")
    assert len(a) == total and not a.duplicated(["cell_id", "seed_index"]).any()
    pd.testing.assert_frame_equal(_results(a), _results(b))
    ca, cb = pd.read_parquet(out / "curves.parquet"), pd.read_parquet(ref / "curves.parquet")
    assert len(ca) == total * 3  # steps 0, 10, 20
    pd.testing.assert_frame_equal(ca, cb)
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["c000.npz", "c001.npz"]

    # running a finished sweep again recomputes nothing
    r = subprocess.run(_sweep_cmd(config, out), cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "0 computed now" in r.stdout, r.stdout + r.stderr
    # and a different config is refused with one line, exit 2
    other = tmp_path / "other.toml"
    other.write_text(KILL_TOML.replace("humans = 20", "humans = 21"))
    r = subprocess.run(_sweep_cmd(other, out), cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "different sweep" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def _workers_of(pid: int) -> list:
    """Spawned worker processes (multiprocessing's spawn_main) whose parent is ``pid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (d / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and b"spawn_main" in cmd:
            out.append(int(d.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_a_killed_worker_is_replaced_and_its_chunk_rerun(tmp_path):
    config = tmp_path / "killme.toml"
    config.write_text(KILL_TOML)
    out = tmp_path / "out"
    proc = subprocess.Popen(_sweep_cmd(config, out), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True, text=True)
    try:
        deadline = time.time() + 240
        killed = None
        while time.time() < deadline and proc.poll() is None and killed is None:
            if (out / "parts").is_dir() and list((out / "parts").glob("*.runs.parquet")):
                workers = _workers_of(proc.pid)
                if workers:
                    os.kill(workers[0], signal.SIGKILL)
                    killed = workers[0]
            time.sleep(0.02)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    assert killed is not None, "the sweep ended before a worker could be killed"
    assert proc.returncode == 0, stderr
    assert "12/12 runs" in stdout
    runs = pd.read_parquet(out / "runs.parquet")
    assert len(runs) == 12 and not runs.duplicated(["cell_id", "seed_index"]).any()
    assert killed in set(runs["worker_pid"]) and len(set(runs["worker_pid"])) >= 2  # replaced


def test_violations_column_per_run_kept_through_resume(tmp_path):
    sweep = parse_sweep(tiny(seeds=4))
    cells = {c.cell_id: c for c in sweep.cells}
    tasks = plan_chunks(sweep, set(), 2, 1)

    def with_violations(task, counts):
        r = fake_result(task)
        r.violations = np.asarray(counts, dtype=np.int64)
        return r

    with Store.open(tmp_path, sweep) as store:
        store.write_chunk(with_violations(tasks[0], [0, 3]), cells[tasks[0].cell_id], "s1")
        store.write_chunk(fake_result(tasks[1]), cells[tasks[1].cell_id], "s1")  # not recorded
    # a second session resumes: the first session's parts keep their counts
    with Store.open(tmp_path, sweep) as store:
        rest = plan_chunks(sweep, store.done(), 2, 1)
        assert len(rest) == 2
        for t in rest:
            store.write_chunk(with_violations(t, [0] * t.runs), cells[t.cell_id], "s2")
        runs, _ = store.consolidate()
    assert "violations" in runs.columns and str(runs["violations"].dtype) == "Int64"
    by = {(c, k): v for c, k, v in zip(runs["cell_id"], runs["seed_index"], runs["violations"])}
    first = [(tasks[0].cell_id, k) for k in tasks[0].seed_indices]
    assert [by[x] for x in first] == [0, 3]
    assert all(pd.isna(by[(tasks[1].cell_id, k)]) for k in tasks[1].seed_indices)
    assert int(runs["violations"].sum()) == 3 and int(runs["violations"].isna().sum()) == 2
    on_disk = pd.read_parquet(tmp_path / "runs.parquet")
    pd.testing.assert_series_equal(on_disk["violations"], runs["violations"])


def test_real_runs_record_zero_violations(tmp_path):
    outcome = run_sweep(tiny(seeds=2), tmp_path, workers=0, progress=False)
    runs = pd.read_parquet(tmp_path / "runs.parquet")
    assert runs["violations"].tolist() == [0, 0, 0, 0] and outcome.violations == 0
    assert Store.read(tmp_path).sessions()[-1]["violations"] == 0


def test_more_seeds_extend_a_stored_sweep_with_the_same_numbers(tmp_path):
    """Its stored runs are the first seeds of the larger sweep: only the new ones are computed, and
    the tables equal a sweep run at the larger count from the start."""
    toml = KILL_TOML.replace("T = 2.0", "T = 1.0")
    (tmp_path / "two.toml").write_text(toml.replace("seeds = 6", "seeds = 2"))
    (tmp_path / "three.toml").write_text(toml.replace("seeds = 6", "seeds = 3"))
    first = run_sweep(tmp_path / "two.toml", tmp_path / "grown", workers=0, progress=False)
    assert first.runs_computed == 4
    grown = run_sweep(tmp_path / "three.toml", tmp_path / "grown", workers=0, progress=False)
    assert (grown.runs_before, grown.runs_computed) == (4, 2)
    assert "seeds = 3" in (tmp_path / "grown" / "config.toml").read_text()
    run_sweep(tmp_path / "three.toml", tmp_path / "fresh", workers=0, progress=False)
    a = pd.read_parquet(tmp_path / "grown" / "runs.parquet").drop(columns=[*TIMING_COLUMNS, "session"])
    b = pd.read_parquet(tmp_path / "fresh" / "runs.parquet").drop(columns=[*TIMING_COLUMNS, "session"])
    pd.testing.assert_frame_equal(a, b)
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "grown" / "curves.parquet"),
                                  pd.read_parquet(tmp_path / "fresh" / "curves.parquet"))
    assert Store.read(tmp_path / "grown").config["seeds"] == 3
