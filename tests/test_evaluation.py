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
