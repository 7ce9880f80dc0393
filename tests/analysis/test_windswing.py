"""Wind-swing findings through Engine.process and the store: a building
beside the line, clear at rest and inside the wind-swing distance when the
edge conductor swings; the same scene without it; a side band not seen."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_design_engine import corridor as _corridor_fixture  # noqa: F401  (fixture)

from clearance_engine.analysis import windswing
from clearance_engine.analysis.wind import swung_point_world
from clearance_engine.audit.store import FindingsStore, RunManifest
from clearance_engine.fixtures.demo_scene import demo_corridor_path
from clearance_engine.geo.corridor import load_corridor
from clearance_engine.judging.engine import Engine
from clearance_engine.records import FrameEvidence
from clearance_engine.rules import load_ruleset

SPAN = "T1-T2"
S0, S1 = 170.0, 182.0            # mid-span of T1-T2 (352 m), chainages judged
TERRAIN_Z = 14.5
BUILDING = "building"


corridor = _corridor_fixture                     # the demo corridor, typed JL/G1A-400/35 at 10 degC


@pytest.fixture(scope="module")
def ruleset():
    return load_ruleset("gb50545", 220)          # building wind swing 5.0 m, tree 4.0 m, margin 0.5 m


def scene(corridor, building=None, band_m=(-26.0, 26.0), n=25):
    """Conductor points of the left circuit's lowest phase 1C (x_offset -4 m)
    between S0 and S1, flat terrain seen over lateral ``band_m`` (from the
    centreline, + right), and ``building``: (lateral near edge m, height m) a
    flat roof 8 m wide outward from there on the left, S0-4 to S1+4."""
    m = corridor.conductor("1C", SPAN)
    sp = corridor.span(SPAN)
    along = np.asarray(sp.direction)
    right = np.array([along[1], -along[0]])
    s = np.linspace(S0, S1, n)
    cond = m.points_world(s)
    origin = np.asarray(sp.xy_at(np.array([0.0]))[0])
    ss, uu = np.meshgrid(np.arange(S0 - 8, S1 + 8, 0.25), np.arange(band_m[0], band_m[1], 0.25))
    ss, uu = ss.ravel(), uu.ravel()
    xy = origin + np.outer(ss, along) + np.outer(uu, right)
    z = np.full(len(ss), TERRAIN_Z)
    labels = np.zeros(len(ss), dtype=int)
    if building is not None:
        edge, height = building
        roof = (uu <= edge) & (uu >= edge - 8.0) & (ss >= S0 - 4) & (ss <= S1 + 4)
        z[roof], labels[roof] = TERRAIN_Z + height, 2
    return dict(conductor_points_world=cond, ground_points_world=np.column_stack([xy, z]), ground_labels=labels,
                observed_depth_m=np.full(n, 40.0), conductor_id=np.array(["1C"] * n, dtype=object),
                column_reaches_surface=np.ones(n, dtype=bool))


def engine_on(path, corridor, ruleset, **kw):
    store = FindingsStore(path)
    manifest = RunManifest.for_ruleset(ruleset, plugins=(), corridor_line_id=corridor.line_id,
                                       corridor_path="x", corridor_sha256="0" * 64,
                                       local_crs=corridor.crs_local, software_version="test")
    run = store.open_run(manifest, **kw)
    return store, Engine(corridor, ruleset, store=store, run_id=run)


def run_frames(engine, frames, start=0):
    out = None
    for k, f in enumerate(frames, start=start):
        out = engine.process(FrameEvidence(frame_ts=1_000_000 * (k + 1), **f))
    return out


def test_edge_conductors_and_blowout_at_the_design_wind(corridor, ruleset):
    model = windswing.wind_swing_model(corridor, ruleset)
    assert model.available and model.wind_ms == 23.5 and "design.wind_ms" in model.wind_source
    # vertical double circuit at -4 / +4 m: every phase is an edge conductor, on its side
    assert {(c, e.side) for (c, s), e in model.edges.items() if s == SPAN} == {
        ("1A", -1), ("1B", -1), ("1C", -1), ("2A", 1), ("2B", 1), ("2C", 1)}
    e = model.edges[("1C", SPAN)]
    assert 20.0 < e.blowout_deg < 45.0 and 1.0 < e.sag_ratio < 1.1
    # the corridor's wind wins over the table's; a stronger wind swings further
    windy = windswing.wind_swing_model(dataclasses.replace(corridor, design_wind_ms=35.0), ruleset)
    assert windy.wind_source == "corridor.yaml line.design_wind_ms"
    assert windy.edges[("1C", SPAN)].blowout_deg > e.blowout_deg
    # no type: no blowout, and the reason
    untyped = load_corridor(demo_corridor_path())
    none = windswing.wind_swing_model(untyped, ruleset)
    assert not none.available and "no conductor_type" in none.reason


def test_vectorised_swing_matches_the_single_point_form(corridor, ruleset):
    e = windswing.wind_swing_model(corridor, ruleset).edges[("1C", SPAN)]
    p = np.array([10.0, 20.0, 30.0])
    one = swung_point_world(p, [1.0, 0.0], [10.0, 10.0], e.swing, 8.0, 8.4)
    lateral, up = e.swing.offset_from_chord_m(8.4)
    assert one == pytest.approx([10.0, 20.0 - lateral, 30.0 + 8.0 + up])


def test_building_inside_the_swing_distance_is_a_violation_and_not_at_rest(tmp_path, corridor, ruleset):
    store, engine = engine_on(tmp_path / "f.db", corridor, ruleset)
    frames = [scene(corridor, building=(-13.0, 10.0))] * 3
    with store:
        res = run_frames(engine, frames)
        j = res.judgement
        assert not (j.status == "violation").any()          # nothing under the conductor breaks a vertical rule
        # at rest the roof edge is 9 m beside the conductor: clear of 5.0 m
        rest = np.min(np.hypot(j.points_world[:, 0, None] - frames[0]["ground_points_world"][None, :, 0],
                               j.points_world[:, 1, None] - frames[0]["ground_points_world"][None, :, 1])
                      [:, frames[0]["ground_labels"] == 2])
        assert rest > 8.9
        (f,) = store.wind_swing()
        assert (f["span_id"], f["side"], f["conductor_id"], f["ground_class"]) == (SPAN, -1, "1C", BUILDING)
        assert f["status"] == "violation" and f["frames"] == 3 and f["required_m"] == 5.0
        assert f["clearance_3d_m"] < 5.0 and f["horizontal_clearance_m"] <= f["clearance_3d_m"] + 1e-9
        assert f["deficit_m"] == pytest.approx(5.0 - f["clearance_3d_m"])
        assert f["grade"] == ruleset.grading.grade(f["clearance_3d_m"], 5.0)
        assert f["design_wind_ms"] == 23.5 and 20.0 < f["blowout_deg"] < 45.0
        assert S0 <= f["chainage_m"] <= S1
        # the swung point lies outward of the conductor at rest, by the swing
        rest_pt = corridor.conductor("1C", SPAN).points_world(np.array([f["chainage_m"]]))[0]
        loc = corridor.locate(np.array([f["point_world"], rest_pt]))
        assert loc.lateral_m[0] < loc.lateral_m[1] - 5.0
        assert math.isfinite(f["lon"]) and math.isfinite(f["lat"])
        s = store.summary()
        assert s["wind_swing"] == 1 and s["wind_swing_by_status"] == {"violation": 1}
        # the side band was seen: roof and ground points in every 1 m cell of it
        assert s["wind_swing_observed_m"] >= 10 and s["wind_swing_swung_m"] >= s["wind_swing_observed_m"]
        (ra,) = store.run_analysis()
        assert ra["design"]["wind_swing"]["available"] and ra["design"]["wind_swing"]["design_wind_ms"] == 23.5


def test_without_the_building_no_finding_and_the_band_is_counted_as_seen(tmp_path, corridor, ruleset):
    store, engine = engine_on(tmp_path / "f.db", corridor, ruleset)
    with store:
        run_frames(engine, [scene(corridor)] * 2)
        assert store.wind_swing() == []
        s = store.summary()
        assert s["wind_swing"] == 0 and s["wind_swing_observed_m"] >= 10


def test_unseen_side_band_is_no_finding_and_not_counted_as_seen(tmp_path, corridor, ruleset):
    store, engine = engine_on(tmp_path / "f.db", corridor, ruleset)
    with store:
        # the ground seen only 3 m either side of the conductor's plumb line
        run_frames(engine, [scene(corridor, building=(-13.0, 10.0), band_m=(-7.0, -1.0))] * 2)
        assert store.wind_swing() == []
        s = store.summary()
        assert s["wind_swing_observed_m"] == 0 and s["wind_swing_swung_m"] >= 10


def test_low_building_within_the_margin_is_a_warning_only(tmp_path, corridor, ruleset):
    model = windswing.wind_swing_model(corridor, ruleset)
    e = model.edges[("1C", SPAN)]
    tracker = windswing.WindSwingTracker(ruleset.grading)
    c = {"span_id": SPAN, "side": -1, "chainage_m": 176.0, "conductor_id": "1C", "ground_class": BUILDING,
         "horizontal_clearance_m": 5.0, "clearance_3d_m": 5.2, "required_m": 5.0, "margin_m": 0.5,
         "blowout_deg": e.blowout_deg, "design_wind_ms": 23.5, "point_world": np.zeros(3)}
    (f,) = tracker.update(1, [c])
    assert (f.status, f.grade) == ("warning", None)
    (f,) = tracker.update(2, [dict(c, clearance_3d_m=2.0, chainage_m=178.0)])
    assert (f.status, f.grade, f.frames) == ("violation", "critical", 2) and f.id == f"{SPAN}:wind_swing:1"
    assert tracker.update(3, [dict(c, clearance_3d_m=6.0)]) == []           # passes: no finding, not "safe"


def test_rejudge_carries_wind_swing_under_the_new_rows(tmp_path, corridor, ruleset):
    from clearance_engine.audit.rejudge import rejudge

    store, engine = engine_on(tmp_path / "f.db", corridor, ruleset)
    with store:
        run_frames(engine, [scene(corridor, building=(-13.0, 10.0))] * 2)
        (live,) = store.wind_swing()
        same = rejudge(store, load_ruleset("gb50545", 220), corridor=corridor)
        (f,) = store.wind_swing(judgement_set=same.judgement_set)
        assert f["id"] == live["id"] and f["clearance_3d_m"] == pytest.approx(live["clearance_3d_m"])
        assert (f["status"], f["grade"], f["required_m"]) == (live["status"], live["grade"], 5.0)
        # at 110 kV the building's wind-swing distance is 4.0 m: still a violation, a milder grade
        assert 3.2 < live["clearance_3d_m"] < 4.0 and live["grade"] == "serious"
        other = rejudge(store, load_ruleset("gb50545", 110), corridor=corridor, base_set=1)
        (r,) = store.wind_swing(judgement_set=other.judgement_set)
        assert (r["required_m"], r["status"], r["grade"]) == (4.0, "violation", "general")
        assert r["deficit_m"] == pytest.approx(4.0 - live["clearance_3d_m"])
        # the published profile has no wind-swing rows: nothing carried (no finding, not "safe")
        none = rejudge(store, load_ruleset("gb50545", 220, profile="rs2022-220kv"), corridor=corridor, base_set=1)
        assert store.wind_swing(judgement_set=none.judgement_set) == []


def test_resumed_run_equals_a_clean_one(tmp_path, corridor, ruleset):
    frames = [scene(corridor, building=(-13.0, 10.0))] * 2 + [scene(corridor, building=(-12.0, 10.0))] * 2
    clean_store, clean = engine_on(tmp_path / "a.db", corridor, ruleset)
    with clean_store:
        run_frames(clean, frames)
        want = clean_store.wind_swing()
        want_seen = clean_store.wind_swing_observed()
    store, first = engine_on(tmp_path / "b.db", corridor, ruleset, run_key="k")
    run_frames(first, frames[:2])
    manifest = store.manifest(first.run_id)
    store.close()
    store = FindingsStore(tmp_path / "b.db")
    with store:
        run_id = store.open_run(manifest, run_key="k")
        again = Engine(corridor, ruleset, store=store, run_id=run_id)
        run_frames(again, frames[2:], start=2)
        got = store.wind_swing()
        assert got and [{k: v for k, v in r.items() if k != "point_world"} for r in got] == \
            [{k: v for k, v in r.items() if k != "point_world"} for r in want]
        assert all(np.array_equal(a["point_world"], b["point_world"]) for a, b in zip(got, want))
        assert got[0]["frames"] == 4 and store.wind_swing_observed() == want_seen
