"""The comparison report: every available method on every scenario, the same seeds for all.

``build_report`` runs ``icsrl_mav.evaluate.run_episodes`` for each (scenario, method) cell, so
every method meets exactly the same episode layouts, and writes:

- ``<out>.md`` (e.g. ``docs/results.md``): the table (SR with Wilson 95% interval, AEC,
  exposure time, time to target, PA where the method reports one, decision time per step)
  beside the paper's numbers, failure reasons, and the figures;
- ``<out>/returns_boxplot.png``: episode returns per method (the paper's test-reward figure);
- ``<out>/trajectory_gallery.png``: the first episode of the seed under every method (the
  paper's Fig. 16);
- ``<out>/results.json``: every number above plus the per-episode returns.

Three parts: :mod:`~icsrl_mav.report.data` (configuration and results),
:mod:`~icsrl_mav.report.run` (running the cells) and :mod:`~icsrl_mav.report.render` (markdown,
JSON and figures). Methods, their labels and the paper's rows come from the method registry
(``icsrl_mav.methods``), so a method registered later appears without changes here.
"""

from __future__ import annotations

from icsrl_mav.report.data import MethodRun, Report, ReportConfig, average_intent
from icsrl_mav.report.run import build_report, evaluate_method, run_cells

__all__ = ["MethodRun", "Report", "ReportConfig", "average_intent", "build_report", "evaluate_method", "run_cells"]
