"""Animations of one run: the crowd beside its density estimate ρ.

Left panel: humans with their velocity arrows, robots with their arrows [cos θ_i, sin θ_i] and the
navigation force F they make on the grid (eq:navigation force), the moving obstacles (polygons),
the safe area(s) ‖x − μ‖ < evac_radius. Right panel: the kernel density estimate ρ (eq:KDE) with
ρ*'s contours (SPEC §7).

On a plan (``scenario.geometry``) both panels are drawn in the plan's units: positions go through
:meth:`~taichi_evac.geometry.Layout.to_plan`, the walls are a thick dark outline, the plan's own
obstacles (holes) grey, the axes' limits the plan's bounds, and ρ covers the model's unit square
(plan origin + unit·[0,1]²), transparent off the walkable cells. Without a plan the panels are the
unit square, as the simulator holds it.

Computing and drawing are apart (PedPy's habit): :func:`frame_from_snapshot` and
:func:`scene_for` compute everything drawn (arrow vectors, colour and arrow scales, the evacuated
fraction); the ``plot_*`` functions take ``axes=None``, draw one :class:`Frame`, compute nothing and
return the ``Axes``. :func:`save_animation` drives matplotlib's ``FuncAnimation`` with the Pillow
writer for ``.gif`` and ffmpeg for ``.mp4``.

matplotlib is imported inside the functions, so importing this module (and the CLI that uses it)
costs nothing until an animation is drawn.
"""
from __future__ import annotations

import base64
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from .trajectory import TrajectoryWriter, frame_rate, obstacle_polygons, run_with_writers

ANIMATION_SUFFIXES = (".gif", ".mp4")
DEFAULT_FIGSIZE = (10.0, 4.5)  # inches; at DEFAULT_DPI an 800 × 360 px frame (even, for H.264)
DEFAULT_DPI = 80


@dataclass(frozen=True)
class Frame:
    """One run at one time: everything the plot functions draw (host arrays, no batch axis).
    Lengths are in the plan's units (the model's without a plan)."""

    t: float
    human_pos: np.ndarray  # (N, 2)
    human_vel: np.ndarray  # (N, 2) plan units per second
    robot_pos: np.ndarray  # (n, 2)
    robot_dir: np.ndarray  # (n, 2) unit arrows [cos θ_i, sin θ_i]
    rho: np.ndarray  # (G, G) ρ at cell centres, [i, k] with the first index x; NaN off the walkable cells
    nav_points: np.ndarray  # (K, 2) cell centres where F ≠ 0
    nav_force: np.ndarray  # (K, 2) F at those cells (the model's force, drawn to the scene's scale)
    obstacle_centers: np.ndarray  # (L, 2) the moving obstacles' reference points (L = 0: none)
    obstacles: tuple  # ((K_l, 2), ...) the moving obstacles' polygons at their poses, ccw
    evacuated: float  # fraction of humans within evac_radius of a safe location
    obstacle_angles: Optional[np.ndarray] = None  # (L,) their angles θ, rad (None: 0, none turns)


@dataclass(frozen=True)
class Scene:
    """What stays the same over a run's frames: the layout and the scales of colours and arrows.
    Lengths are in the plan's units (the model's without a plan)."""

    safe_locations: np.ndarray  # (S, 2)
    evac_radius: float
    obstacle_shapes: tuple  # ((K_l, 2), ...) each moving obstacle about its reference point, angle 0
    grid: int
    rho_star: np.ndarray  # (G, G), NaN off the walkable cells
    rho_max: float  # colour scale of ρ: the largest ρ over the frames
    speed_max: float  # largest human speed over the frames (arrow scale)
    nav_max: float  # largest |F| over the frames (arrow scale)
    fps: float  # the simulation's frame rate 1 / (dt · every)
    title: str
    is_plan: bool = False  # False: the unit square
    unit: float = 1.0  # plan length of one model unit (arrow lengths scale with it)
    rings: tuple = ()  # ((K, 2), ...) the walkable area's rings: the exterior first, then the holes
    bounds: tuple = (0.0, 0.0, 1.0, 1.0)  # (xmin, ymin, xmax, ymax): the axes' limits
    extent: tuple = (0.0, 1.0, 0.0, 1.0)  # (left, right, bottom, top) of the grid: the model's [0,1]²
    cell_centres: Optional[Tuple[np.ndarray, np.ndarray]] = None  # (x (G,), y (G,)) of the grid


def frame_from_snapshot(snap: dict, run: int, scenario) -> Frame:
    """Run `run` of a :meth:`Simulator.snapshot` as a :class:`Frame`, in the plan's units."""
    from .. import geometry

    lay = geometry.layout(scenario)
    G = scenario.grid
    pos = np.array(snap["human_pos"][run], dtype=np.float64)
    theta = np.array(snap["robot_theta"][run], dtype=np.float64)
    nav = np.array(snap["nav_force"][run], dtype=np.float64).reshape(G * G, 2)
    c = (np.arange(G) + 0.5) / G
    cells = np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1).reshape(G * G, 2)
    keep = np.hypot(nav[:, 0], nav[:, 1]) > 0
    d2 = ((pos[:, None, :] - lay.safe[None, :, :]) ** 2).sum(-1)
    L = scenario.n_obstacles
    centers = lay.to_plan(np.array(snap["obs_center"][run, :L], dtype=np.float64).reshape(L, 2))
    # a snapshot made without the angles (by hand, say) is one at angle 0
    angles = (np.array(snap["obs_angle"][run, :L], dtype=np.float64).reshape(L)
              if "obs_angle" in snap else np.zeros(L))
    shapes = [np.asarray(v, np.float64) * lay.unit for v in geometry.obstacle_shapes(scenario)]
    rho = np.array(snap["rho"][run], dtype=np.float64)
    rho[lay.mask == 0] = np.nan
    return Frame(
        t=float(snap["t"]),
        human_pos=lay.to_plan(pos),
        human_vel=np.array(snap["human_vel"][run], dtype=np.float64) * lay.unit,
        robot_pos=lay.to_plan(np.array(snap["robot_pos"][run], dtype=np.float64)),
        robot_dir=np.stack([np.cos(theta), np.sin(theta)], axis=-1),
        rho=rho,
        nav_points=lay.to_plan(cells[keep]), nav_force=nav[keep],
        obstacle_centers=centers,
        obstacles=tuple(obstacle_polygons(centers, shapes, angles)),
        evacuated=float((d2 < scenario.evac_radius ** 2).any(-1).mean()),
        obstacle_angles=angles,
    )


def scene_for(scenario, frames: Sequence[Frame], every_nth_frame: int = 1, title: str = "") -> Scene:
    """The :class:`Scene` of a run's frames (scales from the largest values over all frames)."""
    from .. import geometry, tables

    lay = geometry.layout(scenario)
    rho_star = np.array(tables.target_density(scenario), dtype=np.float64)
    rho_star[lay.mask == 0] = np.nan
    # ρ's own range: ρ* peaks far above a spread crowd's ρ and would wash it out (ρ* is drawn
    # as contours instead)
    rho_max = (max([0.0] + [float(np.nanmax(f.rho, initial=0.0)) for f in frames])
               or float(np.nanmax(rho_star)))
    speed = max([0.0] + [float(np.hypot(*f.human_vel.T).max(initial=0.0)) for f in frames])
    nav = max([0.0] + [float(np.hypot(*f.nav_force.T).max(initial=0.0)) for f in frames])
    rings = tuple(lay.to_plan(r) for r in lay.rings)
    lo, hi = rings[0].min(axis=0), rings[0].max(axis=0)
    G = int(scenario.grid)
    c = lay.to_plan(np.repeat(((np.arange(G) + 0.5) / G)[:, None], 2, axis=1))
    o, u = lay.origin, lay.unit
    return Scene(
        safe_locations=lay.to_plan(lay.safe).reshape(-1, 2),
        evac_radius=float(scenario.evac_radius) * u,
        obstacle_shapes=tuple(np.asarray(v, dtype=np.float64) * u
                              for v in geometry.obstacle_shapes(scenario)),
        grid=G, rho_star=rho_star, rho_max=rho_max, speed_max=speed,
        nav_max=nav, fps=frame_rate(scenario.dt, every_nth_frame), title=title,
        is_plan=bool(scenario.geometry.is_plan), unit=u, rings=rings,
        bounds=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        extent=(float(o[0]), float(o[0] + u), float(o[1]), float(o[1] + u)),
        cell_centres=(c[:, 0], c[:, 1]))


def scene_title(scenario, seed: int, run_index: int) -> str:
    return (f"{scenario.controller} controller, N={scenario.humans}, n={scenario.robots}, "
            f"setup={scenario.setup}, γ={scenario.friction:g}, seed {seed}, run {run_index}")


class FrameRecorder(TrajectoryWriter):
    """A :class:`TrajectoryWriter` that keeps run `run`'s frames in memory for an animation."""

    def __init__(self, *, run: int = 0, every_nth_frame: int = 1) -> None:
        if int(every_nth_frame) < 1:
            raise ValueError(f"every_nth_frame: must be a positive integer (>= 1), got {every_nth_frame!r}")
        self._run = int(run)
        self._every = int(every_nth_frame)
        self.frames: List[Frame] = []
        self._scenario = None
        self._title = ""

    def every_nth_frame(self) -> int:
        return self._every

    def begin_writing(self, sim) -> None:
        batch = len(sim.run_indices)
        if not 0 <= self._run < batch:
            raise ValueError(f"run: index {self._run} is out of range for a batch of {batch} "
                             f"(allowed 0..{batch - 1})")
        self._scenario = sim.scenario
        self._title = scene_title(sim.scenario, sim.seed, int(sim.run_indices[self._run]))
        self.frames = []

    def write_iteration_state(self, sim) -> None:
        if sim.iteration % self._every:
            return
        self.frames.append(frame_from_snapshot(sim.snapshot(), self._run, sim.scenario))

    def scene(self) -> Scene:
        if self._scenario is None:
            raise RuntimeError("FrameRecorder: nothing recorded yet")
        return scene_for(self._scenario, self.frames, self._every, self._title)


def record_run(scenario, *, seed: int = 0, run_index: int = 0, every_nth_frame: int = 1,
               threads: Optional[int] = None) -> Tuple[List[Frame], Scene, object]:
    """Simulate run `run_index` of base seed `seed` alone (the same run as in any batch) and
    return (frames, scene, SimResult). For a report's representative run."""
    from ..simulation import Simulator

    sim = Simulator(scenario, seed=seed, run_indices=[run_index], threads=threads)
    rec = FrameRecorder(run=0, every_nth_frame=every_nth_frame)
    res = run_with_writers(sim, [rec])
    return rec.frames, rec.scene(), res


# -- drawing: take axes, compute nothing ----------------------------------------------------------
def _axes(axes):
    if axes is None:
        import matplotlib.pyplot as plt

        axes = plt.gca()
    return axes


def _draw_domain(ax, frame: Frame, scene: Scene, edge: str) -> None:
    from matplotlib.patches import Circle, Polygon, Rectangle

    if scene.is_plan:
        x0, y0, x1, y1 = scene.bounds
        pad = 0.01 * max(x1 - x0, y1 - y0)
        ax.set_xlim(x0 - pad, x1 + pad)
        ax.set_ylim(y0 - pad, y1 + pad)
        for k, ring in enumerate(scene.rings):
            if k == 0:  # the walls
                ax.add_patch(Polygon(ring, closed=True, fill=False, edgecolor="#1d2430",
                                     linewidth=2.2, joinstyle="miter", zorder=4))
            else:  # the plan's own obstacles
                ax.add_patch(Polygon(ring, closed=True, facecolor="0.6", edgecolor="#1d2430",
                                     linewidth=0.8, zorder=4))
    else:
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.add_patch(Rectangle((0, 0), 1, 1, fill=False, edgecolor="black", linewidth=1.0))
    ax.set_aspect("equal")
    for poly in frame.obstacles:
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.35", edgecolor=edge, linewidth=0.8,
                             gid="moving-obstacle"))
    for mx, my in scene.safe_locations:
        ax.add_patch(Circle((mx, my), scene.evac_radius, fill=False, edgecolor="tab:green",
                            linestyle="--", linewidth=1.2))


def _ticks(ax, scene: Scene) -> None:
    if not scene.is_plan:  # on a plan matplotlib's own ticks, in the plan's units
        ax.set_xticks([0, 0.5, 1])
        ax.set_yticks([0, 0.5, 1])


def plot_crowd(frame: Frame, scene: Scene, *, axes=None):
    """Humans (blue) with velocity arrows, robots (red) with their arrows, the navigation force F
    on the grid (orange), obstacles (grey), the safe area (green, dashed) and, on a plan, its walls
    and holes. Returns the Axes."""
    ax = _axes(axes)
    _draw_domain(ax, frame, scene, edge="black")
    cell = scene.unit / scene.grid
    if len(frame.nav_points):
        ax.quiver(frame.nav_points[:, 0], frame.nav_points[:, 1], frame.nav_force[:, 0],
                  frame.nav_force[:, 1], color="tab:orange", alpha=0.6, angles="xy",
                  scale_units="xy", scale=(scene.nav_max or 1.0) / (1.2 * cell), width=0.003,
                  zorder=1)
    ax.scatter(frame.human_pos[:, 0], frame.human_pos[:, 1], s=7, color="tab:blue", zorder=2)
    ax.quiver(frame.human_pos[:, 0], frame.human_pos[:, 1], frame.human_vel[:, 0],
              frame.human_vel[:, 1], color="tab:blue", angles="xy", scale_units="xy",
              scale=(scene.speed_max or 1.0) / (0.05 * scene.unit), width=0.003, zorder=2)
    ax.scatter(frame.robot_pos[:, 0], frame.robot_pos[:, 1], s=28, color="tab:red",
               edgecolor="black", linewidth=0.5, zorder=3)
    ax.quiver(frame.robot_pos[:, 0], frame.robot_pos[:, 1], frame.robot_dir[:, 0],
              frame.robot_dir[:, 1], color="tab:red", angles="xy", scale_units="xy",
              scale=1 / (0.07 * scene.unit), width=0.006, zorder=3)
    ax.set_title(f"t = {frame.t:.1f}   evacuated {frame.evacuated:.0%}", fontsize=10)
    _ticks(ax, scene)
    return ax


def plot_density(frame: Frame, scene: Scene, *, axes=None, cmap: str = "viridis"):
    """ρ on the grid (colour, fixed scale 0..scene.rho_max; transparent off the walkable cells)
    with ρ*'s contours (white), the obstacles, the safe area and the plan's walls. Returns the
    Axes; its first image is ρ."""
    ax = _axes(axes)
    ax.imshow(frame.rho.T, origin="lower", extent=scene.extent, vmin=0.0, vmax=scene.rho_max,
              cmap=cmap, interpolation="nearest", zorder=0)
    if scene.cell_centres is not None:
        cx, cy = scene.cell_centres
    else:
        cx = cy = (np.arange(scene.grid) + 0.5) / scene.grid
    ax.contour(cx, cy, np.ma.masked_invalid(scene.rho_star.T), levels=3, colors="white",
               linewidths=0.6, zorder=1)
    _draw_domain(ax, frame, scene, edge="white")
    ax.set_title("density estimate ρ (white: ρ* contours)", fontsize=10)
    _ticks(ax, scene)
    return ax


# -- animation ------------------------------------------------------------------------------------
def ffmpeg_available() -> bool:
    from matplotlib import animation

    return animation.writers.is_available("ffmpeg")


def check_animation_path(path) -> Path:
    """Raise ValueError (one line) unless `path` ends in .gif or .mp4 and its writer exists."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise ValueError(f"expected a .gif or .mp4 file, got {str(path)!r}")
    if suffix == ".mp4" and not ffmpeg_available():
        raise ValueError("writing .mp4 needs ffmpeg on PATH, which was not found "
                         "(install ffmpeg, or write a .gif)")
    return p


def make_figure(scene: Scene, *, dpi: int = DEFAULT_DPI, figsize=DEFAULT_FIGSIZE):
    """A headless figure (Agg canvas, no pyplot) with the two panels and ρ's colour bar."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    class _OffscreenCanvas(FigureCanvasAgg):
        def draw_idle(self, *args, **kwargs):
            # FuncAnimation.save asks for an idle draw after each frame and the writer then
            # renders the frame again with savefig: skip the first of the two renders
            pass

    fig = Figure(figsize=figsize, dpi=dpi)
    _OffscreenCanvas(fig)
    ax_crowd, ax_rho = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.05, right=0.93, bottom=0.08, top=0.84, wspace=0.15)
    fig.colorbar(ScalarMappable(Normalize(0.0, scene.rho_max), cmap="viridis"), ax=ax_rho,
                 fraction=0.046, pad=0.03, label="ρ")
    if scene.title:
        fig.suptitle(scene.title, fontsize=10)
    return fig, ax_crowd, ax_rho


def animate(frames: Sequence[Frame], scene: Scene, *, dpi: int = DEFAULT_DPI,
            figsize=DEFAULT_FIGSIZE, fps: Optional[float] = None):
    """A ``FuncAnimation`` of the frames (one animation frame per recorded frame)."""
    from matplotlib.animation import FuncAnimation

    if not frames:
        raise ValueError("frames: nothing to animate")
    fig, ax_crowd, ax_rho = make_figure(scene, dpi=dpi, figsize=figsize)

    def draw(k: int):
        for ax in (ax_crowd, ax_rho):  # drop the last frame's data, keep the axes (ticks are slow)
            for artist in [*ax.collections, *ax.patches, *ax.images, *ax.lines]:
                artist.remove()
        plot_crowd(frames[k], scene, axes=ax_crowd)
        plot_density(frames[k], scene, axes=ax_rho)
        return []

    interval = 1000.0 / (fps or scene.fps)
    return FuncAnimation(fig, draw, frames=len(frames), init_func=lambda: draw(0),
                         interval=interval, blit=False, repeat=False, cache_frame_data=False)


def save_animation(frames: Sequence[Frame], scene: Scene, path, *, fps: Optional[float] = None,
                   dpi: int = DEFAULT_DPI, figsize=DEFAULT_FIGSIZE) -> Path:
    """Write the animation to `path` (.gif with Pillow, .mp4 with ffmpeg); fps defaults to the
    simulation's frame rate (real time)."""
    from matplotlib.animation import FFMpegWriter, PillowWriter

    p = check_animation_path(path)
    fps = float(fps or scene.fps)
    anim = animate(frames, scene, dpi=dpi, figsize=figsize, fps=fps)
    if p.suffix.lower() == ".gif":
        writer = PillowWriter(fps=fps)
    else:
        writer = FFMpegWriter(fps=fps, codec="h264", extra_args=["-pix_fmt", "yuv420p"])
    anim.save(str(p), writer=writer, dpi=dpi)
    return p


def gif_bytes(frames: Sequence[Frame], scene: Scene, **kwargs) -> bytes:
    """The animation as GIF bytes (for embedding in a report); kwargs as :func:`save_animation`."""
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "run.gif")
        save_animation(frames, scene, path, **kwargs)
        return Path(path).read_bytes()


def animation_html(frames: Sequence[Frame], scene: Scene, **kwargs) -> str:
    """An ``<img>`` element holding the GIF as a data URI: self-contained, opens offline.

    With Jinja autoescape, pass it through ``markupsafe.Markup`` (it holds only base64 and the
    scene's title, escaped here), or embed :func:`gif_bytes` in the template yourself.
    """
    from html import escape

    data = base64.b64encode(gif_bytes(frames, scene, **kwargs)).decode("ascii")
    return (f'<img class="run-animation" alt="{escape(scene.title or "animation of a run")}" '
            f'src="data:image/gif;base64,{data}">')
