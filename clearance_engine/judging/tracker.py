"""Violation tracks along the span, confirmed across frames.

Each frame's violating measurements are grouped into obstacles: same span,
same ground class, contiguous along the span (chainage gaps <= ``gap_m``),
across conductors. An obstacle joins the existing track of the same span and
class whose chainage extent it overlaps, widened by ``associate_m`` on each
side (the nearest such track when several qualify: tracks never merge);
otherwise it starts a new track. A track is confirmed once ``confirm_frames``
distinct frames measured it. Tracks never cross spans; measurements outside
every span (span_id None) are tracked under span None of their own.

Measurements without a chainage (NaN, typically outside every span) are
grouped by horizontal distance in the world frame instead (single linkage
within ``gap_m``) and associated by their bounding boxes; such tracks carry
NaN chainages.

Obstacles seen only in part (partial.PartialObstacle: the top outside the
view) are tracked the same way but apart: they join only tracks of obstacles
seen in part, a measured violation never joins theirs, and such a track is
never confirmed (its clearance was never measured); it keeps the evidence of
its closest approach.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import records
from ..errors import ClearanceError
from ..records import CONFIRMED, SUSPECTED, FrameJudgement, Track

NO_SPAN = "(none)"      # span part of the id of tracks outside every span


@dataclass
class TrackerUpdate:
    """What one frame changed: tracks created, tracks extended, tracks that
    became confirmed with this frame (a subset of ``new`` + ``updated``)."""

    new: list[Track] = field(default_factory=list)
    updated: list[Track] = field(default_factory=list)
    newly_confirmed: list[Track] = field(default_factory=list)


@dataclass
class _Obstacle:
    span_id: str | None
    ground_class: str
    lo: float                 # chainage extent, or NaN for a world-xy obstacle
    hi: float
    box: np.ndarray | None    # (4,) xmin, ymin, xmax, ymax, world frame (xy obstacles)
    min_clearance_m: float
    threshold_m: float
    chainage_m: float
    point_world: np.ndarray   # (3,)
    evidence: dict | None = None      # seen only in part
    approach_m: float = math.nan


class SpanTracker:
    """Follows violations along spans across frames (see module docstring).

    confirm_frames: distinct frames needed to confirm a track (>= 1).
    gap_m:          largest chainage gap [m] inside one obstacle of a frame.
    associate_m:    tolerance [m] when matching an obstacle to a track's extent.
    """

    def __init__(self, confirm_frames: int = 2, gap_m: float = 2.0, associate_m: float = 3.0):
        if confirm_frames < 1:
            raise ClearanceError(f"confirm_frames must be >= 1, got {confirm_frames}")
        if not (gap_m >= 0 and associate_m >= 0):
            raise ClearanceError("gap_m and associate_m must be >= 0")
        self.confirm_frames = int(confirm_frames)
        self.gap_m = float(gap_m)
        self.associate_m = float(associate_m)
        self._tracks: list[Track] = []
        self._boxes: dict[str, np.ndarray] = {}        # world-xy extent of xy tracks
        self._counters: dict[tuple[str | None, str], int] = {}
        self._frames_seen: set[int] = set()

    @property
    def tracks(self) -> list[Track]:
        """Every track so far, in creation order."""
        return list(self._tracks)

    def restore(self, tracks: list[Track]) -> None:
        """Resume after a restart from tracks read back from the store
        (``FindingsStore.load_tracks``): their frames count as seen and new
        ids continue their numbering. Only before the first update."""
        if self._tracks or self._frames_seen:
            raise ClearanceError("SpanTracker.restore: the tracker has already been updated")
        for t in tracks:
            self._tracks.append(t)
            self._frames_seen.update(int(ts) for ts in (t.frame_ts_seen or ()))
            key = (t.span_id, t.ground_class)
            try:
                n = int(str(t.id).rsplit(":", 1)[1])
            except (IndexError, ValueError):
                n = 0
            self._counters[key] = max(self._counters.get(key, 0), n)

    def update(self, judgement: FrameJudgement, partial=()) -> TrackerUpdate:
        """Fold one frame's violations into the tracks.

        partial: the frame's obstacles seen only in part
        (partial.PartialObstacle), tracked as suspected.
        A frame whose ``frame_ts`` was already folded in changes nothing
        (idempotent) and returns an empty update.
        """
        ts = int(judgement.frame_ts)
        if ts in self._frames_seen:
            return TrackerUpdate()
        self._frames_seen.add(ts)
        obstacles = self._obstacles(judgement) + [_from_partial(p) for p in partial]
        # Match against the tracks as they stood before this frame, so the
        # result does not depend on the order of the frame's obstacles.
        before = list(self._tracks)
        extents = {t.id: (t.chainage_lo_m, t.chainage_hi_m, self._boxes.get(t.id)) for t in before}
        out = TrackerUpdate()
        new_ids, upd_ids = set(), set()
        for ob in obstacles:
            track = self._match(ob, before, extents)
            if track is None:
                track = self._new_track(ob, ts)
                out.new.append(track)
                new_ids.add(track.id)
            else:
                self._extend(track, ob, ts)
                if track.id not in upd_ids:
                    upd_ids.add(track.id)
                    out.updated.append(track)
        for track in out.new + out.updated:
            if track.seen_in_part:          # never confirmed from partial evidence
                continue
            if track.status != CONFIRMED and track.frames >= self.confirm_frames:
                track.status = CONFIRMED
                out.newly_confirmed.append(track)
        return out

    # --- grouping ---------------------------------------------------------------

    def _obstacles(self, j: FrameJudgement) -> list[_Obstacle]:
        viol = np.flatnonzero(np.asarray(j.status) == records.VIOLATION)
        if viol.size == 0:
            return []
        groups: dict[tuple[str | None, str], list[int]] = {}
        for i in viol:      # violations of one frame are few; keys are objects
            key = (j.span_id[i], j.ground_class[i])
            groups.setdefault(key, []).append(int(i))
        obstacles = []
        for (span, cls), idx in sorted(groups.items(), key=lambda kv: (_span_key(kv[0][0]), kv[0][1])):
            idx = np.asarray(idx)
            ch = np.asarray(j.chainage_m, dtype=np.float64)[idx]
            with_ch = idx[np.isfinite(ch)]
            if with_ch.size:
                c = np.asarray(j.chainage_m, dtype=np.float64)[with_ch]
                o = np.argsort(c, kind="stable")
                with_ch, c = with_ch[o], c[o]
                cut = np.flatnonzero(np.diff(c) > self.gap_m) + 1
                for part in np.split(np.arange(len(c)), cut):
                    obstacles.append(self._make(j, span, cls, with_ch[part], c[part[0]], c[part[-1]]))
            no_ch = idx[~np.isfinite(ch)]
            if no_ch.size:
                for part in cluster_xy(np.asarray(j.points_world)[no_ch, :2], self.gap_m):
                    sel = no_ch[part]
                    obstacles.append(self._make(j, span, cls, sel, math.nan, math.nan,
                                                xy=np.asarray(j.points_world)[sel, :2]))
        return obstacles

    @staticmethod
    def _make(j, span, cls, sel, lo, hi, xy=None) -> _Obstacle:
        clear = np.asarray(j.clearance_m, dtype=np.float64)[sel]
        if np.isfinite(clear).any():
            k = sel[int(np.nanargmin(clear))]
            min_c = float(j.clearance_m[k])
        else:       # top not observed: min clearance unknown
            k, min_c = sel[0], math.nan
        box = None
        if xy is not None:
            box = np.array([xy[:, 0].min(), xy[:, 1].min(), xy[:, 0].max(), xy[:, 1].max()])
        return _Obstacle(span, str(cls), float(lo), float(hi), box, min_c,
                         float(j.threshold_m[k]), float(j.chainage_m[k]),
                         np.array(j.points_world[k], dtype=np.float64))

    # --- association --------------------------------------------------------------

    def _match(self, ob: _Obstacle, tracks: list[Track], extents) -> Track | None:
        best, best_d = None, math.inf
        for t in tracks:
            if t.span_id != ob.span_id or t.ground_class != ob.ground_class:
                continue
            if t.seen_in_part != (ob.evidence is not None):
                continue
            lo, hi, box = extents[t.id]
            if ob.box is None:
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    continue
                d = max(lo - ob.hi, ob.lo - hi, 0.0)      # gap between the two extents
            else:
                if box is None:
                    continue
                dx = max(box[0] - ob.box[2], ob.box[0] - box[2], 0.0)
                dy = max(box[1] - ob.box[3], ob.box[1] - box[3], 0.0)
                d = math.hypot(dx, dy)
            if d <= self.associate_m and d < best_d:
                best, best_d = t, d
        return best

    def _new_track(self, ob: _Obstacle, ts: int) -> Track:
        key = (ob.span_id, ob.ground_class)
        n = self._counters.get(key, 0) + 1
        self._counters[key] = n
        span = NO_SPAN if ob.span_id is None else str(ob.span_id)
        track = Track(id=f"{span}:{ob.ground_class}:{n}", span_id=ob.span_id,
                      ground_class=ob.ground_class, threshold_m=ob.threshold_m,
                      min_clearance_m=ob.min_clearance_m, chainage_m=ob.chainage_m,
                      point_world=ob.point_world, chainage_lo_m=ob.lo, chainage_hi_m=ob.hi,
                      first_ts=ts, last_ts=ts, frames=1, status=SUSPECTED, frame_ts_seen=[ts],
                      evidence=None if ob.evidence is None else dict(ob.evidence))
        if ob.box is not None:
            self._boxes[track.id] = ob.box.copy()
        self._tracks.append(track)
        return track

    def _extend(self, t: Track, ob: _Obstacle, ts: int) -> None:
        if ob.box is None:
            t.chainage_lo_m = min(t.chainage_lo_m, ob.lo)
            t.chainage_hi_m = max(t.chainage_hi_m, ob.hi)
        else:
            b = self._boxes[t.id]
            self._boxes[t.id] = np.array([min(b[0], ob.box[0]), min(b[1], ob.box[1]),
                                          max(b[2], ob.box[2]), max(b[3], ob.box[3])])
        if ob.evidence is not None and t.evidence is not None:
            # Seen in part: keep the evidence of the closest approach.
            best = t.evidence.get("approach_m")
            if not (ob.approach_m >= (math.inf if best is None else best)):
                t.evidence = dict(ob.evidence)
                t.chainage_m = ob.chainage_m
                t.point_world = ob.point_world
                t.threshold_m = ob.threshold_m
        elif math.isfinite(ob.min_clearance_m) and not (ob.min_clearance_m >= t.min_clearance_m):
            t.min_clearance_m = ob.min_clearance_m      # also replaces a NaN
            t.chainage_m = ob.chainage_m
            t.point_world = ob.point_world
            t.threshold_m = ob.threshold_m
        t.first_ts = min(t.first_ts, ts)
        t.last_ts = max(t.last_ts, ts)
        if ts not in t.frame_ts_seen:       # several obstacles of one frame count once
            t.frame_ts_seen.append(ts)
            t.frames += 1


def _from_partial(p) -> _Obstacle:
    """A partial.PartialObstacle as an obstacle of the frame (no clearance)."""
    lo, hi = float(p.chainage_lo_m), float(p.chainage_hi_m)
    box = None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        x, y = float(p.point_world[0]), float(p.point_world[1])
        box = np.array([x, y, x, y])
        lo = hi = math.nan
    return _Obstacle(p.span_id, str(p.ground_class), lo, hi, box, math.nan, float(p.threshold_m),
                     float(p.chainage_m), np.array(p.point_world, dtype=np.float64),
                     evidence=p.evidence(), approach_m=float(p.approach_m))


def _span_key(span) -> tuple[int, str]:
    return (0, "") if span is None else (1, str(span))


def cluster_xy(xy: np.ndarray, gap_m: float) -> list[np.ndarray]:
    """Single-linkage clusters of (K, 2) points within ``gap_m``; index arrays."""
    k = len(xy)
    parent = np.arange(k)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    # Sweep along x: only points within gap_m in x can link.
    order = np.argsort(xy[:, 0], kind="stable")
    sx = xy[order]
    for a in range(k):
        b = a + 1
        while b < k and sx[b, 0] - sx[a, 0] <= gap_m:
            if np.hypot(*(sx[b] - sx[a])) <= gap_m:
                ra, rb = find(order[a]), find(order[b])
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
            b += 1
    roots = np.array([find(a) for a in range(k)])
    return [np.flatnonzero(roots == r) for r in np.unique(roots)]
