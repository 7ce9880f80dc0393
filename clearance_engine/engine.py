"""The per-frame engine: locate, judge, track, store, notify.

Perception (plugins) turns images into points; this module takes the points
of one frame set in world coordinates and does everything that follows,
with no torch and no cv2. The onboard runner and ``clearance demo`` both
drive it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .arrays import check_shape
from .judge import JudgeParams, judge_frame
from .partial import PartialObstacle, PartialParams, find_partial_obstacles
from .records import FrameJudgement, Track
from .tracker import SpanTracker


@dataclass
class FrameResult:
    judgement: FrameJudgement
    touched_tracks: list[Track]
    newly_confirmed: list[Track]
    partial: list[PartialObstacle] = field(default_factory=list)   # seen only in part


@dataclass
class Engine:
    """Judges frame sets against one corridor and one rule table.

    corridor: clearance_engine.corridor.Corridor (spans, chainage, areas).
    ruleset:  clearance_engine.rules.RuleSet for the corridor's voltage.
    store:    optional FindingsStore; ``run_id`` from ``store.open_run``.
    hook:     optional pluggy hook relay (``pm.hook``) for observers.
    """

    corridor: object
    ruleset: object
    store: object | None = None
    run_id: int | None = None
    hook: object | None = None
    tracker: SpanTracker = field(default_factory=SpanTracker)
    judge_params: JudgeParams = field(default_factory=JudgeParams)
    partial_params: PartialParams = field(default_factory=PartialParams)

    def process(self, frame_ts: int, conductor_points_world, ground_points_world, ground_labels,
                observed_depth_m=None, conductor_id=None,
                column_reaches_surface=None, ground_view=None, ray_ends_world=None,
                ray_labels=None, unmeasured_points_world=None, free_depth_m=None,
                leaning_points_world=None, leaning_labels=None) -> FrameResult:
        """Judge one frame set, update the tracks, commit it, call observers.

        conductor_points_world: (N, 3) float64, world frame.
        ground_points_world:    (M, 3) float64, world frame.
        ground_labels:          (M,) int, indices into records.GROUND_CLASSES.
        observed_depth_m:       (N,) float64, column depth observed without a gap.
        conductor_id:           (N,) object or None.
        column_reaches_surface: (N,) bool or None, see judge.judge_frame.
        ground_view:            partial.GroundView of the ground pair, or None:
                                with it, obstacles seen only in part (top outside
                                the view) beside the columns become suspected tracks,
                                and each column counts as observed no deeper than
                                it stays wholly in view, nor gets a clearance
                                unless in view down to its surface
                                (judge.judge_frame's view_depth_m).
        ray_ends_world / ray_labels: (K, 3) / (K,) every matched ground point
                                and its class (default: the ground points).
        unmeasured_points_world: (U, 3) or None, surface points seen but not
                                measuring a height, see judge.judge_frame.
        free_depth_m:           (N,) float64 or None, the column depth seen over
                                its whole disk, see judge.judge_frame.
        leaning_points_world / leaning_labels: (L, 3) / (L,) or None, measured
                                points whose height may lean, see judge.judge_frame.
        """
        cond = check_shape(conductor_points_world, ["N", 3], "conductor_points_world")
        where = self.corridor.locate(cond)
        # The part of each support column outside the ground camera's view
        # was not observed, whatever rays crossed the rest of its disk.
        view_depth = (None if ground_view is None
                      else ground_view.column_depth_m(cond, self.judge_params.support_radius_m))
        judgement = judge_frame(
            int(frame_ts), cond, ground_points_world, ground_labels, self.ruleset,
            observed_depth_m=observed_depth_m, conductor_id=conductor_id,
            span_id=where.span_id, chainage_m=where.chainage_m,
            area=self.corridor.area_of(where.span_id), params=self.judge_params,
            column_reaches_surface=column_reaches_surface,
            unmeasured_points_world=unmeasured_points_world, free_depth_m=free_depth_m,
            view_depth_m=view_depth, leaning_points_world=leaning_points_world,
            leaning_labels=leaning_labels,
        )
        partial = []
        if ground_view is not None:
            ends = ground_points_world if ray_ends_world is None else ray_ends_world
            labels = ground_labels if ray_ends_world is None else ray_labels
            partial = find_partial_obstacles(
                judgement, ground_view, ends, labels, self.ruleset,
                area=self.corridor.area_of(where.span_id),
                column_radius_m=self.judge_params.support_radius_m,
                ground_points_world=ground_points_world, params=self.partial_params)
        update = self.tracker.update(judgement, partial) if partial else self.tracker.update(judgement)
        touched = _unique_tracks(update.new + update.updated)
        if self.store is not None:
            self.store.write_frame(self.run_id, judgement, touched)
        if self.hook is not None:
            self.hook.clearance_on_frame_judged(judgement=judgement, frame_ts=int(frame_ts))
            for track in update.newly_confirmed:
                self.hook.clearance_on_violation_confirmed(track=track)
        return FrameResult(judgement, touched, list(update.newly_confirmed), partial)

    def record_degraded(self, frame_ts: int, reason: str) -> None:
        """A frame set that cannot be judged: stored with its reason, the run goes on."""
        if self.store is not None:
            self.store.write_frame(self.run_id, None, (), degraded_reason=reason,
                                   frame_ts=int(frame_ts))
        if self.hook is not None:
            self.hook.clearance_on_frame_degraded(frame_ts=int(frame_ts), reason=reason)


def _unique_tracks(tracks: list[Track]) -> list[Track]:
    seen, out = set(), []
    for t in tracks:
        if t.id not in seen:
            seen.add(t.id)
            out.append(t)
    return out


def clearance_errors(judged: FrameJudgement, true_clearance_m: np.ndarray) -> np.ndarray:
    """Measured minus true clearance where a clearance was measured, (K,) float64."""
    ok = np.isfinite(judged.clearance_m)
    return judged.clearance_m[ok] - np.asarray(true_clearance_m, dtype=np.float64)[ok]
