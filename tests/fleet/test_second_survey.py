"""A rendered second survey (issue 25) and the growth forecast at the measured
rate (issue 23 point 7).

Two tiny recorded sims of the same world (farmland, seed 1, survey profile, 2
key frames of one frame set at full scale: the smallest flight that measures
the trees under the line), the second `--years-later 1 --tree-growth-m G`:
the same path and camera noise a year later with every tree G m taller. Each
is run by `onboard run`'s code into its store, the stores are merged into a
line archive, and `audit history` must measure the trees' growth; a re-judge
of the archive must forecast with the measured rate (growth_source
measured), a single survey's store with the table's (growth_source rule).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from clearance_engine.audit.store import FindingsStore
from clearance_engine.cli import main
from clearance_engine.fleet.archive import merge
from clearance_engine.fleet.history import survey_history

pytestmark = pytest.mark.slow

GROWTH_M = 1.0
RULE_RATE = 0.3          # gb50545's tree growth (rules/gb50545.yaml), which rs2022-220kv keeps
TOL_M = 0.10          # issue 25: the growth within 0.1 m (measured 0.03 m at 1 m; docs/FLEET.md)
SIM = ["sim", "flight", "--scene", "farmland", "--seed", "1", "--profile", "survey", "--keyframes", "2",
       "--frames-per-keyframe", "1", "--no-masks"]


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def two_surveys(tmp_path_factory):
    from clearance_engine.onboard.run import run_flight

    root = tmp_path_factory.mktemp("second-survey")
    stores = []
    for name, extra in (("s1", []), ("s2", ["--years-later", "1", "--tree-growth-m", GROWTH_M])):
        res = cli(*SIM, *extra, "--out", root / name)
        assert res.exit_code == 0, res.output
        run_flight(root / name, root / f"{name}.db")
        stores.append(root / f"{name}.db")
    archive = root / "line.db"
    merge(stores, archive)
    return root, stores, archive


def _truth(folder: Path) -> dict[str, float]:
    with open(folder / "groundtruth" / "obstacles.csv", newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    return {r[0]: float(r[-1]) for r in rows if r[1] == "tree"}


def test_the_second_survey_is_the_same_world_a_year_later_with_the_trees_grown(two_surveys):
    root, _, _ = two_surveys
    assert yaml.safe_load((root / "s2" / "groundtruth" / "growth.yaml").read_text()) == {
        "years_later": 1.0, "tree_growth_m": GROWTH_M, "growth_from": "tree_growth_m"}
    assert not (root / "s1" / "groundtruth" / "growth.yaml").exists()
    t1, t2 = _truth(root / "s1"), _truth(root / "s2")
    assert t1 and set(t1) == set(t2)
    for tree in t1:       # the truth: every tree under the line G closer to it
        assert t2[tree] == pytest.approx(t1[tree] - GROWTH_M, abs=1e-3), tree
    p1 = (root / "s1" / "mav0" / "pose" / "data.csv").read_text().splitlines()[1:]
    p2 = (root / "s2" / "mav0" / "pose" / "data.csv").read_text().splitlines()[1:]
    (a, *pose1), (b, *pose2) = p1[0].split(","), p2[0].split(",")
    assert int(b) - int(a) == 31_557_600 * 10**9 and pose1 == pose2      # a year later, the same path


def test_history_of_the_archive_measures_the_growth(two_surveys):
    _, _, archive = two_surveys
    hist = survey_history(archive)
    span = next(s for s in hist["spans"] if s["span_id"] == "T1-T2")
    assert [s["date"] for s in span["surveys"]] == ["2023-11-14", "2024-11-14"]
    trees = [o for o in span["obstacles"] if o["ground_class"] == "tree" and len(o["surveys"]) == 2]
    assert len(trees) == 2, span["obstacles"]
    for o in trees:
        assert o["state"] == "persisting"
        assert o["change_per_year_m"] == pytest.approx(o["change_m"], rel=1e-6)   # 365.25 days apart
        # the tall tree stands at the edge of the 2 key frames' view: its crown's top
        # was seen in part by the first survey (0.2 m above the truth there)
        assert o["change_m"] == pytest.approx(-GROWTH_M, abs=0.35), o
    # the tree under the line the flight is centred on (the scene's violating one) is seen whole
    low = min(trees, key=lambda o: o["surveys"][0]["min_clearance_m"])
    assert low["surveys"][0]["min_clearance_m"] < 3.5
    assert low["change_m"] == pytest.approx(-GROWTH_M, abs=TOL_M), low
    res = cli("audit", "history", archive, "--span", "T1-T2")
    assert res.exit_code == 0 and "persisting" in res.stdout and "m/yr" in res.stdout


def _rates(store, jset):
    return [(t["ground_class"], t["condition"], t["growth_source"], t["growth_m_per_year"], t["years_to_violation"])
            for t in store.tracks(judgement_set=jset, condition=None) if t["ground_class"] == "tree"]


def test_rejudge_of_the_archive_forecasts_at_the_measured_rate(two_surveys):
    _, stores, archive = two_surveys
    measured = {o["id"]: -o["change_per_year_m"] for s in survey_history(archive)["spans"]
                for o in s["obstacles"] if o["change_per_year_m"] is not None}
    res = cli("audit", "rejudge", archive, "--rules", "gb50545", "--rule-profile", "rs2022-220kv", "--json")
    assert res.exit_code in (0, 1), res.output
    jset = json.loads(res.stdout)["judgement_set"]
    with FindingsStore(archive, readonly=True) as store:
        live = _rates(store, 1)
        new = _rates(store, jset)
    assert live and all(src == "rule" and rate == RULE_RATE for _, _, src, rate, _ in live)
    assert new and all(src == "measured" for _, _, src, _, _ in new), new
    for _, _, _, rate, _ in new:       # each the rate history measured for its obstacle
        assert any(rate == pytest.approx(m, abs=1e-9) for m in measured.values())
        assert rate == pytest.approx(GROWTH_M, abs=0.35)
    # the measured rate brings the tall tree due within the forecast window (3 years);
    # at the table's 0.3 m/year it is not
    fc = [t for t in new if t[1] == "forecast"]
    assert fc and all(t[4] <= 3.0 for t in fc)
    assert not [t for t in live if t[1] == "forecast"]
    feats = json.loads(cli("audit", "export", archive, "--format", "geojson", "--kind", "forecast").stdout)["features"]
    assert feats and {f["properties"]["growth_source"] for f in feats} == {"measured"}
    # one survey alone has nothing measured: the table's rate, and no such forecast
    res = cli("audit", "rejudge", stores[0], "--rules", "gb50545", "--rule-profile", "rs2022-220kv", "--json")
    assert res.exit_code in (0, 1), res.output
    with FindingsStore(stores[0], readonly=True) as store:
        alone = _rates(store, json.loads(res.stdout)["judgement_set"])
    assert alone and all(src == "rule" and rate == RULE_RATE and cond != "forecast"
                         for _, cond, src, rate, _ in alone)
    assert all(math.isfinite(t[4]) for t in alone)


def test_rejudge_of_the_postgis_archive_forecasts_at_the_measured_rate(two_surveys, pg_database):
    _, stores, _ = two_surveys
    dsn = pg_database("second_survey")
    merge(stores, dsn)
    args = ["--rules", "gb50545", "--rule-profile", "rs2022-220kv", "--json"]
    a = cli("audit", "rejudge", dsn, *args)
    assert a.exit_code in (0, 1), a.output
    import psycopg

    with psycopg.connect(dsn) as c:
        rows = c.execute("SELECT condition, growth_source, growth_m_per_year FROM tracks "
                         "WHERE judgement_set = %s AND ground_class = 'tree'",
                         (json.loads(a.stdout)["judgement_set"],)).fetchall()
    assert rows and {r[1] for r in rows} == {"measured"} and "forecast" in {r[0] for r in rows}
    measured = [-o["change_per_year_m"] for s in survey_history(dsn)["spans"] for o in s["obstacles"]
                if o["change_per_year_m"] is not None]
    assert all(any(r[2] == pytest.approx(m, abs=1e-9) for m in measured) for r in rows)
