"""Pipeline.plausible_lines: a measured line runs along its design conductor in plan."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from clearance_engine.geo.corridor import load_corridor
from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig, design_angle


def _setup(repo_root):
    corridor = load_corridor(repo_root / "fixtures" / "flights" / "farmland-survey-s0" / "corridor.yaml")
    c = corridor.conductors[0]
    span = corridor.span(c.span_id)
    return SimpleNamespace(corridor=corridor, config=PipelineConfig()), c, span


def _design(pipe, pts):
    match = Pipeline.match_design(pipe, pts)
    return match.plan_by_conductor_m, match.chainage_m


def _turned(points, angle_deg):
    """Points turned in plan about their centre by angle_deg."""
    a = math.radians(angle_deg)
    R = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    cen = points.mean(axis=0)
    return (points - cen) @ R.T + cen


def test_a_line_across_its_design_conductor_is_not_plausible(repo_root):
    pipe, c, _ = _setup(repo_root)
    on = c.points_world(np.linspace(150.0, 154.0, 9))          # a 4 m fragment, as published
    for angle_deg, kept in ((0.0, True), (9.0, True), (49.0, False)):
        pts = _turned(on, angle_deg)
        match = Pipeline.match_design(pipe, pts)
        # within the plan gate either way: only the direction tells them apart
        assert np.median(match.plan_m) < pipe.config.line_plan_gate_m
        assert Pipeline.plausible_lines(pipe, match, np.zeros(9, int)).all()
        keep = Pipeline.plausible_lines(pipe, match, np.zeros(9, int), pts)
        assert keep.all() == kept, angle_deg


def test_direction_gate_widens_for_short_fragments(repo_root):
    pipe, c, _ = _setup(repo_root)
    cfg = pipe.config
    long_ = _turned(c.points_world(np.linspace(145.0, 155.0, 21)), 20.0)   # 10 m at 20 deg: off
    short = _turned(c.points_world(np.linspace(150.0, 152.0, 5)), 20.0)    # 2 m: direction uncertain
    for pts, kept in ((long_, False), (short, True)):
        _, length_m = design_angle(pipe.corridor, pts, *_design(pipe, pts))
        gate = cfg.line_direction_allowance_deg + 3 * math.degrees(
            math.atan2(math.sqrt(2) * cfg.max_line_sigma_m, length_m))
        assert (20.0 <= gate) == kept
        match = Pipeline.match_design(pipe, pts)
        ids = np.zeros(len(pts), int)
        # inside the plan gate: only the direction decides
        assert np.median(match.plan_m) <= cfg.line_plan_gate_m
        assert Pipeline.plausible_lines(pipe, match, ids, pts).all() == kept


def test_design_angle_of_a_line_on_its_conductor_is_zero(repo_root):
    pipe, c, _ = _setup(repo_root)
    pts = c.points_world(np.linspace(100.0, 110.0, 21))
    angle_deg, length_m = design_angle(pipe.corridor, pts, *_design(pipe, pts))
    assert angle_deg < 0.1 and abs(length_m - 10.0) < 0.2


def test_dz_is_taken_from_the_stacked_conductor_nearest_in_height(repo_root):
    """Issue 22's tracked search band reads each measured point's height off
    the design conductor nearest in height among those near it in plan:
    phases stacked on one tower share a plan line, so the one nearest in
    plan can be a phase metres above (here the top phase, listed first)."""
    pipe, top, _ = _setup(repo_root)
    s = np.linspace(150.0, 154.0, 9)
    low = next(o for o in pipe.corridor.conductors if o.span_id == top.span_id
               and np.abs(o.points_world(s) - top.points_world(s))[:, :2].max() < 1e-6
               and (top.points_world(s)[:, 2] - o.points_world(s)[:, 2]).min() > 10.0)
    for sag_error_m in (-1.2, 0.0, 2.0):
        pts = low.points_world(s) + [0.0, 0.0, sag_error_m]
        match = Pipeline.match_design(pipe, pts)
        assert np.allclose(match.dz_m, sag_error_m, atol=1e-6), sag_error_m
        assert (match.vertical_m > 8.0).all()                 # nearest in plan: the top phase
    far = low.points_world(s) + [40.0, 0.0, 0.0]              # off every conductor in plan
    assert np.isnan(Pipeline.match_design(pipe, far).dz_m).all()
