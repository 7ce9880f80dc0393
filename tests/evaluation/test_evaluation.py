"""`clearance eval flight` internals: when a violation track finds an obstacle."""
from __future__ import annotations

import numpy as np
import pytest

from clearance_engine.evaluation.flights import _track_reaches
from clearance_engine.geo.corridor import load_corridor


def _setup(repo_root):
    corridor = load_corridor(repo_root / "fixtures" / "corridor_demo.yaml")
    span = corridor.spans[0]
    return corridor, span


def _fixture_truth(repo_root):
    """The fixture flight, its corridor and rules, conductors.csv rows and their world points."""
    from clearance_engine.evaluation.flights import CONDUCTORS_HEADER, _read
    from clearance_engine.rules import load_ruleset

    flight = repo_root / "fixtures" / "flights" / "farmland-survey-s0"
    corridor = load_corridor(flight / "corridor.yaml")
    rs = load_ruleset(corridor.standard, corridor.voltage_kv, profile=corridor.profile)
    rows = _read(flight / "groundtruth" / "conductors.csv", CONDUCTORS_HEADER)
    pts = corridor.to_world([float(r[3]) for r in rows], [float(r[2]) for r in rows],
                            [float(r[4]) for r in rows])
    return flight, corridor, rs, rows, pts


def _judgement(rs, pts, clearance, ground_class, threshold_m, status):
    """One frame's judgement of measurements at ``pts`` (local world m)."""
    from clearance_engine.records import FrameJudgement

    n = len(pts)
    return FrameJudgement(
        frame_ts=1, points_world=pts, conductor_id=np.full(n, None, object), span_id=np.full(n, None, object),
        chainage_m=np.full(n, np.nan), ground_alt_m=pts[:, 2] - clearance,
        ground_class=np.full(n, ground_class, object), clearance_m=clearance, threshold_m=np.full(n, threshold_m),
        margin_m=np.full(n, 0.5), observed_depth_m=np.zeros(n), status=np.full(n, status, object),
        rules_id=rs.id)


def _manifest(rs, corridor, flight, extra=None):
    from clearance_engine.audit.store import RunManifest

    return RunManifest.for_ruleset(rs, plugins=(), corridor_line_id=corridor.line_id,
                                   corridor_path=str(flight / "corridor.yaml"), corridor_sha256="0" * 64,
                                   local_crs=corridor.crs_local, software_version="test", extra=extra or {})


def test_a_track_over_an_extended_obstacle_finds_its_minimum_point(repo_root):
    corridor, span = _setup(repo_root)
    # The track's smallest clearance was measured at chainage 100 m, the true
    # minimum of the roof lies at 105 m: found when its stretch reaches it.
    p = span.xy_at([100.0])[0]
    obstacle = span.xy_at([105.0])[0]
    track = {"point_world": np.array([p[0], p[1], 30.0]), "span_id": span.id,
             "chainage_lo_m": 95.0, "chainage_hi_m": 104.0}
    assert _track_reaches(track, obstacle, corridor, 2.0)
    track["chainage_hi_m"] = 100.0                 # the stretch ends 5 m short
    assert not _track_reaches(track, obstacle, corridor, 2.0)
    # beside the line (another conductor 6 m across) is not the same place
    n = np.array([-span.direction[1], span.direction[0]])
    track["chainage_hi_m"] = 110.0
    assert not _track_reaches(track, obstacle + 6.0 * n, corridor, 2.0)
    # without a corridor only the track's own point counts
    assert not _track_reaches(track, obstacle, None, 2.0)
    assert _track_reaches(track, p + 1.0 * n, None, 2.0)


def test_false_tracks_are_those_over_no_true_break(repo_root, tmp_path):
    """A track away from its obstacle's minimum (another conductor over a wide
    roof) is not false when the truth breaks the rule under it; one over
    clear ground is."""
    from clearance_engine.audit.store import FindingsStore, track_key
    from clearance_engine.evaluation.flights import (
        OBSTACLES_HEADER,
        _read,
        _threshold,
        evaluate_flight,
    )
    from clearance_engine.records import Track

    flight, corridor, rs, rows, pts = _fixture_truth(repo_root)
    thr = np.array([_threshold(rs, r[6]) for r in rows])
    clear = np.array([float(r[7]) for r in rows])
    breaks = np.flatnonzero(np.isfinite(thr) & (clear < thr))
    safe = np.flatnonzero(np.isfinite(thr) & (clear > thr + 5.0))
    assert len(breaks) and len(safe)

    def track(tid, p):
        return Track(tid, corridor.spans[0].id, "tree", 3.5, 1.0, float("nan"), np.asarray(p, float),
                     float("nan"), float("nan"), 1, 1, 1)

    with FindingsStore(tmp_path / "f.db") as store:
        run = store.open_run(_manifest(rs, corridor, flight))
        # the breaking true point farthest from every obstacle's minimum
        obst = _read(flight / "groundtruth" / "obstacles.csv", OBSTACLES_HEADER)
        mins = corridor.to_world([float(r[3]) for r in obst], [float(r[2]) for r in obst],
                                 [0.0] * len(obst))[:, :2]
        far = np.min(np.linalg.norm(pts[breaks, None, :2] - mins[None], axis=2), axis=1)
        over = breaks[np.argmax(far)]
        assert far.max() > 2.0
        store.write_tracks(store.latest_judgement_set(), run,
                           [track("over", pts[over]), track("clear", pts[safe[0]] + [0.0, 0.0, 0.0])])
        ev = evaluate_flight(flight, store, rs)
    # the store's ids carry the run (R<run_id>:<tracker id>)
    over_id, clear_id = track_key(run, "over"), track_key(run, "clear")
    assert clear_id in ev.false_tracks
    assert over_id in ev.over_true_violation and over_id not in ev.false_tracks


def test_support_truth_is_the_highest_surface_within_the_radius():
    """groundtruth/support.csv's measurand: at a crown rim the surface directly
    below and the highest one within the judge's radius differ by metres."""
    from clearance_engine.fixtures.world import TREE, Tree, build_world

    world = build_world("farmland", 0)
    tree = next(ob for ob in world.obstacles() if isinstance(ob, Tree))
    above = tree.top_z + 5.0
    centre = np.array([[tree.x, tree.y, above]])
    top, cls = world.support_top(centre, 0.5)
    assert top[0] == pytest.approx(tree.top_z, abs=0.01) and cls[0] == TREE
    # 0.3 m outside the crown's outline: nothing of the tree directly below,
    # the crown 0.2 m inside its outline within 0.5 m
    rim = np.array([[tree.x + tree.crown_rh + 0.3, tree.y, above]])
    plumb = world.surface_height(rim[:, 0], rim[:, 1])[0]
    top, cls = world.support_top(rim, 0.5)
    assert cls[0] == TREE and top[0] > plumb + 1.0
    inner = float(tree.height_at(tree.x + tree.crown_rh - 0.2, tree.y))
    assert top[0] == pytest.approx(inner, abs=0.05)
    narrow, _ = world.support_top(rim, 0.25)
    assert narrow[0] == pytest.approx(plumb, abs=0.05)
    # surfaces above the point are not "below" it: inside the crown, none is
    inside = np.array([[tree.x, tree.y, tree.crown_z]])
    assert np.isnan(world.support_top(inside, 0.5)[0][0])


def test_eval_flight_scores_the_judges_measurand_when_support_truth_exists(repo_root, tmp_path):
    import dataclasses
    import shutil

    from clearance_engine.audit.store import FindingsStore
    from clearance_engine.errors import RecordingError
    from clearance_engine.evaluation.flights import (
        CONDUCTORS_HEADER,
        SUPPORT_HEADER,
        _read,
        _threshold,
        evaluate_flight,
        format_evaluation,
    )
    from clearance_engine.fixtures.sim import write_support_truth
    from clearance_engine.fixtures.world import build_world
    from clearance_engine.rules import load_ruleset

    src = repo_root / "fixtures" / "flights" / "farmland-survey-s0"
    flight = tmp_path / "flight"
    flight.mkdir()
    shutil.copy(src / "corridor.yaml", flight / "corridor.yaml")
    shutil.copytree(src / "groundtruth", flight / "groundtruth", ignore=shutil.ignore_patterns("masks", "classes"))
    write_support_truth(build_world("farmland", 0), flight / "groundtruth")
    rows = _read(flight / "groundtruth" / "conductors.csv", CONDUCTORS_HEADER)
    sup = [r for r in _read(flight / "groundtruth" / "support.csv", SUPPORT_HEADER) if r[5] == "0.5"]
    assert len(sup) == len(rows)
    plumb = np.array([float(r[7]) for r in rows])
    within = np.array([float(r[8]) if r[8] else np.nan for r in sup])
    assert np.all(within[np.isfinite(within)] <= plumb[np.isfinite(within)] + 1e-3)
    rim = np.flatnonzero(plumb - within > 1.0)
    flat = np.flatnonzero(np.abs(plumb - within) < 1e-3)
    assert len(rim) and len(flat)
    pick = np.concatenate([rim[:20], flat[:20]])

    corridor = load_corridor(flight / "corridor.yaml")
    rs = load_ruleset(corridor.standard, corridor.voltage_kv, profile=corridor.profile)
    pts = corridor.to_world([float(rows[i][3]) for i in pick], [float(rows[i][2]) for i in pick],
                            [float(rows[i][4]) for i in pick])
    clearance = within[pick]                     # a perfect measurement of the measurand
    judgement = _judgement(rs, pts, clearance, "tree", 3.5, "unverified")
    manifest = _manifest(rs, corridor, flight, {"judge_params": {"support_radius_m": 0.5}})
    with FindingsStore(tmp_path / "f.db") as store:
        run = store.open_run(manifest)
        store.write_frame(run, judgement)
        ev = evaluate_flight(flight, store, rs)
        assert ev.support_radius_m == 0.5
        assert ev.support_mae_m == pytest.approx(0.0, abs=1e-3)
        assert ev.clearance_mae_m > 0.5                    # the rim rows, against the plumb truth
        # the per-measurement errors behind the figures, for pooling flights
        assert len(ev.clearance_errors_m) == len(ev.support_errors_m) == len(pick)
        assert np.abs(ev.clearance_errors_m).mean() == pytest.approx(ev.clearance_mae_m)
        assert np.mean(ev.support_errors_m) == pytest.approx(ev.support_bias_m)
        assert ev.clearance_bias_m < 0.0
        assert ev.false_safe == 0 and ev.false_safe_support == 0     # nothing judged safe
        assert np.isnan(ev.safe_overread_max_m) and ev.safe_over_margin == 0
    with FindingsStore(tmp_path / "empty.db") as store:        # a run that measured nothing
        store.open_run(manifest)
        ev = evaluate_flight(flight, store, rs)
        assert ev.measurements == 0 and ev.support_radius_m == 0.5
        assert ev.false_safe_support == 0                          # none, not "no support.csv"
    # Judged safe everywhere, after the surface within 0.5 m of one flat row is
    # made a tree 1 m below the conductor: a false safe by the measurand only.
    support_path = flight / "groundtruth" / "support.csv"
    text = support_path.read_text().splitlines()
    half = [k for k, line in enumerate(text) if not line.startswith("#") and line.split(",")[5] == "0.5"]
    cells = text[half[pick[-1]]].split(",")
    cells[7], cells[8] = "tree", "1.0"
    text[half[pick[-1]]] = ",".join(cells)
    support_path.write_text("\n".join(text) + "\n")
    safe = dataclasses.replace(judgement, status=np.full(len(pick), "safe", object))
    with FindingsStore(tmp_path / "g.db") as store:
        store.write_frame(store.open_run(manifest), safe)
        ev = evaluate_flight(flight, store, rs)
        sup = [r for r in _read(support_path, SUPPORT_HEADER) if r[5] == "0.5"]
        breaks = [float(sup[i][8] or "nan") < _threshold(rs, sup[i][7]) for i in pick]
        assert breaks[-1] and ev.false_safe_support == sum(breaks)
        assert ev.false_safe == sum(plumb[i] < _threshold(rs, rows[i][6]) for i in pick)
        assert "by the measurand  " in format_evaluation(ev)
        # the altered row reads long by its clearance less 1 m against the
        # measurand, far past the 0.5 m margin; the others not at all
        assert ev.safe_overread_max_m == pytest.approx(within[pick[-1]] - 1.0, abs=1e-3)
        assert ev.safe_over_margin == 1
        assert f"at most {within[pick[-1]] - 1.0:+.3f} m by either truth; 1 by more" in format_evaluation(ev)
    with FindingsStore(tmp_path / "f.db", create=False) as store:
        # rows that do not follow conductors.csv are refused, naming the file
        text = (flight / "groundtruth" / "support.csv").read_text().splitlines()
        (flight / "groundtruth" / "support.csv").write_text("\n".join(text[:-1]) + "\n")
        with pytest.raises(RecordingError, match="support.csv"):
            evaluate_flight(flight, store, rs)


def test_truth_foot_interpolates_between_the_rows_of_one_conductor():
    """A measurement between two 0.25 m samples is scored against the truth
    there, not against the nearer sample; rows of another conductor or span
    never pair."""
    from clearance_engine.evaluation.flights import truth_foot

    rows = [["A", "S1"], ["A", "S1"], ["A", "S1"], ["B", "S1"], ["A", "S2"]]
    true_pts = np.array([[0.0, 0, 10], [0.25, 0, 10], [0.5, 0, 10], [0.75, 0, 10], [5.0, 0, 10]])
    clearance = np.array([10.0, 11.0, 13.0, 0.0, 4.0])
    meas = np.array([
        [0.35, 0.1, 10.0],      # 40 % of the way from row 1 to row 2, 0.1 m beside
        [0.25, 0.0, 10.0],      # on row 1
        [0.66, 0.0, 10.0],      # past row 2, where A ends: B's lone row is nearer
        [5.1, 0.0, 10.2],       # the lone row of span S2
    ])
    foot = truth_foot(meas, true_pts, rows)
    got = foot.interpolate(clearance)
    assert got[0] == pytest.approx(11.8) and foot.dist_m[0] == pytest.approx(0.1)
    assert got[1] == pytest.approx(11.0) and foot.dist_m[1] == pytest.approx(0.0)
    # B (0.09 m) has no segment, so its own row stands
    assert got[2] == pytest.approx(0.0) and foot.dist_m[2] == pytest.approx(0.09)
    assert got[3] == pytest.approx(4.0) and foot.dist_m[3] == pytest.approx(np.hypot(0.1, 0.2))
    assert list(foot.nearer(np.array(["a0", "a1", "a2", "b", "s2"], dtype=object))) == ["a1", "a1", "b", "s2"]
    # strict safety: between a breaking row and a clear one counts as breaking,
    # on a clear row next to a breaking one does not
    breaking = np.array([False, False, True, False, False])
    assert list(foot.either(breaking)) == [True, False, False, False]


def test_eval_flight_scores_a_measurement_between_rows_against_the_truth_there(repo_root, tmp_path):
    """A quarter of the way from one row to the next, a measurement is scored
    against the measurand interpolated there (the nearer row would be off by
    a quarter of their difference) and against the nearer row's plumb truth
    (a blend across a crown's edge is a height nothing has)."""
    import shutil

    from clearance_engine.audit.store import FindingsStore
    from clearance_engine.evaluation.flights import SUPPORT_HEADER, evaluate_flight

    src, corridor, rs, rows, pts = _fixture_truth(repo_root)
    flight = tmp_path / "flight"
    (flight / "groundtruth").mkdir(parents=True)
    shutil.copy(src / "corridor.yaml", flight / "corridor.yaml")
    for name in ("conductors.csv", "obstacles.csv"):
        shutil.copy(src / "groundtruth" / name, flight / "groundtruth" / name)
    plumb = np.array([float(r[7]) for r in rows])
    # a measurand 2 m below the plumb clearance on every other row: a step
    # between any two neighbours
    support = plumb - 2.0 * (np.arange(len(rows)) % 2)
    lines = [",".join(SUPPORT_HEADER)] + [f"{','.join(r[:5])},0.5,0,other,{c:.4f}" for r, c in zip(rows, support)]
    (flight / "groundtruth" / "support.csv").write_text("\n".join(lines) + "\n")
    same = np.array([rows[i][:2] == rows[i + 1][:2] for i in range(len(rows) - 1)])
    pick = np.flatnonzero(same)[::97][:10]
    at = 0.75 * pts[pick] + 0.25 * pts[pick + 1]
    measured = 0.75 * support[pick] + 0.25 * support[pick + 1]
    with FindingsStore(tmp_path / "f.db") as store:
        store.write_frame(store.open_run(_manifest(rs, corridor, flight)),
                          _judgement(rs, at, measured, "other", 7.5, "unverified"))
        ev = evaluate_flight(flight, store, rs)
    assert ev.on_true_conductor_pct == 100.0
    assert ev.support_mae_m == pytest.approx(0.0, abs=1e-3)          # the nearer row: 0.5 m
    assert ev.clearance_mae_m == pytest.approx(np.abs(measured - plumb[pick]).mean(), abs=1e-3)


def test_eval_flights_pools_the_flights_and_names_the_misses(capsys):
    """benchmarks/eval_flights.py's summary: per flight against both targets,
    and every measurement of every flight pooled (NaN measurands left out)."""
    import sys
    from pathlib import Path

    from clearance_engine.evaluation.flights import FlightEvaluation
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        from eval_flights import print_pooled
    finally:
        sys.path.pop(0)
    good = FlightEvaluation(support_errors_m=[0.1, -0.2, 0.05], clearance_errors_m=[0.3, 0.1, 0.2])
    bad = FlightEvaluation(support_errors_m=[0.5, float("nan")], clearance_errors_m=[0.5, 0.6])
    print_pooled([("farmland:survey:1", good), ("village:survey:2", bad), ("village:published:3", FlightEvaluation())])
    out = capsys.readouterr().out
    assert "1 of 2 flights with a clearance meet" in out and "(not: village:survey:2)" in out
    assert "pooled, 4 measurements: MAE@r 0.213 m" in out
    assert f"MAE {np.mean([0.3, 0.1, 0.2, 0.5, 0.6]):.3f} m" in out
    assert "95 % interval, flights resampled (2 flights): MAE@r" in out
    assert "farmland (1 flights, 3 meas) MAE@r 0.117 m (0.117-0.117)" in out
    assert "village (1 flights, 1 meas) MAE@r 0.500 m" in out


def test_eval_flights_errors_round_trip(tmp_path, capsys):
    """--errors-out then --pool-from gives the summary of the run itself;
    a flight in two files counts once (the later file's)."""
    import sys
    from pathlib import Path

    from clearance_engine.evaluation.flights import FlightEvaluation
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        import eval_flights
    finally:
        sys.path.pop(0)
    a = [("farmland:survey:1", FlightEvaluation(support_errors_m=[0.1, float("nan")], clearance_errors_m=[0.2, 0.3]))]
    b = [("farmland:survey:1", FlightEvaluation(support_errors_m=[0.3], clearance_errors_m=[0.4],
                                                safe_overread_max_m=0.4, safe_over_margin=0)),
         ("village:survey:2", FlightEvaluation(support_errors_m=[-0.1], clearance_errors_m=[0.1]))]
    eval_flights.save_errors(tmp_path / "a.json", a, {"farmland:survey:1": [0.05, -0.05]})
    eval_flights.save_errors(tmp_path / "b.json", b)
    assert eval_flights.main(["--pool-from", str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "pooled, 2 measurements: MAE@r 0.200 m" in out and "1 of 2 flights" in out
    assert "(not: farmland:survey:1)" in out             # b.json's 0.3, not a.json's 0.1
    assert "read long at most +0.400 m by either truth, 0 by more than their warning margin (1 flights" in out
    assert "against the exact measurand" not in out      # b.json's farmland:survey:1 has none
    eval_flights.save_errors(tmp_path / "c.json", b[1:], {"village:survey:2": [-0.3, 0.1]})
    assert eval_flights.main(["--pool-from", str(tmp_path / "a.json"), str(tmp_path / "c.json")]) == 0
    out = capsys.readouterr().out
    assert "against the exact measurand (the scene's surface): 1 of 2 flights" in out
    assert "pooled, 4 measurements: MAE@x 0.125 m" in out and "(not: village:survey:2)" in out
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(SystemExit, match="bad.json: cannot read the errors file"):
        eval_flights.main(["--pool-from", str(tmp_path / "bad.json")])


def test_flight_bootstrap_resamples_whole_flights():
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    try:
        from eval_flights import flight_bootstrap
    finally:
        sys.path.pop(0)
    same = [np.array([0.1, 0.3])] * 5                    # identical flights: no spread between them
    (lo, hi), (p_lo, p_hi) = flight_bootstrap(same, draws=200)
    assert lo == pytest.approx(0.2) and hi == pytest.approx(0.2)
    assert p_lo == pytest.approx(np.percentile([0.1, 0.3] * 5, 95)) == pytest.approx(p_hi)
    # one bad flight among four good ones: the interval spans with and without it
    mixed = [np.full(10, 0.1)] * 4 + [np.full(10, 0.6)]
    (lo, hi), _ = flight_bootstrap(mixed, draws=2000)
    assert lo < 0.2 < hi and 0.1 - 1e-9 <= lo and hi <= 0.6 + 1e-9
    assert lo < 0.15                                      # some draws leave the bad flight out


def test_published_density_counts_a_twin_bundle_once(tmp_path):
    """benchmarks/published_density.py: sub-conductors of one span and phase
    attached within 1 m of each other are one bundle (the chain reports a
    bundle as one conductor); other phases, sides and spans stay apart."""
    import re
    import sys
    from pathlib import Path

    from clearance_engine.geo.corridor import load_corridor
    repo = Path(__file__).resolve().parents[2]
    text = (repo / "fixtures" / "corridor_demo.yaml").read_text()

    def twin(m):          # each conductor row -> two sub-conductors 0.4 m apart
        row = m.group(0)
        x = float(re.search(r"attach_from: \[([-0-9.]+),", row).group(1))
        out = []
        for sub, dx in ((1, -0.2), (2, 0.2)):
            r = re.sub(r"id: (\w+),", lambda g: f"id: {g.group(1)}{sub},", row, count=1)
            out.append(r.replace(f"[{x},", f"[{x + dx:.1f},"))
        return "\n".join(out)
    path = tmp_path / "corridor.yaml"
    path.write_text(re.sub(r"  - \{id: \w+, span:.*", twin, text))
    sys.path.insert(0, str(repo / "benchmarks"))
    try:
        import published_density
    finally:
        sys.path.pop(0)
    corridor = load_corridor(path)
    names = published_density.bundles(corridor)
    assert len(corridor.conductors) == 36 and len(names) == 36
    assert names[("1A1", "T1-T2")] == names[("1A2", "T1-T2")] == "1A1/T1-T2"
    assert names[("2A2", "T1-T2")] == "2A1/T1-T2" and names[("1B2", "T1-T2")] == "1B1/T1-T2"
    assert names[("1A2", "T2-T3")] == "1A1/T2-T3"
    assert len(set(names.values())) == 18
