"""Animations of one run: frame count, pixel size, writers, plot functions."""
import base64
import io

import numpy as np
import pytest

from taichi_evac import Scenario
from taichi_evac.io import animate as an

SCENARIO = Scenario(humans=30, robots=3, T=1.0, setup="static")
EVERY = 2


@pytest.fixture(scope="module")
def recorded():
    frames, scene, res = an.record_run(SCENARIO, seed=1, run_index=2, every_nth_frame=EVERY)
    return frames, scene, res


def test_recorded_frames(recorded):
    frames, scene, _ = recorded
    assert len(frames) == SCENARIO.steps // EVERY + 1
    assert [f.t for f in frames] == pytest.approx([k * EVERY * SCENARIO.dt for k in range(len(frames))])
    f = frames[-1]
    assert f.human_pos.shape == (30, 2) and f.robot_dir.shape == (3, 2)
    assert f.obstacle_centers.shape == (SCENARIO.n_obstacles, 2)
    h = SCENARIO.obstacle.side / 2
    assert len(f.obstacles) == SCENARIO.n_obstacles
    for c, p in zip(f.obstacle_centers, f.obstacles):  # the squares, counter-clockwise
        np.testing.assert_allclose(p, c + h * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]))
    np.testing.assert_allclose(np.linalg.norm(f.robot_dir, axis=-1), 1.0)
    assert len(f.nav_points) > 0 and f.rho.shape == (SCENARIO.grid, SCENARIO.grid)
    assert scene.fps == pytest.approx(1 / (SCENARIO.dt * EVERY))
    assert scene.rho_max == pytest.approx(max(fr.rho.max() for fr in frames))


def test_gif_has_every_frame_and_the_figure_size(recorded, tmp_path):
    from PIL import Image

    frames, scene, _ = recorded
    dpi, figsize = 50, (8.0, 3.6)
    path = an.save_animation(frames, scene, tmp_path / "run.gif", dpi=dpi, figsize=figsize, fps=4)
    with Image.open(path) as im:
        assert im.n_frames == len(frames)
        assert im.size == (round(figsize[0] * dpi), round(figsize[1] * dpi))
        assert im.info["duration"] == 250  # 1000 ms / 4 fps


def test_gif_bytes_and_html(recorded):
    from PIL import Image

    frames, scene, _ = recorded
    data = an.gif_bytes(frames[:2], scene, dpi=30)
    assert data[:6] in (b"GIF87a", b"GIF89a")
    with Image.open(io.BytesIO(data)) as im:
        assert im.n_frames == 2
    html = an.animation_html(frames[:2], scene, dpi=30)
    assert html.startswith('<img class="run-animation"')
    b64 = html.split("base64,", 1)[1].split('"', 1)[0]
    assert base64.b64decode(b64)[:3] == b"GIF"


def test_plot_functions_take_axes_and_return_them(recorded):
    from matplotlib.figure import Figure

    frames, scene, _ = recorded
    fig = Figure()
    ax1, ax2 = fig.subplots(1, 2)
    assert an.plot_crowd(frames[0], scene, axes=ax1) is ax1
    assert an.plot_density(frames[0], scene, axes=ax2) is ax2
    img = ax2.images[0].get_array()
    np.testing.assert_array_equal(img, frames[0].rho.T)  # first grid index is x
    assert len(ax1.collections) >= 4  # humans, their arrows, robots, their arrows, (F)
    for ax in (ax1, ax2):
        drawn = [p for p in ax.patches if p.get_gid() == "moving-obstacle"]
        assert len(drawn) == SCENARIO.n_obstacles
        np.testing.assert_allclose(drawn[0].get_xy()[:4], frames[0].obstacles[0])


def test_mp4_needs_ffmpeg(recorded, tmp_path, monkeypatch):
    import matplotlib

    monkeypatch.setitem(matplotlib.rcParams, "animation.ffmpeg_path", "no-such-ffmpeg-binary")
    with pytest.raises(ValueError, match="ffmpeg"):
        an.save_animation(recorded[0], recorded[1], tmp_path / "run.mp4")
    with pytest.raises(ValueError, match=".gif or .mp4"):
        an.check_animation_path(tmp_path / "run.avi")


@pytest.mark.skipif(not an.ffmpeg_available(), reason="ffmpeg not on PATH")
def test_mp4_with_ffmpeg(recorded, tmp_path):
    frames, scene, _ = recorded
    path = an.save_animation(frames, scene, tmp_path / "run.mp4", dpi=40)
    assert path.stat().st_size > 0
