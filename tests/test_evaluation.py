"""`clearance eval flight` internals: when a violation track finds an obstacle."""
from __future__ import annotations

import numpy as np

from clearance_engine.corridor import load_corridor
from clearance_engine.evaluation import _track_reaches


def _setup(repo_root):
    corridor = load_corridor(repo_root / "fixtures" / "corridor_demo.yaml")
    span = corridor.spans[0]
    return corridor, span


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
    from clearance_engine.evaluation import (CONDUCTORS_HEADER, OBSTACLES_HEADER, _read, _threshold,
                                             evaluate_flight)
    from clearance_engine.records import Track
    from clearance_engine.rules import load_ruleset
    from clearance_engine.store import FindingsStore, RunManifest

    flight = repo_root / "fixtures" / "flights" / "farmland-survey-s0"
    corridor = load_corridor(flight / "corridor.yaml")
    rs = load_ruleset(corridor.standard, corridor.voltage_kv, profile=corridor.profile)
    rows = _read(flight / "groundtruth" / "conductors.csv", CONDUCTORS_HEADER)
    pts = corridor.to_world([float(r[3]) for r in rows], [float(r[2]) for r in rows],
                            [float(r[4]) for r in rows])
    thr = np.array([_threshold(rs, r[6]) for r in rows])
    clear = np.array([float(r[7]) for r in rows])
    breaks = np.flatnonzero(np.isfinite(thr) & (clear < thr))
    safe = np.flatnonzero(np.isfinite(thr) & (clear > thr + 5.0))
    assert len(breaks) and len(safe)

    def track(tid, p):
        return Track(tid, corridor.spans[0].id, "tree", 3.5, 1.0, float("nan"), np.asarray(p, float),
                     float("nan"), float("nan"), 1, 1, 1)

    manifest = RunManifest.for_ruleset(rs, plugins=(), corridor_line_id=corridor.line_id,
                                       corridor_path=str(flight / "corridor.yaml"), corridor_sha256="0" * 64,
                                       local_crs=corridor.crs_local, software_version="test")
    with FindingsStore(tmp_path / "f.db") as store:
        run = store.open_run(manifest)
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
    assert "clear" in ev.false_tracks
    assert "over" in ev.over_true_violation and "over" not in ev.false_tracks
