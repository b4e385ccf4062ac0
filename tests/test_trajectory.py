"""Trajectories in JuPedSim's SQLite format, read back with PedPy, and the CLI options."""
import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import trajectory_probe

from taichi_evac import Scenario, Simulator
from taichi_evac.geometry import square_shape
from taichi_evac.io import (DATABASE_VERSION, SqliteTrajectoryWriter, domain_wkt,
                            read_metadata, read_obstacles, read_table, run_with_writers)

pedpy = pytest.importorskip("pedpy")
shapely = pytest.importorskip("shapely")

SCENARIO = Scenario(humans=30, robots=3, T=2.0, setup="dynamic")
EVERY = 5
RUNS, RUN, SEED = 2, 1, 3  # write run 1 of a batch of 2


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    path = tmp_path_factory.mktemp("traj") / "run.sqlite"
    sim = Simulator(SCENARIO, runs=RUNS, seed=SEED)
    probe = trajectory_probe(EVERY)
    writer = SqliteTrajectoryWriter(output_file=path, run=RUN, every_nth_frame=EVERY)
    res = run_with_writers(sim, [writer, probe])
    return path, probe.frames, res


def test_pedpy_reads_frames_ids_and_positions(written):
    path, frames, _ = written
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    n_frames = SCENARIO.steps // EVERY + 1
    assert len(frames) == n_frames
    df = traj.data.sort_values(["frame", "id"])
    assert sorted(df.frame.unique()) == list(range(n_frames)), "one frame per K-th iteration"
    for f, snap in enumerate(frames):
        rows = df[df.frame == f]
        assert rows.id.tolist() == list(range(SCENARIO.humans)), f"ids of frame {f}"
        xy = rows[["x", "y"]].to_numpy()
        np.testing.assert_array_equal(xy, snap["human_pos"][RUN], err_msg=f"frame {f}")
        assert snap["iteration"] == f * EVERY
    # the written run is run RUN, not run 0: its positions differ from run 0's
    assert not np.allclose(frames[-1]["human_pos"][0], frames[-1]["human_pos"][RUN])


def test_orientation_is_the_unit_velocity(written):
    path, frames, _ = written
    with sqlite3.connect(path) as con:
        ori = np.array(con.execute("SELECT ori_x, ori_y FROM trajectory_data WHERE frame = ? "
                                   "ORDER BY id", (len(frames) - 1,)).fetchall())
    v = frames[-1]["human_vel"][RUN]
    speed = np.linalg.norm(v, axis=-1)
    assert (speed > 0).all()
    np.testing.assert_allclose(ori, v / speed[:, None], rtol=1e-12, atol=1e-15)


def test_robots_and_moving_obstacles_tables(written):
    path, frames, _ = written
    robots = read_table(path, "robot_data").sort_values(["frame", "id"])
    obst = read_table(path, "obstacle_data").sort_values(["frame", "id"])
    L = SCENARIO.n_obstacles
    for f, snap in enumerate(frames):
        r = robots[robots.frame == f]
        assert r.id.tolist() == list(range(SCENARIO.robots))
        np.testing.assert_array_equal(r[["pos_x", "pos_y"]].to_numpy(), snap["robot_pos"][RUN])
        np.testing.assert_array_equal(r.theta.to_numpy(), snap["robot_theta"][RUN])
        o = obst[obst.frame == f]
        assert o.id.tolist() == list(range(L))
        np.testing.assert_array_equal(o[["center_x", "center_y"]].to_numpy(),
                                      snap["obs_center"][RUN, :L])
        polys = read_obstacles(path, f)
        assert len(polys) == L
        for c, p in zip(snap["obs_center"][RUN, :L], polys):
            np.testing.assert_allclose(p, c + square_shape(SCENARIO.obstacle.side), atol=1e-15)
    shapes = read_table(path, "obstacle_shape").sort_values("id")
    assert shapes.id.tolist() == list(range(L))
    for wkt in shapes.wkt:  # each square about its centre
        sq = shapely.from_wkt(wkt)
        h = SCENARIO.obstacle.side / 2
        assert sq.equals(shapely.box(-h, -h, h, h)) and sq.exterior.is_ccw
    assert int(read_metadata(path)["n_obstacles"]) == L
    c = obst[obst.id == 0][["center_x", "center_y"]].to_numpy()
    assert np.abs(c[-1] - c[0]).max() > 1e-3, "dynamic obstacles move between frames"


def test_geometry_per_frame_and_pedpy_walkable_area(written):
    path, frames, _ = written
    with sqlite3.connect(path) as con:
        fd = con.execute("SELECT frame, geometry_hash FROM frame_data ORDER BY frame").fetchall()
        geo = dict(con.execute("SELECT hash, wkt FROM geometry").fetchall())
    assert [f for f, _ in fd] == list(range(len(frames)))
    side = SCENARIO.obstacle.side
    for f, h in fd:
        poly = shapely.from_wkt(geo[h])
        assert poly.is_valid and len(poly.interiors) == SCENARIO.n_obstacles
        assert math.isclose(poly.area, 1 - SCENARIO.n_obstacles * side ** 2, rel_tol=1e-12)
        # each hole is the square at the simulator's obstacle centre of that frame
        for c in frames[f]["obs_center"][RUN, :SCENARIO.n_obstacles]:
            assert not poly.contains(shapely.Point(*c))
    assert len(geo) == len(frames), "moving obstacles: one geometry per frame"
    walk = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    assert walk.polygon.bounds == (0.0, 0.0, 1.0, 1.0)


def test_metadata_frame_rate_and_units(written):
    path, _, _ = written
    meta = read_metadata(path)
    assert int(meta["version"]) == DATABASE_VERSION == 2
    assert float(meta["fps"]) == pytest.approx(1 / (SCENARIO.dt * EVERY))
    assert float(meta["dt"]) == SCENARIO.dt and int(meta["every_nth_frame"]) == EVERY
    assert int(meta["run_index"]) == RUN and int(meta["seed"]) == SEED
    assert json.loads(meta["scenario"])["humans"] == SCENARIO.humans
    assert "length_unit" in meta and "time_unit" in meta
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    assert traj.frame_rate == pytest.approx(1 / (SCENARIO.dt * EVERY))


def test_pedpy_density(written):
    path, frames, _ = written
    traj = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=path)
    walk = pedpy.load_walkable_area_from_jupedsim_sqlite(trajectory_file=path)
    # classic density in a box: N_in / area, with N_in counted from the simulator's own state
    box = (0.5, 0.25, 1.0, 0.75)
    area = pedpy.MeasurementArea([(0.5, 0.25), (1.0, 0.25), (1.0, 0.75), (0.5, 0.75)])
    dens = pedpy.compute_classic_density(traj_data=traj, measurement_area=area)
    for f, snap in enumerate(frames):
        p = snap["human_pos"][RUN]
        n_in = ((p[:, 0] > box[0]) & (p[:, 0] < box[2]) & (p[:, 1] > box[1]) & (p[:, 1] < box[3])).sum()
        assert dens.density.iloc[f] * 0.25 == pytest.approx(n_in), f"frame {f}"
    # a density profile: per frame, its integral over Ω is the number of humans
    grid = 0.1
    profiles = pedpy.compute_density_profile(data=traj.data, walkable_area=walk, grid_size=grid,
                                             density_method=pedpy.DensityMethod.CLASSIC)
    assert len(profiles) == len(frames)
    for prof in profiles:
        assert prof.sum() * grid ** 2 == pytest.approx(SCENARIO.humans)


def test_writing_does_not_change_the_run(written):
    _, _, res = written
    plain = Simulator(SCENARIO, runs=RUNS, seed=SEED).run()
    np.testing.assert_array_equal(res.evacuation_rate, plain.evacuation_rate)
    np.testing.assert_array_equal(res.l2_error, plain.l2_error)


def test_domain_wkt_holes_and_fallback():
    side = 0.05
    c = np.array([[0.3, 0.3], [0.6, 0.7]])
    poly = shapely.from_wkt(domain_wkt(c, side))
    assert poly.is_valid and len(poly.interiors) == 2
    assert poly.area == pytest.approx(1 - 2 * side ** 2, rel=1e-12)
    assert shapely.from_wkt(domain_wkt(np.zeros((0, 2)), side)).area == pytest.approx(1.0)
    # the squares given as shapes: the same WKT, character for character
    assert domain_wkt(c, [square_shape(side)] * 2) == domain_wkt(c, side)
    # squares that touch the wall or each other still give a valid polygon (through shapely)
    odd = shapely.from_wkt(domain_wkt(np.array([[0.01, 0.5], [0.5, 0.5], [0.53, 0.5]]), side))
    assert odd.is_valid
    assert odd.area == pytest.approx(1 - side * (side / 2 + 0.01) - side * (side + 0.03), rel=1e-9)


def test_writer_rejects_bad_values(tmp_path):
    with pytest.raises(ValueError, match="every_nth_frame"):
        SqliteTrajectoryWriter(output_file=tmp_path / "a.sqlite", every_nth_frame=0)
    sim = Simulator(Scenario(humans=5, robots=1, T=0.2, setup="none"), runs=1)
    w = SqliteTrajectoryWriter(output_file=tmp_path / "a.sqlite", run=1)
    with pytest.raises(ValueError, match="out of range"):
        run_with_writers(sim, [w])
    assert not list(tmp_path.iterdir()), "a failed run leaves no file"


# -- CLI ------------------------------------------------------------------------------------------
SMALL = ["run", "--humans", "30", "--robots", "3", "--setup", "dynamic", "--T", "2"]


def _exe():
    exe = Path(sys.executable).with_name("taichi-evac")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "taichi_evac.cli"]


def test_cli_writes_trajectory_and_gif(tmp_path):
    from PIL import Image

    traj, gif = tmp_path / "x.sqlite", tmp_path / "x.gif"
    cmd = _exe() + SMALL + ["--runs", "2", "--trajectory-run", "1", "--trajectory", str(traj),
                            "--every", "5", "--animate", str(gif), "--threads", "1", "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)  # stdout still holds exactly one JSON object
    assert len(out["evacuation_rate"]) == 2
    t = pedpy.load_trajectory_from_jupedsim_sqlite(trajectory_file=traj)
    assert t.data.frame.nunique() == 5 and t.frame_rate == pytest.approx(2.0)
    with Image.open(gif) as im:
        assert im.n_frames == 5


@pytest.mark.parametrize("extra, says", [
    (["--trajectory", "x.csv"], "--trajectory: expected a .sqlite"),
    (["--animate", "x.avi"], "--animate: expected a .gif or .mp4"),
    (["--trajectory", "x.sqlite", "--trajectory-run", "2"], "out of range"),
    (["--trajectory", "x.sqlite", "--every", "0"], "--every: must be a positive integer"),
    (["--animate", "x.gif", "--fps", "0"], "--fps: must be a positive number"),
    (["--trajectory", "no/such/dir/x.sqlite"], "does not exist"),
    (["--every", "5"], "has no effect without"),
])
def test_cli_bad_values_exit_2_with_one_line(extra, says, tmp_path, monkeypatch, capsys):
    from taichi_evac import cli, simulation

    def no_kernels(*a, **k):
        raise AssertionError("a kernel ran before the options were checked")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(simulation, "Simulator", no_kernels)
    rc = cli.main(SMALL + ["--runs", "2"] + extra)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and says in err, err
    assert not any(tmp_path.iterdir())


def test_cli_mp4_without_ffmpeg(tmp_path, monkeypatch, capsys):
    import matplotlib

    from taichi_evac import cli

    monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path", "no-such-ffmpeg-binary")
    rc = cli.main(SMALL + ["--animate", str(tmp_path / "x.mp4")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "ffmpeg" in err, err


def test_cli_without_outputs_runs_as_before(capsys):
    from taichi_evac import cli

    assert cli.main(SMALL + ["--T", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenario"]["T"] == 0.5
