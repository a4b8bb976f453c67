"""The HTML report: written, self-contained, with every section and plot; rendered in Chromium.

The unit tests run on a small synthetic reproduction folder (two runs, written here in the same
format as ``mvmpc reproduce``) and on a real ``mvmpc simulate`` folder (``examples/minimal.yaml``).
The browser test opens the synthetic report from disk in headless Chromium (skipped when no
``chromium`` binary is installed), checks in the rendered DOM that plotly drew every plot and that
no script error was recorded, and saves a screenshot to ``tests/artifacts/report_screenshot.png``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import struct
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mvmpc.network import control_setup
from mvmpc.report.html import (
    HTML_FILE,
    MAX_POINTS,
    SECTIONS,
    _change_points,
    _thin,
    markdown_to_html,
    write_html_report,
)
from mvmpc.report.kpis import run_kpis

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


def synthetic_frame(t_end: float = 300.0, tap_moves: bool = False) -> pd.DataFrame:
    """A closed-loop run in the recorder's format: every bus N01..N32, 8 DGs, 1-s samples."""
    t = np.arange(0.0, t_end + 1.0, 1.0)
    ctrl = t % 2 == 0
    d: dict[str, np.ndarray] = {"t_s": t}
    for k in range(1, 33):
        d[f"vm_pu:N{k:02d}"] = 1.0 + 0.003 * (k % 12) + 0.004 * np.exp(-t / 60.0)
    d["vm_pu:N18"] = 1.095 + 0.012 * np.exp(-t / 40.0)
    for k in range(1, 9):
        d[f"p_mw:DG{k}"] = np.full_like(t, 0.5 + 0.5 * k)
    for k in range(1, 9):
        d[f"q_mvar:DG{k}"] = -0.1 * k * (1.0 - np.exp(-t / 30.0)) if k >= 4 else np.zeros_like(t)
    for k in range(1, 9):
        pf = np.where(ctrl, 0.9 + 0.05 * np.cos(t / 50.0 + k), np.nan)
        d[f"pf_ref:DG{k}"] = pd.Series(pf).ffill().to_numpy() if k >= 4 else np.ones_like(t)
    d["tap_pos"] = np.where((t > 150) & tap_moves, -2, -3)
    d["eps1"] = np.where(ctrl, 0.0, np.nan)
    d["eps2"] = np.where(ctrl, np.maximum(0.0, d["vm_pu:N18"] - 1.1), np.nan)
    d["qp_status"] = np.where(ctrl, 0.0, np.nan)
    d["qp_time_s"] = np.where(ctrl, 2e-5, np.nan)
    d["step_time_s"] = np.full_like(t, 1e-4)
    for i, n in enumerate(SETUP.controlled_nodes):
        d[f"v_ref:{n}"] = np.full_like(t, 1.0 + 0.009 * i)
    return pd.DataFrame(d)


@pytest.fixture(scope="module")
def repro_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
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


def chromium_binary() -> str | None:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").is_file() else None


def run_chromium(binary: str, profile: Path, args: list[str], timeout_s: float = 90.0):
    cmd = [
        binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
        "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-extensions",
        "--hide-scrollbars", f"--user-data-dir={profile}", "--virtual-time-budget=10000", *args,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"chromium did not finish within {timeout_s} s: {' '.join(cmd)}")
    return proc.returncode, out.decode("utf-8", "replace"), err.decode("utf-8", "replace")


# clicks the "final tap" header twice and writes the run order after each click into <body>
SORT_PROBE = """<script>
(function () {
  var table = document.querySelector("table.sortable");
  var heads = Array.prototype.slice.call(table.querySelectorAll("thead th"));
  var col = heads.findIndex(function (h) { return h.textContent === "final tap"; });
  function order() {
    return Array.prototype.map.call(table.tBodies[0].rows,
                                    function (r) { return r.cells[0].textContent; }).join(",");
  }
  heads[col].click();
  var asc = order();
  heads[col].click();
  document.body.setAttribute("data-sorted", "asc:" + asc + ";desc:" + order());
})();
</script>"""


def test_report_renders_in_headless_chromium(repro_dir: Path, tmp_path: Path):
    binary = chromium_binary()
    if binary is None:
        pytest.skip("no chromium binary (apt-get install chromium) for the browser test")
    url = (repro_dir / HTML_FILE).resolve().as_uri()
    # a copy of the page with a probe at its end that sorts the KPI table by clicking headers
    probe = repro_dir / "report_probe.html"
    page = (repro_dir / HTML_FILE).read_text(encoding="utf-8")
    probe.write_text(page.replace("</body>", SORT_PROBE + "</body>"), encoding="utf-8")

    rc, dom, err = run_chromium(binary, tmp_path / "profile-dom",
                                ["--dump-dom", probe.resolve().as_uri()])
    probe.unlink()
    assert rc == 0, err[-2000:]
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

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / "report_screenshot.png"
    shot.unlink(missing_ok=True)
    rc, _out, err = run_chromium(binary, tmp_path / "profile-shot",
                                 [f"--screenshot={shot}", "--window-size=1400,3000", url])
    assert rc == 0, err[-2000:]
    data = shot.read_bytes()
    assert data[:8] == PNG
    width, height = struct.unpack(">II", data[16:24])
    assert (width, height) == (1400, 3000)
    assert len(data) > 50_000
    from PIL import Image

    with Image.open(shot) as im:
        colours = im.convert("RGB").resize((140, 300)).getcolors(maxcolors=1 << 16)
    assert colours is not None and len(colours) > 50  # drawn, not a blank page
