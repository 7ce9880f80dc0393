"""The HTML inspection report: its data (summary, coverage, re-fly list), its
self-containment, and a real browser (headless Chromium) rendering it."""
from __future__ import annotations

import html
import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from clearance_engine.audit.store import FindingsStore
from clearance_engine.cli import main
from clearance_engine.errors import ClearanceError
from clearance_engine.geo.corridor import load_corridor

sys.path.insert(0, str(Path(__file__).parent))
from test_audit_review import CORRIDOR, TRACK, build_flight_store  # noqa: E402

pytest.importorskip("matplotlib")
from clearance_engine.audit import report  # noqa: E402

CHROMIUM = report.find_chromium()
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed "
                                    "(Debian package chromium; .ci/run installs it)")


@pytest.fixture(scope="module")
def reviewed_db(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("report") / "flight.sqlite"
    s = build_flight_store(path)
    s.set_review("violation", TRACK, "accepted", "crew confirmed <poplar>")
    s.set_review("measurement", s.measurements(status="warning")[0]["measurement_id"], "rejected",
                 "reflection")
    s.close()
    return path


@pytest.fixture(scope="module")
def report_html(reviewed_db) -> Path:
    out = reviewed_db.with_name("report.html")
    res = CliRunner().invoke(main, ["audit", "report", str(reviewed_db), "--out", str(out)],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out


# --- data -----------------------------------------------------------------------------

def _by_conductor(rows):
    return {(r["span_id"], r["conductor_id"]): r for r in rows}


def test_coverage_and_refly_list_with_the_corridor(reviewed_db):
    corridor = load_corridor(CORRIDOR)
    length = corridor.span("T1-T2").length_m
    with FindingsStore(reviewed_db, create=False) as s:
        cov = _by_conductor(report.coverage(s, corridor=corridor))
    c1, c2 = cov[("T1-T2", "1C")], cov[("T1-T2", "2C")]
    assert c1["extent_m"] == (0.0, length)
    assert (c1["judged_m"], c1["unverified_m"]) == (45.0, 15.0)
    assert c1["unobserved_m"] == pytest.approx(length - 60.0)
    assert [(r["from_m"], r["to_m"]) for r in c1["refly"]] == [(0.0, 100.0), (145.0, length)]
    assert c1["refly"][1]["unverified_m"] == 15.0
    assert c1["refly"][1]["unobserved_m"] == pytest.approx(length - 160.0)
    assert (c2["judged_m"], c2["unverified_m"]) == (50.0, 10.0)
    assert [(r["from_m"], r["to_m"]) for r in c2["refly"]] == [(0.0, 100.0), (150.0, length)]
    assert c2["judged_fraction"] == pytest.approx(50.0 / length)
    # Spans not flown at all are one unobserved stretch each.
    for sid in ("T2-T3", "T3-T4"):
        row = cov[(sid, None)]
        assert row["judged_m"] == 0 and len(row["refly"]) == 1
        assert row["refly"][0]["unobserved_m"] == pytest.approx(corridor.span(sid).length_m)


def test_coverage_without_corridor_uses_the_measured_extent(reviewed_db):
    with FindingsStore(reviewed_db, create=False) as s:
        cov = _by_conductor(report.coverage(s, bin_m=5.0))
        assert set(cov) == {("T1-T2", "1C"), ("T1-T2", "2C")}
        assert cov[("T1-T2", "1C")]["extent_m"] == (100.0, 160.0)
        assert [(r["from_m"], r["to_m"], r["unobserved_m"]) for r in cov[("T1-T2", "1C")]["refly"]] \
            == [(145.0, 160.0, 0.0)]
        assert [(r["from_m"], r["to_m"]) for r in cov[("T1-T2", "2C")]["refly"]] == [(150.0, 160.0)]
        with pytest.raises(ClearanceError, match="bin"):
            report.coverage(s, bin_m=0)


def test_severity_orders_worst_first_unknown_last():
    nan = float("nan")
    tracks = [{"id": "a", "min_clearance_m": 3.0, "threshold_m": 3.5},
              {"id": "b", "min_clearance_m": nan, "threshold_m": 6.0},
              {"id": "c", "min_clearance_m": 1.0, "threshold_m": 6.0}]
    assert [t["id"] for t in sorted(tracks, key=report.severity)] == ["c", "a", "b"]


# --- the HTML ---------------------------------------------------------------------------

def test_report_is_self_contained_and_complete(report_html, reviewed_db):
    text = report_html.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    for external in ("http://", "https://", "<script", "<link", "@import", "url("):
        assert external not in text, external
    srcs = re.findall(r"src='([^']*)'", text)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    # 1 plan view + 1 span profile + 1 evidence thumbnail + 1 plan-and-profile sheet.
    assert len(srcs) == 4
    with FindingsStore(reviewed_db, create=False) as s:
        m = s.manifest(1)
    for needle in (m.rules_id, m.rules_sha256, "gb50545", "rs2022-220kv", "220",
                   m.corridor_line_id, "Re-fly list", "sketch of the stored measurement geometry", "flight-1",
                   "audit-test", "id='no-wind-swing'"):
        assert needle in text, needle
    assert text.count('class="violation-row accepted"') == 1
    assert html.escape("crew confirmed <poplar>") in text and "<poplar>" not in text
    assert "reflection" in text and "superseded" not in text


def test_report_of_an_empty_store(tmp_path):
    FindingsStore(tmp_path / "e.sqlite").close()
    with FindingsStore(tmp_path / "e.sqlite", create=False) as s:
        text = report.build_report(s)
    assert "No violation tracks" in text and "No reviews recorded" in text


def test_pdf_without_chromium_is_a_user_error(reviewed_db, tmp_path, monkeypatch):
    monkeypatch.setenv("CLEARANCE_CHROMIUM", str(tmp_path / "no-such-browser"))
    res = CliRunner().invoke(main, ["audit", "report", str(reviewed_db), "--out",
                                    str(tmp_path / "r.html"), "--pdf"], catch_exceptions=False)
    assert res.exit_code == 2 and "Chromium" in res.output
    assert not (tmp_path / "r.html").exists()


def test_core_imports_no_plot_or_gis_library():
    code = ("import sys, clearance_engine.audit.report, clearance_engine.audit.export, clearance_engine.audit.rejudge, "
            "clearance_engine.cli; bad = {'matplotlib', 'pyogrio', 'torch', 'cv2'} & set(sys.modules); "
            "print(sorted(bad)); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


# --- a real browser ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def rendered(report_html, tmp_path_factory):
    """One screenshot and one DOM dump of the report (Chromium started twice per module)."""
    out = tmp_path_factory.mktemp("chromium")
    png = out / "report.png"
    shot = report.run_chromium([f"--screenshot={png}", "--window-size=1280,2000",
                                report_html.resolve().as_uri()], timeout_s=120)
    dom = report.run_chromium(["--dump-dom", report_html.resolve().as_uri()], timeout_s=120)
    return shot, png, dom


@needs_chromium
def test_chromium_renders_a_non_blank_screenshot(rendered):
    shot, png, _ = rendered
    assert shot.returncode == 0, shot.stderr[-2000:]
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    from PIL import Image  # pillow comes with matplotlib
    img = Image.open(png).convert("RGB")
    assert img.size == (1280, 2000)
    colors = img.getcolors(maxcolors=1 << 20)
    assert colors is not None and len(colors) > 50    # text and plots, not one flat colour
    white = max(colors)[0] / (img.size[0] * img.size[1])
    assert white < 0.97


@needs_chromium
def test_chromium_dom_has_the_violation_rows_and_rule_table(rendered, reviewed_db):
    _, _, dom = rendered
    assert dom.returncode == 0
    text = dom.stdout
    assert 'class="violations-table"' in text
    assert len(re.findall(r'<tr class="violation-row', text)) == 1
    assert TRACK in text and 'class="rules-table"' in text
    with FindingsStore(reviewed_db, create=False) as s:
        assert s.manifest(1).rules_id in text
    assert text.count("<img") == 4 and 'class="refly-table"' in text


@needs_chromium
def test_report_pdf(reviewed_db, tmp_path):
    out = tmp_path / "r.html"
    res = CliRunner().invoke(main, ["audit", "report", str(reviewed_db), "--out", str(out), "--pdf"],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    pdf = out.with_suffix(".pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-" and pdf.stat().st_size > 10_000
    assert _page_size_pt(pdf) == pytest.approx((595.3, 841.9), abs=1.0)        # A4 by default
    res = CliRunner().invoke(main, ["audit", "report", str(reviewed_db), "--out", str(out), "--pdf",
                                    "--paper", "letter"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert _page_size_pt(pdf) == pytest.approx((612.0, 792.0), abs=1.0)


def _page_size_pt(pdf) -> tuple[float, float]:
    """(width, height) in points of the PDF's first /MediaBox."""
    import re
    m = re.search(rb"/MediaBox\s*\[\s*([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s*\]", pdf.read_bytes())
    assert m, "no MediaBox in the PDF"
    x0, y0, x1, y1 = map(float, m.groups())
    return x1 - x0, y1 - y0


def test_the_manifest_is_a_table_not_json(report_html):
    text = report_html.read_text()
    section = text[text.index("<h2 id='manifest'>"):]
    assert "manifest-table" in section and "<pre>" not in section
    assert "rules_standard" in section and "corridor_sha256" in section


def test_report_without_the_corridor_model_and_with_corridor_option(tmp_path):
    db = tmp_path / "f.sqlite"
    build_flight_store(db, corridor_path=tmp_path / "gone.yaml").close()
    with FindingsStore(db, create=False) as s:
        text = report.build_report(s)
    assert "model not found" in text and "T2-T3" not in text   # no corridor: only flown spans
    out = tmp_path / "r.html"
    res = CliRunner().invoke(main, ["audit", "report", str(db), "--out", str(out), "--corridor",
                                    str(CORRIDOR), "--bin", "5"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    text = out.read_text()
    assert "T2-T3" in text and "bins of 5 m" in text
    # frame sets were recorded: a span without measurements may have been flown
    assert "(no measurement)" in text and "(not flown)" not in text
