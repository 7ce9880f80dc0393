"""The report as a document to hand over (issue 24): the executive summary,
coverage naming every conductor of the corridor, north arrow and scale bar,
one plan-and-profile sheet per span and the sign-off block; printed through
headless Chromium, the pages are checked with poppler's pdftotext."""
from __future__ import annotations

import html
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from clearance_engine.audit.rejudge import rule_columns
from clearance_engine.audit.store import FindingsStore, RunManifest
from clearance_engine.cli import main
from clearance_engine.geo.corridor import load_corridor
from clearance_engine.judging.judge import decide_status
from clearance_engine.records import FrameJudgement
from clearance_engine.rules import load_ruleset

sys.path.insert(0, str(Path(__file__).parent))
from test_audit_review import CORRIDOR, TRACK, build_flight_store  # noqa: E402

pytest.importorskip("matplotlib")
pytest.importorskip("jinja2")
from clearance_engine.audit import report  # noqa: E402
from clearance_engine.audit.register import coverage_rows, refly_rows, register_rows  # noqa: E402

CHROMIUM = report.find_chromium()
T23_CHAINAGE = 50.5 + np.arange(40.0)     # span T2-T3, conductor 1A: ground 12 m below, all safe
T23_TS = 1_765_000_010_000_000_000


def _add_t23_run(path: Path) -> None:
    """A second run that judged 40 m of conductor 1A of span T2-T3 (safe)."""
    corridor = load_corridor(CORRIDOR)
    ruleset = load_ruleset("gb50545", 220, "rs2022-220kv")
    with FindingsStore(path) as store:
        run = store.open_run(RunManifest.for_ruleset(
            ruleset, plugins=[("test", "1")], corridor_line_id=corridor.line_id, corridor_path=str(CORRIDOR),
            corridor_sha256="c" * 64, local_crs=corridor.crs_local, software_version="0.1.0"), run_key="flight-2")
        pts = corridor.conductor("1A", "T2-T3").points_world(T23_CHAINAGE)
        n = len(pts)
        cls = np.full(n, "other", dtype=object)
        clear = np.full(n, 12.0)
        thr, mar, mv = rule_columns(ruleset, cls, np.full(n, "non_residential", dtype=object))
        store.write_frame(run, FrameJudgement(
            frame_ts=T23_TS, points_world=pts, conductor_id=np.full(n, "1A", dtype=object),
            span_id=np.full(n, "T2-T3", dtype=object), chainage_m=T23_CHAINAGE, ground_alt_m=pts[:, 2] - clear,
            ground_class=cls, clearance_m=clear, threshold_m=thr, margin_m=mar, observed_depth_m=clear.copy(),
            status=decide_status(clear, thr, mar, clear, mv), rules_id=ruleset.id), [])
        store.end_run(run, "completed")


@pytest.fixture(scope="module")
def two_spans(tmp_path_factory) -> Path:
    """The shared flight store (T1-T2, one violation track) plus a run over T2-T3."""
    path = tmp_path_factory.mktemp("sheets") / "flight.sqlite"
    build_flight_store(path).close()
    _add_t23_run(path)
    return path


@pytest.fixture(scope="module")
def report_html(two_spans) -> str:
    out = two_spans.with_name("report.html")
    res = CliRunner().invoke(main, ["audit", "report", str(two_spans), "--out", str(out),
                                    "--inspector", "Ana <Inspector>", "--reviewer", "R. Reviewer"],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out.read_text(encoding="utf-8")


def _section(text: str, start: str, end: str = "</section>") -> str:
    i = text.index(start)
    return text[i:text.index(end, i)]


def _cells(row_html: str) -> list[str]:
    return [html.unescape(re.sub(r"<[^>]+>", "", c)).strip()
            for c in re.findall(r"<t[dh][^>]*>(.*?)</t[dh]>", row_html, re.S)]


def _rows(table_html: str) -> list[list[str]]:
    body = table_html.split("<tbody>", 1)[-1]
    return [_cells(r) for r in re.findall(r"<tr[^>]*>(.*?)</tr>", body, re.S)]


# --- HTML structure ------------------------------------------------------------------------

def test_sections_summary_first_sheets_then_signoff_last(report_html):
    ids = ["exec-summary", "summary", "violations", "fall-in", "plan", "spans", "sheet-T1-T2", "sheet-T2-T3",
           "reviews", "manifest", "sign-off"]
    at = [report_html.index(f"id='{i}'") for i in ids]
    assert at == sorted(at)
    assert report_html.count("<section class='sheet'") == 2      # one sheet per measured span


def test_executive_summary_figures(report_html, two_spans):
    corridor = load_corridor(CORRIDOR)
    summ = _section(report_html, "<section class='exec-summary'")
    with FindingsStore(two_spans, readonly=True) as s:
        cov = coverage_rows(s, corridor)
        reg = {r["track_id"]: r for r in register_rows(s, corridor)}
    judged = sum(c["judged_m"] for c in cov)
    total = sum(c["extent_to_m"] - c["extent_from_m"] for c in cov)
    assert len(cov) == len(corridor.conductors) == 18
    facts = {r[0]: r[1] for r in _rows(_section(summ, "<table id='exec-table'>", "</table>"))}
    assert facts["line"] == corridor.line_id
    assert facts["flight date(s) (UTC)"] == "2025-12-06"
    assert facts["spans inspected"].startswith("2 of 3 judged") and facts["spans inspected"].endswith("T3-T4")
    assert facts["judged coverage"].startswith(f"{judged:.1f} m of {total:.1f} m of conductor ({judged / total:.1%})")
    assert "18 conductors of the corridor model, 15 not inspected" in facts["judged coverage"]
    assert judged == pytest.approx(45.0 + 50.0 + 40.0)   # 1C, 2C of T1-T2 and 1A of T2-T3
    assert facts["re-fly stretches"] == str(len(refly_rows(cov)))
    with FindingsStore(two_spans, readonly=True) as s:
        ms = s.measurements()
    def km(keep):
        return len({(m["span_id"], np.floor(m["chainage_m"])) for m in ms if keep(m)}) / 1000
    flown, judged_km = km(lambda m: True), km(lambda m: m["status"] != "unverified")
    assert 0.040 <= judged_km <= flown          # T2-T3's 40 m judged, all of it
    assert facts["line flown / judged"].startswith(f"{flown:.3f} km flown (measured on any conductor), "
                                                   f"{judged_km:.3f} km judged")
    worst = _rows(_section(summ, "class=\"exec-worst\"", "</table>"))
    r = reg[TRACK]
    assert worst == [[TRACK, "T1-T2", r["nearest_tower"], f"{r['tower_distance_m']:.1f}", f"{r['clearance_m']:.2f}",
                      f"{r['required_m']:.2f}", f"{r['deficit_m']:.2f}", "-"]]
    assert r["nearest_tower"] == "T1"
    status = _rows(_section(summ, "class=\"exec-status\"", "</table>"))[0]
    assert status[:4] == ["30", "15", "280", "75"]        # T2-T3's 40 safe measurements added


def test_coverage_names_every_conductor(report_html):
    corridor = load_corridor(CORRIDOR)
    measured = {("T1-T2", "1C"), ("T1-T2", "2C"), ("T2-T3", "1A")}
    for span in corridor.spans:
        div = _section(report_html, f"<div class='span-section' id='span-{span.id}'>", "</div>")
        rows = {r[0]: r for r in _rows(_section(div, 'class="coverage-table"', "</table>"))}
        assert set(rows) == {c.id for c in corridor.conductors if c.span_id == span.id}, span.id
        for cid, row in rows.items():
            if (span.id, cid) in measured:
                assert row[-1] == "measured" and row[-2] != "0%"
            else:   # never "not applicable": not inspected, 0 %, the whole span a re-fly
                assert row[-1].startswith("not inspected") and row[-2] == "0%" and row[3] == "0.0"
        refly = _rows(_section(div, 'class="refly-table"', "</table>"))
        assert {r[0] for r in refly if r[-1] == "not inspected"} == {c for c in rows if (span.id, c) not in measured}
    assert "not applicable" not in report_html


def test_signoff_block_names_and_blank_lines(report_html, two_spans):
    rows = _rows(_section(report_html, "<section class='signoff'"))
    assert rows == [["inspector", "Ana <Inspector>", "", ""], ["reviewer", "R. Reviewer", "", ""]]
    assert "Ana &lt;Inspector&gt;" in report_html                 # autoescaped
    with FindingsStore(two_spans, readonly=True) as s:
        blank = report.build_report(s)
    assert _rows(_section(blank, "<section class='signoff'")) == [["inspector", "", "", ""], ["reviewer", "", "", ""]]


# --- plots -----------------------------------------------------------------------------------

def _store_rows(db):
    with FindingsStore(db, readonly=True) as s:
        return s.measurements(), s.tracks()


def test_plan_view_has_a_north_arrow_and_a_scale_bar(two_spans):
    rows, tracks = _store_rows(two_spans)
    fig = report.plan_figure(rows, tracks, load_corridor(CORRIDOR))
    assert len(fig.axes) == 2          # the corridor and the measured stretch
    for ax in fig.axes:
        (arrow,) = [c for c in ax.get_children() if c.get_gid() == "north-arrow"]
        assert arrow.get_text() == "N"
        # points up: grid north is world +y, the plot's y axis
        assert arrow.xy[0] == arrow.xyann[0] and arrow.xy[1] > arrow.xyann[1]
        (bar,) = [c for c in ax.get_children() if c.get_gid() == "scale-bar"]
        label = bar.txt_label.get_text()
        length = float(label.removesuffix(" m"))
        width = abs(np.diff(ax.get_xlim())[0])
        assert width / 10 <= length <= width / 2.5, (label, width)
        assert f"{length:g}"[0] in "125"


@pytest.mark.parametrize("span_m, bar_m", [(1000.0, 200.0), (60.0, 10.0), (7.3, 1.0), (0.9, 0.1), (3000, 500)])
def test_scale_bar_lengths_are_round(span_m, bar_m):
    assert report._nice_length(span_m) == pytest.approx(bar_m)


def test_sheet_plan_and_profile_share_the_chainage_axis(two_spans):
    rows, tracks = _store_rows(two_spans)
    corridor = load_corridor(CORRIDOR)
    span = corridor.span("T1-T2")
    rows = [m for m in rows if m["span_id"] == "T1-T2"]
    fig = report.span_sheet_figure("T1-T2", rows, tracks, corridor)
    plan, prof = fig.axes
    assert plan.get_xlim() == prof.get_xlim()
    lo, hi = plan.get_xlim()
    assert lo < 0.0 and hi > span.length_m and hi - lo < 1.05 * span.length_m
    assert "chainage" in prof.get_xlabel()
    # the plan strip: measured points of 1C and 2C sit on their design offsets from the span axis
    off = np.concatenate([c.get_offsets()[:, 1] for c in plan.collections if len(c.get_offsets()) > 10])
    design = {round(float(report._lateral(corridor.conductor(c, "T1-T2").points_world([130.0])[:, :2],
                                          np.asarray(span.line.coords[0]), span.direction)[0]), 3)
              for c in ("1C", "2C")}
    assert set(np.round(off, 3)) <= design
    # the profile's required-distance line: lowest conductor point minus its rule distance, per metre
    (req,) = [ln for ln in prof.get_lines() if "required distance" in (ln.get_label() or "")]
    x, y = req.get_data()
    at = [m for m in rows if 130.0 <= m["chainage_m"] < 131.0 and m["threshold_m"] == m["threshold_m"]]
    assert y[np.searchsorted(x, 130.5)] == pytest.approx(min(m["z"] - m["threshold_m"] for m in at))


def test_sheet_without_a_corridor_uses_the_measured_axis(two_spans):
    rows, tracks = _store_rows(two_spans)
    rows = [m for m in rows if m["span_id"] == "T1-T2"]
    fig = report.span_sheet_figure("T1-T2", rows, tracks, None)
    plan, prof = fig.axes
    assert plan.get_xlim() == prof.get_xlim()
    lo, hi = plan.get_xlim()
    assert lo < 100.5 and hi > 159.5 and hi - lo < 62.0          # the measured chainage range
    # the principal axis of the measured points: 1C and 2C keep their design separation
    corridor = load_corridor(CORRIDOR)
    span = corridor.span("T1-T2")
    origin, u = report._span_frame(None, rows)
    assert abs(float(u @ span.direction)) == pytest.approx(1.0, abs=1e-9)
    got = {c: np.median(report._lateral([(m["x"], m["y"]) for m in rows if m["conductor_id"] == c], origin, u))
           for c in ("1C", "2C")}
    want = {c: report._lateral(corridor.conductor(c, "T1-T2").points_world([130.0])[:, :2],
                               np.asarray(span.line.coords[0]), span.direction)[0] for c in ("1C", "2C")}
    assert got["1C"] - got["2C"] == pytest.approx(want["1C"] - want["2C"], abs=0.01)
    # chainage along the fitted axis is the stored chainage
    ch = [(np.array([m["x"], m["y"]]) - origin) @ u - m["chainage_m"] for m in rows]
    assert np.abs(ch).max() < 0.01


# --- printed ---------------------------------------------------------------------------------

@pytest.mark.skipif(CHROMIUM is None or shutil.which("pdftotext") is None,
                    reason="needs chromium and poppler-utils' pdftotext (.ci/run installs chromium)")
def test_pdf_summary_page_and_one_page_per_sheet(two_spans, tmp_path):
    out = tmp_path / "r.html"
    res = CliRunner().invoke(main, ["audit", "report", str(two_spans), "--out", str(out), "--pdf"],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    pages = subprocess.run(["pdftotext", "-layout", str(out.with_suffix(".pdf")), "-"], capture_output=True,
                           text=True, timeout=60, check=True).stdout.split("\f")
    pages = [p for p in pages if p.strip()]
    assert "Executive summary" in pages[0] and "Worst violations" in pages[0]
    assert "Flight and rules" not in pages[0]                    # the summary is a page of its own
    sheets = {sid: [i for i, p in enumerate(pages) if f"Plan and profile: span {sid}" in p]
              for sid in ("T1-T2", "T2-T3")}
    assert all(len(v) == 1 for v in sheets.values()), sheets
    for sid, (i,) in sheets.items():
        # a page of its own: nothing of another section, and the next page starts elsewhere
        assert not re.search(r"Review states|Span T\d-T\d\n|Plan and profile: span (?!" + sid + ")", pages[i])
    assert "Sign-off" in pages[-1] and "inspector" in pages[-1]
