"""The page around the sections: style sheet, scripts, plotly.js embedded once."""

from __future__ import annotations

import plotly
from plotly.offline import get_plotlyjs

from mvmpc import __version__
from mvmpc.report.html.common import (
    _esc,
)

_CSS = """
:root { --fg: #1d1d1f; --muted: #5f6368; --rule: #dadce0; --accent: #1a5fb4; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial,
       sans-serif; color: var(--fg); margin: 0; line-height: 1.45; font-size: 15px; }
main { max-width: 1320px; margin: 0 auto; padding: 24px 28px 80px; }
header.page { border-bottom: 3px solid var(--accent); margin-bottom: 18px; }
h1 { font-size: 26px; margin: 0 0 4px; }
.subtitle { color: var(--muted); margin: 0 0 12px; }
h2 { font-size: 21px; border-bottom: 1px solid var(--rule); padding-bottom: 4px;
     margin-top: 40px; }
h3 { font-size: 17px; margin: 26px 0 8px; }
h4 { font-size: 15px; margin: 18px 0 6px; }
a { color: var(--accent); }
nav.toc { background: #f6f8fa; border: 1px solid var(--rule); border-radius: 6px;
          padding: 10px 18px; display: inline-block; min-width: 420px; }
nav.toc ol { margin: 4px 0; padding-left: 22px; }
nav.toc ol ol { columns: 2; column-gap: 36px; font-size: 14px; }
table { border-collapse: collapse; margin: 8px 0 14px; font-size: 13.5px; }
th, td { border: 1px solid var(--rule); padding: 4px 8px; vertical-align: top; }
thead th { background: #f1f3f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
table.kv th { text-align: left; background: #f8f9fa; font-weight: 600; }
table.sortable thead th { cursor: pointer; user-select: none; position: sticky; top: 0; }
table.sortable thead th[aria-sort="ascending"]::after { content: " \\25B2"; }
table.sortable thead th[aria-sort="descending"]::after { content: " \\25BC"; }
table.kpi { display: block; overflow-x: auto; max-width: 100%; }
table.refs { font-size: 12.5px; }
td.differs { background: #fdecea; font-weight: 600; }
td.consistent { background: #e8f5e9; }
section.run { border-top: 1px dashed var(--rule); margin-top: 28px; }
.caption { color: var(--muted); font-size: 13.5px; margin: 2px 0 10px; }
.note { color: #8a4b00; }
ul.files { columns: 3; column-gap: 28px; font-size: 13.5px; }
pre.json { background: #f6f8fa; padding: 10px; font-size: 12.5px; overflow-x: auto;
           max-height: 420px; }
code { background: #f1f3f4; padding: 0 3px; border-radius: 3px; font-size: 90%; }
tr.failed td { background: #fdecea; }
div.verdict { border-left: 5px solid #9aa0a6; background: #f8f9fa; padding: 4px 16px;
              margin: 8px 0 14px; }
div.verdict.holds { border-left-color: #1e8e3e; background: #e8f5e9; }
div.verdict.fails { border-left-color: #c5221f; background: #fdecea; }
div.verdict p { margin: 8px 0; }
img.static { max-width: 100%; height: auto; }
details summary { cursor: pointer; color: var(--accent); }
table.strategies td { max-width: 640px; }
#js-errors { color: #b00020; white-space: pre-wrap; }
#js-errors:empty { display: none; }
"""

# records script errors and console errors in <pre id="js-errors"> (checked by the browser test)
_ERROR_JS = """
(function () {
  var errors = [];
  function show() {
    var el = document.getElementById("js-errors");
    if (el) { el.textContent = errors.join("\\n"); el.setAttribute("data-count", errors.length); }
  }
  function record(msg) { errors.push(String(msg)); show(); }
  window.addEventListener("error", function (e) {
    record("error: " + (e.message || e) + " (" + (e.filename || "") + ":" + (e.lineno || "") + ")");
  });
  window.addEventListener("unhandledrejection", function (e) {
    record("unhandled rejection: " + (e.reason && e.reason.message ? e.reason.message : e.reason));
  });
  var consoleError = console.error;
  console.error = function () {
    record("console.error: " + Array.prototype.join.call(arguments, " "));
    return consoleError.apply(console, arguments);
  };
  document.addEventListener("DOMContentLoaded", show);
})();
"""

# click a column header of a table.sortable to sort by it (numbers by data-sort, text otherwise)
_SORT_JS = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  var heads = table.querySelectorAll("thead th");
  heads.forEach(function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("aria-sort") !== "ascending";
      var num = th.getAttribute("data-type") === "num";
      heads.forEach(function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      rows.sort(function (a, b) {
        var x = a.cells[col], y = b.cells[col], c;
        if (num) {
          var p = x.getAttribute("data-sort"), q = y.getAttribute("data-sort");
          if (p === "" || q === "") { return (p === "") - (q === ""); }
          c = parseFloat(p) - parseFloat(q);
        } else {
          c = x.textContent.localeCompare(y.textContent);
        }
        return asc ? c : -c;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def _page(title: str, sub: str, toc: str, body: str) -> str:
    """The whole HTML document: plotly.js, the error recorder and the sort script inline."""
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="mvmpc {_esc(__version__)}, plotly {_esc(plotly.__version__)}">
<title>{_esc(title)}</title>
<style>{_CSS}</style>
<script>{_ERROR_JS}</script>
<script>window.PlotlyConfig = {{MathJaxConfig: 'local'}};</script>
<script type="text/javascript">{get_plotlyjs()}</script>
</head>
<body>
<main>
<header class="page">
<h1>{_esc(title)}</h1>
<p class="subtitle">{sub}</p>
</header>
<pre id="js-errors"></pre>
<nav class="toc"><strong>Contents</strong><ol>{toc}</ol></nav>
{body}
</main>
<script>{_SORT_JS}</script>
</body>
</html>
"""

