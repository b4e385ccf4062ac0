"""Output of one run for the pedestrian-dynamics ecosystem: JuPedSim SQLite trajectories (PedPy
reads them) and animations.

    trajectory.py   TrajectoryWriter (JuPedSim's interface), SqliteTrajectoryWriter, run_with_writers
    animate.py      Frame / Scene, plot_crowd / plot_density (take axes), save_animation, gif_bytes,
                    animation_html, record_run (matplotlib, imported on first use)
    cli.py          the ``taichi-evac run`` options --trajectory, --every, --animate, ...
"""
from .trajectory import (DATABASE_VERSION, SqliteTrajectoryWriter, TrajectoryWriter, domain_wkt,
                         obstacle_polygons, read_metadata, read_obstacles, read_table,
                         read_walkable_wkt, run_with_writers)

_ANIMATE = ("Frame", "Scene", "FrameRecorder", "frame_from_snapshot", "scene_for", "plot_crowd",
            "plot_density", "save_animation", "gif_bytes", "animation_html",
            "record_run")


def __getattr__(name):  # animate.py on first use (it is where matplotlib gets imported)
    if name in _ANIMATE:
        import importlib

        return getattr(importlib.import_module(".animate", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DATABASE_VERSION", "SqliteTrajectoryWriter", "TrajectoryWriter", "domain_wkt",
           "obstacle_polygons", "read_metadata", "read_obstacles", "read_table",
           "read_walkable_wkt", "run_with_writers", *_ANIMATE]
