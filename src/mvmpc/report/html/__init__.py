"""A single self-contained, interactive HTML page of an mvmpc output folder.

:func:`write_html_report` reads the folder written by ``mvmpc reproduce`` (``summary.json``, one
folder per run with ``timeseries.csv``, ``report.md``, ``identification.json``, the model file,
``fig*.png``), by ``mvmpc compare`` (``compare.csv``; see below) or by ``mvmpc simulate``
(``timeseries.csv`` and ``run.json``) and writes ``report.html`` beside them:

* a schematic diagram of the network coloured by the bus voltages at a chosen instant (a slider
  picks the instant, a menu the run), the DGs and the OLTC marked, the controlled nodes labelled;
* per run: the controlled voltages per feeder with their references and the voltage band, the DG
  power-factor references and reactive powers, the MPC slacks and the tap position, on one shared
  time axis (zooming one panel zooms all);
* the KPI table, sortable by clicking a column header;
* the paper's statements beside what the reproduction shows (``report.md``, rendered);
* what produced it: versions, configuration, seeds, model file.

For a comparison folder (:data:`COMPARE_SECTIONS`) the page has the machine-generated verdict
(from ``compare.md``, else ``compare.json``), every row of ``compare.csv`` in a sortable table,
bar charts of the main KPIs (:data:`COMPARE_CHARTS`) per run grouped by strategy, per run the
N18 voltage, the run's worst MV bus voltage and the tap position of every strategy overlaid on one
zoomable time axis (from ``compare_traces.csv``; without it the static ``n18_<run>.png`` is
embedded), and the provenance ``compare.json`` records (versions, date, runs, strategies and their
settings).

The page opens offline: plotly.js is embedded once in the page (no CDN, no external font, style
sheet or script); plots are plotly figures, the only hand-written JavaScript records script errors
into ``<pre id="js-errors">`` (so a headless browser can check that the page ran cleanly) and sorts
the KPI table. Time series longer than :data:`MAX_POINTS` samples are thinned per trace
(min/max per bucket, so peaks survive); held signals (references, slacks, tap) keep only their
change points, which is exact for a zero-order-hold signal drawn as steps.

The package's modules, by job:

* :mod:`~mvmpc.report.html.page`: :func:`write_html_report` and the reproduce/simulate page;
* :mod:`~mvmpc.report.html.loading`: reading a reproduce or simulate folder;
* :mod:`~mvmpc.report.html.run_figures`: the interactive figure of each run;
* :mod:`~mvmpc.report.html.network_figure`: the network diagram;
* :mod:`~mvmpc.report.html.sections`: KPI table, provenance, files, run headers;
* :mod:`~mvmpc.report.html.compare`: the comparison page (``mvmpc compare``);
* :mod:`~mvmpc.report.html.markdown`: ``report.md`` / ``compare.md`` to HTML;
* :mod:`~mvmpc.report.html.assets`: the page around the sections (CSS, scripts, plotly.js);
* :mod:`~mvmpc.report.html.figure_dict`: plotly figures as plain dicts (no graph objects);
* :mod:`~mvmpc.report.html.signals`: thinning of the plotted time series;
* :mod:`~mvmpc.report.html.common`: file names, colours, small HTML helpers.
"""

from mvmpc.report.html.assets import _page
from mvmpc.report.html.common import (
    _TEMPLATE,
    HTML_FILE,
    IDENTIFICATION_FILE,
    OLTC_NAME,
    REPORT_MD_FILE,
    RUN_FILE,
    SUMMARY_FILE,
    TIMESERIES_FILE,
    _esc,
    _fmt,
    _json_pre,
    _kv_table,
)
from mvmpc.report.html.compare_data import (
    COMPARE_CHARTS,
    COMPARE_CSV,
    COMPARE_JSON,
    COMPARE_MD,
    COMPARE_SECTIONS,
    COMPARE_TRACES,
    _strategy_colours,
)
from mvmpc.report.html.figure_dict import _fig_html
from mvmpc.report.html.markdown import markdown_to_html
from mvmpc.report.html.network_figure import N_INSTANTS
from mvmpc.report.html.page import SECTIONS, write_html_report
from mvmpc.report.html.sections import _files_list
from mvmpc.report.html.signals import MAX_POINTS, _change_points, _thin

__all__ = ["COMPARE_CHARTS", "COMPARE_CSV", "COMPARE_JSON", "COMPARE_MD", "COMPARE_SECTIONS",
           "COMPARE_TRACES", "HTML_FILE", "IDENTIFICATION_FILE", "MAX_POINTS", "N_INSTANTS",
           "OLTC_NAME", "REPORT_MD_FILE", "RUN_FILE", "SECTIONS", "SUMMARY_FILE",
           "TIMESERIES_FILE", "_TEMPLATE", "_change_points", "_esc", "_fig_html", "_files_list",
           "_fmt", "_json_pre", "_kv_table", "_page", "_strategy_colours", "_thin",
           "markdown_to_html", "write_html_report"]
