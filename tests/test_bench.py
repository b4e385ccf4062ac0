"""`taichi-evac bench`: a tiny run (one size, one repeat) writes well-formed JSON records (their
fields, not their timings), and bad arguments exit 2 with one line on stderr."""
import json
import math

import pytest

from taichi_evac import bench
from taichi_evac.cli import main

TIMING_FIELDS = {"record": str, "kernel": str, "impl": str, "N": int, "n": int, "B": int,
                 "precision": str, "median_s": float, "iqr_s": float, "per_run_s": float}


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "bench.json"
    rc = main(["bench", "--humans", "24", "--runs", "2", "--repeats", "1", "--precision", "f64",
               "--json", str(path)])
    assert rc == 0
    return json.loads(path.read_text())


def test_machine_record(records):
    m = [r for r in records if r["record"] == "machine"]
    assert len(m) == 1 and records[0] == m[0], "the machine record comes first"
    m = m[0]
    for key in ("cpu", "cores", "threads", "arch", "python", "numpy", "scipy", "taichi",
                "taichi_evac"):
        assert m.get(key) not in (None, ""), f"machine record lacks {key}"
    assert isinstance(m["cores"], int) and m["cores"] >= 1


def test_timing_records(records):
    t = [r for r in records if r["record"] == "timing"]
    assert t, "no timing records"
    for r in t:
        for key, typ in TIMING_FIELDS.items():
            assert isinstance(r.get(key), typ), f"{r.get('kernel')}: field {key} is {r.get(key)!r}"
        assert r["impl"] in ("taichi", "numpy")
        assert (r["N"], r["n"], r["B"], r["precision"]) == (24, bench.ROBOTS, 2, "f64")
        assert math.isfinite(r["median_s"]) and r["median_s"] > 0 and r["iqr_s"] >= 0
        assert r["per_run_s"] == pytest.approx(r["median_s"] / r["B"])
        if r["impl"] == "taichi":
            assert "compile_s" in r
    kernels = {(r["kernel"], r["impl"]) for r in t}
    for k in bench.KERNELS:
        assert (k, "taichi") in kernels, f"no Taichi line for {k}"
    for k in set(bench.KERNELS) - {"conv_gradU_direct"}:
        assert (k, "numpy") in kernels, f"no NumPy line for {k}"
    step = next(r for r in t if r["kernel"] == "step" and r["impl"] == "taichi")
    assert step["compile_s"] is not None and step["compile_s"] >= 0
    pair = next(r for r in t if r["kernel"] == "pair_forces" and r["impl"] == "taichi")
    assert pair["pairs_per_s"] == pytest.approx(2 * 24 * 24 / pair["median_s"])


@pytest.mark.parametrize("argv, what", [
    (["bench", "--humans", "0"], "--humans"),
    (["bench", "--repeats", "0"], "--repeats"),
    (["bench", "--threads", "0"], "--threads"),
    (["bench", "--precision", "f16"], "invalid choice"),
    (["bench", "--json", "/nonexistent-dir/x.json", "--humans", "20", "--runs", "1"], "--json"),
])
def test_bad_arguments_exit_2_one_line(argv, what, capsys):
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own errors
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and what in err, err


def test_table_prints_speedups(capsys):
    recs = [dict(record="timing", kernel="step", impl="taichi", N=50, n=16, B=4, precision="f32",
                 median_s=1e-3, iqr_s=1e-4, per_run_s=2.5e-4, compile_s=1.5),
            dict(record="timing", kernel="step", impl="numpy", N=50, n=16, B=4, precision="f32",
                 median_s=2e-2, iqr_s=1e-3, per_run_s=5e-3)]
    bench.print_table(recs, "f32")
    out = capsys.readouterr().out
    assert "20.0x" in out and "step" in out


def test_arch_cuda_runs_or_says_why(tmp_path, capsys):
    """--arch cuda: a GPU run where there is a CUDA driver, else exit 2 with one line."""
    rc = main(["bench", "--arch", "cuda", "--humans", "20", "--runs", "1", "--repeats", "1",
               "--precision", "f32", "--kernels", "robot_controller", "--no-numpy",
               "--json", str(tmp_path / "b.json")])
    err = capsys.readouterr().err.strip().splitlines()
    if rc == 0:
        recs = json.loads((tmp_path / "b.json").read_text())
        assert all(r["arch"] == "cuda" for r in recs if r["record"] == "timing")
    else:
        assert rc == 2 and "cuda" in err[-1] and err[-1].startswith("taichi-evac bench: error:")
