"""The study report, modules by job: :mod:`.study_data` loads a result directory (the
:class:`~.study_data.Study`, its groups); :mod:`.tables`, :mod:`.views` (what the figures of runs
draw), :mod:`.claims` (the paper's), :mod:`.stats`, :mod:`.compare` (the controllers),
:mod:`.overview` and :mod:`.provenance` compute; :mod:`.figures` draws (``plot_*(ax, ...)``);
:mod:`.render` fills the one template ``templates/report.html.j2`` into ``DIR/report.html``.
:mod:`.tune` is the report of a search. The report reads the study layer; the study never imports
it."""
from .render import render_report

__all__ = ["render_report"]
