"""The study report: :mod:`.analysis` computes, :mod:`.figures` draws (``plot_*(ax, ...)``),
:mod:`.render` fills the one template ``templates/report.html.j2`` into ``DIR/report.html``."""
from .render import render_report

__all__ = ["render_report"]
