"""calibration.html: what the page says, read back from its HTML (and, in headless Chromium,
that it renders offline with every figure and every fitted name)."""

from __future__ import annotations

import dataclasses
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from test_viz import browser, page  # noqa: F401  (the viewer tests' Chromium fixtures)

from robokin.calibration.pipeline import calibrate
from robokin.calibration.report.html import report_html
from robokin.calibration.result import CalibrationResult, Candidate, Selection
from robokin.calibration.simulation import simulate
from robokin.cli import main
from robokin.model.tables import load_table
from robokin.urdf.arm import load_urdf_arm
from robokin.urdf.write import to_urdf

ROOT = Path(__file__).resolve().parents[1]
HOSTILE = '<script>alert("x")</script>'


class _Page(HTMLParser):
    """The page's elements as (tag, attributes) in document order, and its text."""

    def __init__(self, text: str) -> None:
        super().__init__(convert_charrefs=True)
        self.elements: list[tuple[str, dict[str, str | None]]] = []
        self.text: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.elements.append((tag, dict(attrs)))

    def handle_data(self, data: str) -> None:
        self.text.append(data)

    def all(self, tag: str, **attrs: str) -> list[dict[str, str | None]]:
        return [a for t, a in self.elements if t == tag
                and all(a.get(k) == v for k, v in attrs.items())]  # fmt: skip


@pytest.fixture(scope="module")
def anthropomorphic() -> CalibrationResult:
    table = load_table("anthropomorphic")
    truth = {"l1": 1.9956, "l2": 1.9949, "l3": 2.0034}
    return calibrate(table, simulate(table, 500, 0.0267, truth, seed=7))


def _selection() -> Selection:
    return Selection(folds=5, seed=3, chosen=1, candidates=(
        Candidate("world,marker", ("world", "marker"), False, 12, 2.0e-3, 2.4e-3),
        Candidate("+offsets", ("offsets", "world", "marker"), False, 15, 0.9e-3, 1.1e-3),
        Candidate("+offsets, prior", ("offsets", "world", "marker"), True, 15, 0.95e-3, 1.3e-3),
        Candidate("+placement", ("placement",), False, 0, float("nan"), float("nan"),
                  note="too few poses"),
    ))  # fmt: skip


def test_every_fitted_name_has_a_row_with_its_values_in_units(anthropomorphic) -> None:
    text = report_html(anthropomorphic)
    parsed = _Page(text)
    rows = [a["data-name"] for a in parsed.all("tr") if "data-name" in a]
    assert rows == [p.name for p in anthropomorphic.params] == ["l1", "l2", "l3"]
    # l1 … l3 are lengths (used in a and d): the estimate in m, the 95 % half-width in mm
    for p in anthropomorphic.params:
        half_mm = (p.ci95[1] - p.ci95[0]) / 2 * 1e3
        row = re.search(rf'<tr data-name="{p.name}">(.*?)</tr>', text).group(1)
        cells = re.findall(r"<td>(.*?)</td>", row)
        assert cells[1] == f"{p.estimate:.6f} m"
        assert cells[2].endswith(" mm") and float(cells[2][:-3]) == pytest.approx(half_mm, 5e-3)
        assert cells[5] == "–"  # no prior
    summary = " ".join(parsed.text)
    assert f"{anthropomorphic.n_samples} read, {anthropomorphic.n_fit} fitted" in summary
    rms_before = np.sqrt(anthropomorphic.mse_before) * 1e3
    assert f"{rms_before:.3g} mm →" in summary
    assert "Model chosen" not in summary  # no selection: no candidates, no fourth figure
    assert text.count("<svg") == 3


def test_the_correlation_cells_are_the_results_matrix(anthropomorphic) -> None:
    text = report_html(anthropomorphic)
    parsed = _Page(text)
    cells = parsed.all("rect", **{"class": "cell"})
    p = len(anthropomorphic.params)
    values = np.array([float(c["data-r"]) for c in cells]).reshape(p, p)  # row by row
    np.testing.assert_allclose(values, anthropomorphic.correlation, atol=1e-4)
    # each cell's tooltip names its row and column parameters, with the value
    names = [q.name for q in anthropomorphic.params]
    tips = re.findall(r'<rect class="cell"[^>]*><title>(\S+) / (\S+): (\S+)</title>', text)
    assert [(a, b) for a, b, _ in tips] == [(a, b) for a in names for b in names]
    np.testing.assert_allclose([float(r) for *_, r in tips], values.ravel(), atol=1e-3)
    # the row labels, in the order of the rows
    svg = re.findall(r"<svg.*?</svg>", text, re.S)[2]
    labels = re.findall(r'text-anchor="end" style="font-size:11px">([^<]+)</text>', svg)
    assert labels == names
    # the colour follows the value: the diagonal (+1) the deepest red, near 0 near white
    colours = np.array([[int(c["fill"][k : k + 2], 16) for k in (1, 3, 5)] for c in cells])
    redness = (colours[:, 0] - colours[:, 2]).reshape(p, p)
    assert np.all(np.diag(redness) == redness.max())
    small = np.abs(anthropomorphic.correlation) < 0.05
    assert np.all(colours.reshape(p, p, 3)[small].min(axis=1) > 230)


def test_hostile_names_from_a_urdf_are_escaped(tmp_path: Path) -> None:
    """A joint named like markup is shown as text: nothing in the page can run or load."""
    urdf = to_urdf(load_table("prp")).replace('"joint2"', '"&lt;script&gt;alert(&quot;x&quot;)'
                                              '&lt;/script&gt;"')  # fmt: skip
    path = tmp_path / "hostile.urdf"
    path.write_text(urdf)
    arm = load_urdf_arm(path)
    assert HOSTILE in arm.joint_names
    result = calibrate(arm, simulate(arm, 60, 1e-4, seed=2), params=["offsets"])
    result = dataclasses.replace(result, arm=HOSTILE)
    text = report_html(result)
    assert "<script" not in text.lower()
    assert text.count("&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;") >= 4  # h1, row, map
    parsed = _Page(text)
    assert f"{HOSTILE}.offset" in [a.get("data-name") for a in parsed.all("tr")]
    assert f"Calibration of {HOSTILE}" in parsed.text  # the title, as text
    # the URDF's joints: joint1 and joint3 slide (m, ± in mm), the hostile one turns (rad, mrad)
    units = {}
    for row in re.findall(r'<tr data-name="([^"]+)">(.*?)</tr>', text):
        cells = re.findall(r"<td>(.*?)</td>", row[1])
        units[row[0]] = (cells[1].split()[-1], cells[2].split()[-1])
    assert units["joint1.offset"] == units["joint3.offset"] == ("m", "mm")
    assert units["&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;.offset"] == ("rad", "mrad")


def test_a_parameter_of_no_one_unit_is_shown_as_a_plain_number(tmp_path: Path) -> None:
    """prp's l1 is in a joint's a (a length) and its theta (an angle): no unit is right."""
    prp = load_table("prp")
    result = calibrate(prp, simulate(prp, 200, 1e-3, {"l1": 0.31}, seed=3))
    text = report_html(result)
    rows = dict(re.findall(r'<tr data-name="([^"]+)">(.*?)</tr>', text))
    l1 = re.findall(r"<td>(.*?)</td>", rows["l1"])
    estimate = next(p.estimate for p in result.params if p.name == "l1")
    assert l1[1] == f"{estimate:.6f}" and not l1[2].endswith("m")
    l3 = re.findall(r"<td>(.*?)</td>", rows["l3"])  # d of joint 2: a length
    assert l3[1].endswith(" m") and l3[2].endswith(" mm")


def test_the_page_loads_nothing_and_stays_small(anthropomorphic) -> None:
    text = report_html(anthropomorphic)
    assert len(text.encode()) < 300_000
    lowered = text.lower()
    for needle in ("http:", "https:", "src=", "href=", "url(", "@import", "<link", "<script",
                   "<img", "<iframe", "<object"):  # fmt: skip
        assert needle not in lowered, needle
    policy = _Page(text).all("meta", **{"http-equiv": "Content-Security-Policy"})
    assert policy and "default-src 'none'" in policy[0]["content"]


def test_a_large_calibration_is_aggregated_and_says_so() -> None:
    table = load_table("anthropomorphic")
    result = calibrate(table, simulate(table, 100_000, 0.0267, seed=5))
    text = report_html(result)
    assert len(text.encode()) < 300_000
    assert "each dot is the largest error of a run" in text
    assert "largest 3-D error of each 100 consecutive samples" in text
    # one dot per run: the dots' path has 1000 points per series
    paths = [a["d"] for a in _Page(text).all("path", **{"class": "series"})]
    assert [p.count("h0") for p in paths[:2]] == [1000, 1000]


def test_the_candidates_and_the_prior_are_shown(anthropomorphic) -> None:
    result = dataclasses.replace(anthropomorphic, selection=_selection(),
                                 prior={"length": 1e-3, "angle": 2e-3})  # fmt: skip
    text = report_html(result)
    parsed = _Page(text)
    assert text.count("<svg") == 4
    chosen = re.findall(r'<tr class="chosen">(.*?)</tr>', text)
    assert len(chosen) == 1 and "+offsets (chosen)" in chosen[0] and "1.1 mm" in chosen[0]
    assert "too few poses" in text and "not fitted: too few poses" in text  # the NaN candidate
    # the bars: cross-validated (orange) and fit (grey) widths in proportion to the RMS
    svg = re.findall(r"<svg.*?</svg>", text, re.S)[3]
    bars = [float(w) for w in re.findall(r'width="([\d.]+)" height="11.0" fill="#d9531e"', svg)]
    assert len(bars) == 3
    np.testing.assert_allclose(np.array(bars) / bars[0], [1, 1.1 / 2.4, 1.3 / 2.4], atol=0.01)
    # the prior's tolerance beside each model parameter (l1 … l3 are lengths: 1 mm)
    tolerances = [re.findall(r"<td>(.*?)</td>", row)[5] for row in
                  re.findall(r'<tr data-name="l\d">(.*?)</tr>', text)]  # fmt: skip
    assert tolerances == ["1 mm"] * 3
    assert "tolerance 1 mm for lengths, 2 mrad for angles" in " ".join(parsed.text)


def test_robokin_calibrate_writes_the_page_and_the_readme_lists_it(tmp_path, capsys) -> None:
    out = tmp_path / "out"
    status = main(["calibrate", "anthropomorphic", str(ROOT / "data/measurements.csv"),
                   "--out-dir", str(out)])  # fmt: skip
    assert status == 0
    assert str(out / "calibration.html") in capsys.readouterr().out.splitlines()[-1]
    parsed = _Page((out / "calibration.html").read_text())
    assert [a.get("data-name") for a in parsed.all("tr") if "data-name" in a] == ["l1", "l2", "l3"]
    readme = (ROOT / "README.md").read_text()
    assert "| `calibration.html` |" in readme


def test_the_page_renders_offline_in_chromium(tmp_path: Path, page, capsys) -> None:  # noqa: F811
    out = tmp_path / "out"
    assert main(["calibrate", "anthropomorphic", str(ROOT / "data/measurements.csv"),
                 "--out-dir", str(out)]) == 0  # fmt: skip
    capsys.readouterr()
    page.goto((out / "calibration.html").as_uri())
    page.settle()
    sizes = page.evaluate(
        "Array.from(document.querySelectorAll('figure svg'))"
        ".map(s => { const r = s.getBoundingClientRect(); return [r.width, r.height]; })"
    )
    assert len(sizes) == 3 and all(w > 100 and h > 100 for w, h in sizes), sizes
    # the figures' marks are laid out, not only their boxes (dots, bars, cells)
    drawn = page.evaluate(
        "Array.from(document.querySelectorAll('path.series, rect.cell'))"
        ".filter(e => { const b = e.getBBox(); return b.width > 0 && b.height > 0; }).length"
    )
    assert drawn >= 2 + 6 + 9
    names = page.evaluate(
        "Array.from(document.querySelectorAll('table.parameters tr[data-name]'))"
        ".map(r => r.cells[0].textContent)"
    )
    assert names == ["l1", "l2", "l3"]
    assert page.evaluate("document.title") == "Calibration of anthropomorphic"
    # everything came from the file itself: no request left the page
    assert all(url.startswith("file:") for url in page.requests()), page.requests()


def test_outlying_residuals_are_left_out_of_the_histograms_and_counted() -> None:
    table = load_table("anthropomorphic")
    # sub-millimetre noise and a few gross outliers: the range is clipped, and the page says
    m = simulate(table, 1000, 0.00002, {"l2": 2.00005}, seed=3, outliers=0.002,
                 outlier_size=0.0005)  # fmt: skip
    result = calibrate(table, m, loss="huber")
    text = report_html(result)
    found = re.search(r"; (\d+) residuals beyond ±([\d.]+) µm not shown", text)
    assert found is not None
    count, edge = int(found.group(1)), float(found.group(2)) * 1e-6
    components = np.abs(np.concatenate([result.residuals_before, result.residuals_after]))
    assert 2 <= count < 0.01 * components.size  # the outliers, not the bulk
    assert np.sum(components > edge * 1.001) <= count <= np.sum(components > edge * 0.999)


def test_the_summary_counts_poses_and_says_how_the_errors_were_computed(anthropomorphic):
    plain = " ".join(_Page(report_html(anthropomorphic)).text)
    assert anthropomorphic.n_poses == 500 and "500 distinct poses among the samples read" in plain
    assert "repeat a pose" not in plain and "from the rows (each sample independent)" in plain
    repeated = dataclasses.replace(anthropomorphic, n_poses=50, std_error_method="poses")
    text = " ".join(_Page(report_html(repeated)).text)
    assert "50 distinct poses among the samples read (450 samples repeat a pose)" in text
    assert "from the poses (their repeats share a model error)" in text


def test_the_pages_escape_is_htmls() -> None:
    """svg.escape replaces what html.escape(quote=True) replaces, and nothing else."""
    import html

    from robokin.calibration.report.svg import escape

    rng = np.random.default_rng(4)
    alphabet = [*"ab&<>\"' é\u2028;#x27amp", "&amp;", "<script>"]
    for _ in range(2000):
        text = "".join(rng.choice(alphabet, int(rng.integers(0, 12))))
        assert escape(text) == html.escape(text, quote=True)
