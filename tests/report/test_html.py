"""The HTML report: written, self-contained, with every section and plot; rendered in Chromium.

The unit tests run on a small synthetic reproduction folder (two runs, written here in the same
format as ``mvmpc reproduce``), on a real ``mvmpc simulate`` folder (``examples/minimal.yaml``), on
a synthetic comparison folder (five strategies × two runs, one failed, in the format
``mvmpc compare`` writes) and on a real one-strategy ``mvmpc compare --quick`` folder.
The browser tests open the synthetic reports from disk in headless Chromium (skipped when no
``chromium`` binary is installed), check in the rendered DOM that plotly drew every plot, that the
KPI table sorts and that no script error was recorded, and save screenshots to
``tests/artifacts/report_screenshot.png`` and ``tests/artifacts/compare_report_screenshot.png``.
"""

from __future__ import annotations

import json
import re
import shutil
import struct
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mvmpc.network import control_setup
from mvmpc.report.html import (
    COMPARE_CHARTS,
    COMPARE_SECTIONS,
    HTML_FILE,
    MAX_POINTS,
    SECTIONS,
    _change_points,
    _thin,
    markdown_to_html,
    write_html_report,
)
from mvmpc.report.kpis import run_kpis
from mvmpc.studies.compare import CSV_COLUMNS, TRACE_COLUMNS, compare, verdict

SETUP = control_setup()
ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "tests" / "artifacts"
PNG = b"\x89PNG\r\n\x1a\n"
RUNS = ("exp1_7am_paper", "exp2_oltc_paper")

REPORT_MD = """# Reproduction of Farina et al.: what the paper says, what mvmpc shows

Plant: the **RMS** simulator; model file `model_7am.npz`.

## Experiment 1 (Table 1 disturbances, 7am model)

| the paper says | this reproduction shows | |
|---|---|---|
| [paper] 7am: constraints met | largest violation after 60 s 0.0045 p.u. | **differs** |
| [paper] 7am: references tracked | mean |V − V_ref| over the last 100 s: 0.0076 p.u. | consistent |

## Why results differ where they do

- **The DG placement is ours** (Figure 2 is missing).
- *Quadratic* slack penalty.
"""


# ------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def repro_dir(tmp_path_factory: pytest.TempPathFactory, synthetic_frame) -> Path:
    """A folder in the format ``mvmpc reproduce`` writes, with two short synthetic runs."""
    out = tmp_path_factory.mktemp("repro")
    runs = {}
    for name in RUNS:
        frame = synthetic_frame(tap_moves=name.startswith("exp2"))
        (out / name).mkdir()
        frame.to_csv(out / name / "timeseries.csv", index=False, float_format="%.10g")
        k = run_kpis(frame, SETUP)
        k.update({
            "status": "ok", "error": "", "wall_s": 0.5, "hour": "7am", "controller": "paper",
            "oltc_logic": name.startswith("exp2"), "fallbacks": 0,
            "references": {"status": "optimal", "message": "optimal: OPF solved.",
                           "v_ref_pu": {"N18": 1.1}, "pf_ref": {"DG5": 0.95}},
        })
        runs[name] = k
    (out / "model_7am.npz").write_bytes(b"not really a model, but a file to hash")
    ident = {"method": "step", "operating_point": "7am", "M": 90, "model_file": "model_7am.npz",
             "identified": True, "validation": {"N18": {"nrmse": 0.59, "vaf": 0.84}}}
    summary = {
        "runs": runs, "identification": ident,
        "versions": {"mvmpc": "0.1.0", "numpy": np.__version__},
        "wall_s": 1.0,
        "mpc": {"paper": {"lam": 0.0, "q": 10.0}, "exact": {"lam": 1000.0, "q": 10.0}},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "identification.json").write_text(json.dumps(ident, indent=2))
    (out / "report.md").write_text(REPORT_MD)
    (out / "fig03_exp1_7am_voltages.png").write_bytes(PNG + b"\0" * 64)
    write_html_report(out)
    return out


@pytest.fixture(scope="module")
def repro_html(repro_dir: Path) -> str:
    return (repro_dir / HTML_FILE).read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real ``mvmpc simulate`` folder (examples/minimal.yaml, 30 s open loop)."""
    from mvmpc.scenarios.open_loop import simulate
    from mvmpc.scenarios.scenario_file import load_scenario

    out = tmp_path_factory.mktemp("sim")
    simulate(load_scenario(ROOT / "examples" / "minimal.yaml"), out, progress=False)
    return out


# ---------------------------------------------------------------------------------- helpers


def plot_div_ids(page: str) -> list[str]:
    return re.findall(r'<div id="([^"]+)" class="plotly-graph-div"', page)


def assert_self_contained(page: str) -> None:
    tags = re.findall(r"<(?:script|link|img|iframe)\b[^>]*>", page, flags=re.IGNORECASE)
    for tag in tags:
        assert not re.search(r"""(?:src|href)\s*=\s*["']?\s*(?:https?:)?//""", tag, re.I), tag
    assert not re.search(r"<script[^>]*\bsrc=", page, re.I)  # every script is inline
    assert not re.search(r"@import\s+url\(\s*['\"]?https?://", page)


# -------------------------------------------------------------------------------- unit tests


def test_reproduction_report_is_written_and_self_contained(repro_dir: Path, repro_html: str):
    path = repro_dir / HTML_FILE
    assert path.is_file()
    assert write_html_report(str(repro_dir)) == path  # str accepted, same path, rewritten
    assert_self_contained(repro_html)
    # plotly.js embedded exactly once, in the page itself
    from plotly.offline import get_plotlyjs

    assert repro_html.count(get_plotlyjs()[:200]) == 1
    assert 300_000 < path.stat().st_size < 8_000_000


def test_reproduction_report_has_every_section_and_plot(repro_html: str):
    for sid, title in SECTIONS.items():
        assert f'<section id="{sid}"><h2>{title}' in repro_html.replace("&#x27;", "'"), title
    ids = plot_div_ids(repro_html)
    assert ids == ["plot-network", *(f"plot-{r}" for r in RUNS)]
    for r in RUNS:
        assert f'id="run-{r}"' in repro_html
        assert f'href="#run-{r}"' in repro_html  # table of contents and KPI table
    assert '<pre id="js-errors"></pre>' in repro_html


def test_run_figures_carry_the_expected_panels(repro_html: str):
    for title in ("Feeder 1: controlled-node voltages", "Feeder 2: controlled-node voltages",
                  "DG power-factor references", "DG reactive power", "MPC slacks",
                  "OLTC tap position"):
        assert repro_html.count(title) == len(RUNS), title
    # the diagram: slider over instants, a menu over the runs, DGs and the OLTC
    assert '"label":"300 s"' in repro_html
    assert all(f'"label":"{r}"' in repro_html for r in RUNS)
    assert "OLTC, tap -3" in repro_html and "OLTC, tap -2" in repro_html
    assert "\\u003cb\\u003eN18\\u003c\\u002fb\\u003e" in repro_html  # "<b>N18</b>" in JSON


def test_kpi_table_is_sortable_with_numeric_keys(repro_html: str):
    table = re.search(r'<table class="sortable kpi">.*?</table>', repro_html, re.S)
    assert table is not None
    rows = re.findall(r"<tr><td>", table.group(0))
    assert len(rows) == len(RUNS)
    assert 'data-type="num"' in table.group(0)
    assert re.search(r'data-sort="\d', table.group(0))
    assert "addEventListener(\"click\"" in repro_html


def test_paper_statements_rendered_from_report_md(repro_html: str):
    assert '<td class="differs"><strong>differs</strong></td>' in repro_html
    assert '<td class="consistent">consistent</td>' in repro_html
    # an unescaped |...| inside a cell stays in its cell
    assert "<td>mean |V − V_ref| over the last 100 s: 0.0076 p.u.</td>" in repro_html
    assert "<li><strong>The DG placement is ours</strong>" in repro_html


def test_provenance_names_versions_config_model_and_seeds(repro_dir: Path, repro_html: str):
    import hashlib

    prov = repro_html.split('<section id="provenance">', 1)[1].split("</section>", 1)[0]
    sha = hashlib.sha256((repro_dir / "model_7am.npz").read_bytes()).hexdigest()
    assert sha in prov
    assert "numpy" in prov and np.__version__ in prov
    assert "<th>lam</th><td>0</td><td>1000</td>" in prov
    assert "Random seeds" in prov
    assert "fig03_exp1_7am_voltages.png" in repro_html


def test_simulate_folder_report(sim_dir: Path):
    path = write_html_report(sim_dir, instant_s=12.0)
    page = path.read_text(encoding="utf-8")
    assert_self_contained(page)
    assert plot_div_ids(page) == ["plot-network", f"plot-{sim_dir.name}"]
    assert '<section id="paper">' not in page
    info = json.loads((sim_dir / "run.json").read_text())
    assert info["scenario_sha256"] in page
    assert '"label":"12 s"' in page
    assert "open loop" in page


def test_a_network_file_gone_bad_since_the_run_is_named_in_the_report(tmp_path: Path):
    # the page reads the run's network file as mvmpc reads any (mvmpc.network.io), and says
    # why it has no network drawing when that file no longer parses
    import pandapower as pp

    from mvmpc.network import benchmark_net
    from mvmpc.scenarios.open_loop import simulate
    from mvmpc.scenarios.scenario_file import load_scenario

    net_file = tmp_path / "net.json"
    pp.to_json(benchmark_net("7am"), str(net_file))
    scen = tmp_path / "s.yaml"
    scen.write_text("network: {file: net.json}\nduration_s: 4\n", encoding="utf-8")
    out = tmp_path / "out"
    simulate(load_scenario(scen), out, progress=False)
    assert plot_div_ids(write_html_report(out).read_text(encoding="utf-8"))[0] == "plot-network"
    net_file.write_text('{"_module": "pandapower.auxiliary", "_class": "pandapowerNet"',
                        encoding="utf-8")
    page = write_html_report(out).read_text(encoding="utf-8")
    assert "plot-network" not in plot_div_ids(page)
    assert "the network file cannot be read" in page and "malformed JSON" in page


def test_not_an_output_folder_is_a_clear_error(tmp_path: Path):
    with pytest.raises(ValueError, match=r"is not an mvmpc output folder.*summary\.json"):
        write_html_report(tmp_path)
    with pytest.raises(ValueError, match="no such folder"):
        write_html_report(tmp_path / "absent")
    (tmp_path / "timeseries.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"timeseries\.csv.*'t_s'"):
        write_html_report(tmp_path)
    (tmp_path / "summary.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"summary\.json.*JSON"):
        write_html_report(tmp_path)


def test_instant_outside_the_runs_is_refused(repro_dir: Path):
    with pytest.raises(ValueError, match="instant_s"):
        write_html_report(repro_dir, instant_s=1e6)
    write_html_report(repro_dir)  # leave the default report for the browser test


def test_thinning_keeps_peaks_and_held_signals_exact():
    t = np.arange(0.0, 10_000.0, 0.5)
    y = np.sin(t / 100.0)
    y[12_345] = 5.0
    tt, yy = _thin(t, y)
    assert tt.size <= MAX_POINTS + 2
    assert yy.max() == 5.0 and tt[0] == 0.0 and tt[-1] == t[-1]
    held = np.repeat([1.0, 2.0, np.nan, np.nan, 3.0], 100)
    th, yh = _change_points(np.arange(held.size, dtype=float), held)
    assert th.tolist() == [0.0, 100.0, 200.0, 400.0, 499.0]
    # expanding the staircase again gives the original signal
    idx = np.searchsorted(th, np.arange(held.size), side="right") - 1
    np.testing.assert_array_equal(yh[idx], held)


def test_markdown_subset():
    out = markdown_to_html("# T\n\na *b* `c<d>` **e**\n\n| x | y |\n|---|---:|\n| 1 | 2 |\n")
    assert "<h3>T</h3>" in out
    assert "<em>b</em>" in out and "<code>c&lt;d&gt;</code>" in out
    assert '<td style="text-align:right">2</td>' in out
    assert "<script" not in markdown_to_html("<script>alert(1)</script>")


# ------------------------------------------------------------------------------ browser test


def sort_probe(header: str, key_cells: int = 1) -> str:
    """A script that clicks the KPI table's ``header`` twice and writes the row order after each
    click (the first ``key_cells`` cells of each row, joined by "/") into ``<body data-sorted>``."""
    return """<script>
(function () {
  var table = document.querySelector("table.sortable");
  var heads = Array.prototype.slice.call(table.querySelectorAll("thead th"));
  var col = heads.findIndex(function (h) { return h.textContent === HEADER; });
  function order() {
    return Array.prototype.map.call(table.tBodies[0].rows, function (r) {
      return Array.prototype.slice.call(r.cells, 0, KEYS)
        .map(function (c) { return c.textContent; }).join("/");
    }).join(",");
  }
  heads[col].click();
  var asc = order();
  heads[col].click();
  document.body.setAttribute("data-sorted", "asc:" + asc + ";desc:" + order());
})();
</script>""".replace("HEADER", json.dumps(header)).replace("KEYS", str(key_cells))


# clicks the "final tap" header twice and writes the run order after each click into <body>
SORT_PROBE = sort_probe("final tap")


def _dom_and_screenshot(chromium, tmp_path: Path, page: Path, shot_name: str,
                        height: int) -> tuple[str, str, Path]:
    """One browser run on ``page`` (removed afterwards): the DOM after the page's scripts, the
    browser's stderr, and a 1400-pixel-wide screenshot in the artifacts folder."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / shot_name
    shot.unlink(missing_ok=True)
    rc, dom, err = chromium.run(tmp_path / "profile",
                                ["--dump-dom", f"--screenshot={shot}",
                                 f"--window-size=1400,{height}", page.resolve().as_uri()])
    page.unlink()
    assert rc == 0, err[-2000:]
    return dom, err, shot


def test_report_renders_in_headless_chromium(repro_dir: Path, tmp_path: Path, chromium):
    # a copy of the page with a probe at its end that sorts the KPI table by clicking headers
    probe = repro_dir / "report_probe.html"
    page = (repro_dir / HTML_FILE).read_text(encoding="utf-8")
    probe.write_text(page.replace("</body>", SORT_PROBE + "</body>"), encoding="utf-8")

    dom, err, shot = _dom_and_screenshot(chromium, tmp_path, probe, "report_screenshot.png", 3000)
    # the page's error recorder ran (it stamps data-count) and recorded nothing
    errors = re.search(r'<pre id="js-errors"([^>]*)>(.*?)</pre>', dom, re.S)
    assert errors is not None
    assert 'data-count="0"' in errors.group(1), errors.group(2)[:2000]
    assert errors.group(2) == ""
    # plotly drew every figure: one root SVG per plot at least, and the subplot titles
    n_plots = 1 + len(RUNS)
    assert dom.count('class="main-svg"') >= n_plots
    assert len(re.findall(r'class="plotly-graph-div js-plotly-plot"', dom)) == n_plots
    for text in ("Feeder 1: controlled-node voltages", "voltages at t = ", "OLTC, tap"):
        assert text in dom, text
    for title in SECTIONS.values():
        assert title.replace("'", "&#x27;") in dom or title in dom, title
    assert "Uncaught" not in err
    # sorting by "final tap" (-3 in exp1, -2 in exp2): ascending, then descending on 2nd click
    sorted_runs = re.search(r'data-sorted="([^"]*)"', dom)
    assert sorted_runs is not None
    expected = "asc:exp1_7am_paper,exp2_oltc_paper;desc:exp2_oltc_paper,exp1_7am_paper"
    assert sorted_runs.group(1) == expected

    data = shot.read_bytes()
    assert data[:8] == PNG
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (1400, 3000)
    assert len(data) > 50_000
    from PIL import Image

    with Image.open(shot) as im:
        colours = im.convert("RGB").resize((140, 300)).getcolors(maxcolors=1 << 16)
    assert colours is not None and len(colours) > 50  # drawn, not a blank page


# ------------------------------------------------------------------------- comparison folder

CMP_RUNS = ("exp1_7am", "exp2_7am")
CMP_STRATEGIES = ("no_control", "qu_eu", "relay", "mpc_paper", "mpc_exact")
CMP_FAILED = ("exp2_7am", "qu_eu")
CMP_LABELS = {"no_control": "no control (unity pf, fixed tap)", "qu_eu": "Q(U) European linear",
              "relay": "OLTC relay N02", "mpc_paper": "paper MPC (λ = 0)",
              "mpc_exact": "exact-penalty MPC (λ = 1000)"}


def synthetic_compare_table() -> pd.DataFrame:
    """``compare.csv`` rows: distinct KPIs per strategy and run; one failed row (NaN KPIs)."""
    rows = []
    for j, run in enumerate(CMP_RUNS):
        for i, s in enumerate(CMP_STRATEGIES):
            scale = (5 - i) * (1.0 + 0.37 * j)  # the MPCs best, every value distinct
            row = {c: np.nan for c in CSV_COLUMNS}
            row.update({
                "strategy": s, "run": run, "experiment": j + 1, "hour": "7am", "status": "ok",
                "error": np.nan, "violation_integral_pus": 0.0123456 * scale,
                "violation_integral_ctrl_pus": 0.01 * scale, "time_outside_s": 10.0 * scale,
                "time_outside_strict_s": 10.5 * scale, "max_violation_pu": 0.001 * scale,
                "max_violation_settled_pu": 0.0004 * scale, "settle_s": 60.0,
                "max_abs_dev_pu": 0.09 + 0.001 * scale, "v_max_pu": 1.1 + 0.001 * scale,
                "v_min_pu": 0.98, "n18_max_pu": 1.1 + 0.001 * scale, "n18_final_pu": 1.09,
                "tap_operations": 2 if s in ("relay", "mpc_exact") else 0,
                "losses_mwh": 0.02 + 0.001 * i, "dg_q_energy_mvarh": 0.1 * i,
                "slack_time_s": 12.0 if s.startswith("mpc") else np.nan,
                "step_time_median_us": 3.0 + 10 * i, "osc_reversals": 1 if i == 3 else 0,
                "osc_window_s": 200.0, "q_energy_tie_mvarh": 0.005,
                "pf_tv": 0.01 * i, "fallbacks": 0, "wall_s": 0.5,
            })
            if (run, s) == CMP_FAILED:
                for k in ("violation_integral_pus", "time_outside_s", "max_abs_dev_pu"):
                    row[k] = np.nan
                row.update({"status": "failed", "error": "power flow did not converge"})
            rows.append(row)
    return pd.DataFrame(rows)[list(CSV_COLUMNS)]


def synthetic_traces() -> pd.DataFrame:
    """``compare_traces.csv``: N18, the worst bus N25 and the tap, 1-s samples over 200 s."""
    t = np.arange(0.0, 201.0, 1.0)
    parts = []
    for run in CMP_RUNS:
        for i, s in enumerate(CMP_STRATEGIES):
            parts.append(pd.DataFrame({
                "run": run, "strategy": s, "t_s": t,
                "v_n18_pu": 1.1 + 0.01 * np.exp(-t / (20.0 + 10 * i)) - 0.002 * i,
                "worst_node": "N25", "v_worst_pu": 0.91 - 0.005 * np.sin(t / 30.0) + 0.002 * i,
                "tap_pos": np.where(t > 40 + 20 * i, -2, -3) if i >= 2 else np.full(t.size, -3),
            }))
    return pd.concat(parts, ignore_index=True)[list(TRACE_COLUMNS)]


def synthetic_compare_md(table: pd.DataFrame) -> str:
    lines = verdict(table).lines
    return "\n".join([
        "# mvmpc: the MPC against the DSO baselines", "",
        "Every strategy on the same benchmark plant and disturbances: exp1_7am, exp2_7am.", "",
        "Strategies:", "", *(f"- `{s}`: {CMP_LABELS[s]}" for s in CMP_STRATEGIES), "",
        "## Verdict (machine-generated)", "", *lines, "",
        "## Results", "", "Voltages assessed on all MV buses N02–N32.", "",
        "| strategy | run |", "|---|---|", "| no_control | exp1_7am |", "",
        "## Oscillation metric", "", "For each DG a strategy commands, count the reversals.", "",
    ])


@pytest.fixture(scope="module")
def compare_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder in the format ``mvmpc compare`` writes, synthetic, with every file."""
    out = tmp_path_factory.mktemp("compare")
    table = synthetic_compare_table()
    table.to_csv(out / "compare.csv", index=False, float_format="%.10g")
    (out / "compare.md").write_text(synthetic_compare_md(table), encoding="utf-8")
    synthetic_traces().to_csv(out / "compare_traces.csv", index=False, float_format="%.7g")
    v = verdict(table)
    info = {
        "started_utc": "2026-01-02T03:04:05+00:00", "finished_utc": "2026-01-02T03:14:05+00:00",
        "wall_s": 600.0, "versions": {"mvmpc": "0.1.0", "numpy": np.__version__},
        "quick": True, "hours": ["7am"], "model": "given", "local_dgs": ["DG4", "DG5"],
        "band_pu": [0.9, 1.1],
        "runs": [{"name": r, "experiment": j + 1, "hour": "7am", "duration_s": 200.0,
                  "worst_node": "N25",
                  "events": [{"type": "LoadScale", "t_s": 20.0, "load": "N32.2", "factor": 1.5}]}
                 for j, r in enumerate(CMP_RUNS)],
        "strategies": {s: {"label": CMP_LABELS[s], "class": "MPCController"
                           if s.startswith("mpc") else "NoControl",
                           "mpc": {"lam": 0.0 if s == "mpc_paper" else 1000.0,
                                   "prediction_horizon": 10} if s.startswith("mpc") else None}
                       for s in CMP_STRATEGIES},
        "verdict": v.as_dict(), "statement": "\n".join(v.lines),
    }
    (out / "compare.json").write_text(json.dumps(info, indent=2), encoding="utf-8")
    for r in CMP_RUNS:
        (out / f"kpis_{r}.png").write_bytes(PNG + b"\0" * 64)
    write_html_report(out)
    return out


@pytest.fixture(scope="module")
def compare_html(compare_dir: Path) -> str:
    return (compare_dir / HTML_FILE).read_text(encoding="utf-8")


def section(page: str, sid: str) -> str:
    return page.split(f'<section id="{sid}">', 1)[1].split("\n</section>", 1)[0]


def test_compare_report_is_self_contained_with_every_section_and_plot(compare_dir: Path,
                                                                      compare_html: str):
    assert_self_contained(compare_html)
    from plotly.offline import get_plotlyjs

    assert compare_html.count(get_plotlyjs()[:200]) == 1
    assert "<title>mvmpc: the MPC against the DSO baselines</title>" in compare_html
    for sid, title in COMPARE_SECTIONS.items():
        assert f'<section id="{sid}"><h2>{title}</h2>' in compare_html, title
        assert f'<a href="#{sid}">{title}</a>' in compare_html  # contents
    assert plot_div_ids(compare_html) == ["plot-kpi-bars",
                                          *(f"plot-traces-{r}" for r in CMP_RUNS)]
    assert '<pre id="js-errors"></pre>' in compare_html
    assert "network" not in COMPARE_SECTIONS and 'id="plot-network"' not in compare_html
    assert write_html_report(str(compare_dir)) == compare_dir / HTML_FILE


def test_compare_verdict_is_the_machine_generated_statement(compare_html: str):
    v = section(compare_html, "verdict")
    # mpc_exact beats every baseline, but one baseline run failed: the statement does not hold
    assert '<div class="verdict fails">' in v
    assert "<p>Best MPC variant" in v and "<strong>mpc_exact</strong>" in v
    assert "<p><strong>No</strong>: it is not true that mpc_exact beats" in v
    assert "<li>exp2_7am: qu_eu failed (power flow did not converge)</li>" in v
    assert "<h3>What was compared</h3>" in v
    assert "<li><code>mpc_paper</code>: paper MPC (λ = 0)</li>" in v


def test_compare_kpi_table_has_every_row_formatted_and_sortable(compare_html: str):
    kpis = section(compare_html, "kpis")
    table = re.search(r'<table class="sortable kpi compare">.*?</table>', kpis, re.S)
    assert table is not None
    rows = re.findall(r"<tr(?: class=failed)?><td", table.group(0))
    assert len(rows) == len(CMP_RUNS) * len(CMP_STRATEGIES)
    assert table.group(0).count("<tr class=failed>") == 1
    heads = re.findall(r"<th [^>]*>([^<]*)</th>", table.group(0))
    assert heads[:2] == ["strategy", "run"]
    assert "violation integral (p.u.·s)" in heads and "error" in heads
    # every numeric column of compare.csv that has a value (all of them here)
    assert len(heads) == len(CSV_COLUMNS)
    # numbers formatted, the raw value kept as the sort key
    ref = 0.0123456 * 5  # no_control, exp1_7am
    assert f'<td class="num" data-sort="{ref!r}">{ref:.4g}</td>' in table.group(0)
    assert '<td class="num" data-sort="">—</td>' in table.group(0)  # NaN (failed, slack)
    assert '<td title="paper MPC (λ = 0)">mpc_paper</td>' in table.group(0)
    assert '<a href="#traces-exp2_7am">exp2_7am</a>' in table.group(0)
    assert "Voltages assessed on all MV buses" in kpis  # the definitions of compare.md
    assert "<h3>Oscillation metric</h3>" in kpis
    assert "| strategy | run |" not in kpis  # the markdown table is replaced by the HTML one


def test_compare_bar_charts_and_traces(compare_html: str, plotly_figures):
    charts = plotly_figures(section(compare_html, "charts"))
    assert list(charts) == ["plot-kpi-bars"]
    bars = charts["plot-kpi-bars"]
    titles = [a["text"] for a in bars["layout"]["annotations"]]
    for _col, title, _spec in COMPARE_CHARTS:
        assert title in titles, title
    # one bar trace per strategy and KPI panel, grouped; the y axes switch linear/log
    n_bars = sum(tr["type"] == "bar" and "xaxis" in tr for tr in bars["data"])
    assert n_bars == len(CMP_STRATEGIES) * len(COMPARE_CHARTS)
    assert bars["layout"]["barmode"] == "group"
    buttons = [b for menu in bars["layout"]["updatemenus"] for b in menu["buttons"]]
    log = [b for b in buttons if b["label"] == "log"]
    assert log and any(arg.get("yaxis6.type") == "log" for b in log for arg in b["args"]
                       if isinstance(arg, dict))
    html_traces = section(compare_html, "traces")
    for r in CMP_RUNS:
        assert f'<section class="run" id="traces-{r}"><h3>{r}</h3>' in html_traces
    traces = plotly_figures(html_traces)
    assert list(traces) == [f"plot-traces-{r}" for r in CMP_RUNS]
    for fig in traces.values():
        titles = [a["text"] for a in fig["layout"]["annotations"]]
        for t in ("N18 voltage |V| (p.u.), all strategies",
                  "N25 voltage |V| (p.u.): the run's worst MV bus", "OLTC tap position"):
            assert sum(x.startswith(t) for x in titles) == 1, t
        # three panels per strategy (N18, N25, tap), plus a band legend entry
        n_scatter = sum(tr["type"] == "scatter" and "xaxis" in tr for tr in fig["data"])
        assert n_scatter == 3 * len(CMP_STRATEGIES) + 1


def test_compare_provenance(compare_html: str):
    prov = section(compare_html, "provenance")
    assert "2026-01-02T03:04:05+00:00" in prov and np.__version__ in prov
    assert "<th>DGs driven by the local laws</th><td>DG4, DG5</td>" in prov
    assert "LoadScale at 20 s: load=N32.2, factor=1.5" in prov
    assert "<th>mpc_exact</th><td>exact-penalty MPC (λ = 1000)</td>" in prov
    assert "&quot;lam&quot;: 1000.0" in prov and "<details><summary>settings" in prov
    files = section(compare_html, "files")
    assert '<a href="compare.csv">compare.csv</a>' in files
    assert '<a href="compare_traces.csv">' in files


def test_compare_folder_without_traces_json_or_markdown(compare_dir: Path, tmp_path: Path):
    # compare.csv and compare.md only (an older compare): static N18 overlays embedded
    old = tmp_path / "old"
    old.mkdir()
    for name in ("compare.csv", "compare.md"):
        shutil.copy(compare_dir / name, old / name)
    (old / "n18_exp1_7am.png").write_bytes(PNG + b"\0" * 64)
    page = write_html_report(old).read_text(encoding="utf-8")
    assert_self_contained(page)
    assert plot_div_ids(page) == ["plot-kpi-bars"]
    assert '<img class="static" alt="exp1_7am: N18, all strategies" src="data:image/png;base64,'\
        in page
    assert "No time series of exp2_7am in the folder." in page
    assert "compare.json is missing" in page and "compare_traces.csv is missing" in page
    assert "<strong>No</strong>: it is not true" in page
    # compare.csv and compare.json only: the verdict comes from compare.json
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("compare.csv", "compare.json"):
        shutil.copy(compare_dir / name, bare / name)
    page = write_html_report(bare).read_text(encoding="utf-8")
    assert "(from <code>compare.json</code>)" in page and "<p>Best MPC variant" in page
    assert "<title>mvmpc: the MPC against the DSO baselines</title>" in page


def test_compare_folder_errors(compare_dir: Path, tmp_path: Path):
    with pytest.raises(ValueError, match="instant_s"):
        write_html_report(compare_dir, instant_s=10.0)
    (tmp_path / "compare.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"compare\.csv.*'strategy'"):
        write_html_report(tmp_path)
    (tmp_path / "compare.csv").write_text("strategy,run\n")
    with pytest.raises(ValueError, match=r"compare\.csv: has no rows"):
        write_html_report(tmp_path)


def test_real_compare_folder_gets_its_report(tmp_path: Path):
    """`compare` itself saves the traces and compare.json and writes report.html at its end."""
    labels: list[str] = []
    res = compare(tmp_path, quick=True, strategies=["no_control"], figures=False,
                  progress=labels.append)
    assert labels[-2:] == ["report", "HTML report"]
    assert res["files"]["html"] == tmp_path / HTML_FILE
    traces = pd.read_csv(tmp_path / "compare_traces.csv")
    assert tuple(traces.columns) == TRACE_COLUMNS
    assert sorted(set(traces.run)) == sorted(CMP_RUNS) and set(traces.strategy) == {"no_control"}
    assert traces.groupby("run").size().min() >= 200  # 1-s samples over 200 s
    info = json.loads((tmp_path / "compare.json").read_text())
    assert info["strategies"]["no_control"]["class"] == "NoControl"
    assert info["strategies"]["no_control"]["config"] is not None
    assert [r["name"] for r in info["runs"]] == list(CMP_RUNS) and info["versions"]["mvmpc"]
    assert info["hours"] == ["7am"] and info["verdict"]["best_mpc"] is None
    page = (tmp_path / HTML_FILE).read_text(encoding="utf-8")
    assert_self_contained(page)
    # compare records the Pareto front in compare.json: its panel follows the bar charts
    assert plot_div_ids(page) == ["plot-kpi-bars", "plot-pareto",
                                  *(f"plot-traces-{r}" for r in CMP_RUNS)]
    assert "No MPC variant was run: nothing to assess." in page
    assert "N18 voltage |V| (p.u.), all strategies" in page


def test_compare_report_renders_in_headless_chromium(compare_dir: Path, tmp_path: Path,
                                                     chromium):
    header = "violation integral (p.u.·s)"
    probe = compare_dir / "report_probe.html"
    page = (compare_dir / HTML_FILE).read_text(encoding="utf-8")
    probe.write_text(page.replace("</body>", sort_probe(header, 2) + "</body>"),
                     encoding="utf-8")
    dom, err, shot = _dom_and_screenshot(chromium, tmp_path, probe,
                                         "compare_report_screenshot.png", 4000)
    errors = re.search(r'<pre id="js-errors"([^>]*)>(.*?)</pre>', dom, re.S)
    assert errors is not None
    assert 'data-count="0"' in errors.group(1), errors.group(2)[:2000]
    assert errors.group(2) == ""
    n_plots = 1 + len(CMP_RUNS)
    assert len(re.findall(r'class="plotly-graph-div js-plotly-plot"', dom)) == n_plots
    assert dom.count('class="main-svg"') >= n_plots
    # plotly drew the bars and the subplot titles of every figure
    assert dom.count('class="point"') >= len(CMP_STRATEGIES) * len(COMPARE_CHARTS)
    for text in ("violation integral (p.u.·s)", "DG reactive energy (Mvarh)",
                 "N18 voltage |V| (p.u.), all strategies", "OLTC tap position"):
        assert text in dom, text
    for title in COMPARE_SECTIONS.values():
        assert f"<h2>{title}</h2>" in dom, title
    assert "Uncaught" not in err
    # sorting by the violation integral: ascending, then descending; the failed row (no value)
    # stays last both times
    table = synthetic_compare_table()
    key = [f"{r.strategy}/{r.run}" for r in table.itertuples()]
    vi = table["violation_integral_pus"].to_numpy()
    ok = [i for i in np.argsort(vi, kind="stable") if np.isfinite(vi[i])]
    na = [i for i in range(len(vi)) if not np.isfinite(vi[i])]
    asc = ",".join(key[i] for i in ok + na)
    desc = ",".join(key[i] for i in ok[::-1] + na)
    sorted_rows = re.search(r'data-sorted="([^"]*)"', dom)
    assert sorted_rows is not None
    assert sorted_rows.group(1) == f"asc:{asc};desc:{desc}"
    assert shot.read_bytes()[:8] == PNG


def test_figure_dicts_are_valid_plotly_figures(repro_dir: Path, repro_html: str, plotly_figures):
    """The run figures and the diagram are written as unvalidated dicts (speed): plotly's own
    validation accepts every one and gives back the same figure."""
    import plotly.graph_objects as go
    import plotly.io as pio

    figs = plotly_figures(repro_html)
    assert set(figs) >= {"plot-network"} | {f"plot-{r}" for r in RUNS}
    for div, fig in figs.items():
        validated = go.Figure(fig)  # raises on an invalid property or value
        again = json.loads(pio.to_json(validated))
        assert again["data"] == fig["data"], div
        assert again["layout"] == fig["layout"], div
