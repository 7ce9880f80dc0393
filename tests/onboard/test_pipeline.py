"""Onboard perception chain: the pieces between the backends and the engine."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clearance_engine.onboard.pipeline import (
    _reconstruct,
    rays_on_both_sides,
    reconstruct_lines,
    reduce_cells,
)
from clearance_engine.plugins.line_3d import CatenaryFit, LineReconstruction
from clearance_engine.records import FrameEvidence


def test_reduce_cells_keeps_the_median_point_at_the_interquartile_mean_height():
    rng = np.random.default_rng(3)
    # One 0.25 m cell with 101 noisy points around z = 10, a second with 2 points.
    a = np.column_stack([rng.uniform(0.01, 0.24, 101), rng.uniform(0.01, 0.24, 101),
                         10.0 + rng.normal(0, 0.5, 101)])
    b = np.array([[1.1, 1.1, 30.0], [1.2, 1.2, 31.0]])
    pts = np.vstack([a, b])
    labels = np.r_[np.arange(101), np.full(2, 200)]
    out, lab, sparse = reduce_cells(pts, labels, 0.25, 3)
    assert out.shape == (1, 3) and lab.shape == (1,)
    # the thin cell measures nothing but is handed back as seen: its median point
    assert sparse.shape == (1, 3) and sparse[0, 2] == 31.0
    # plan position and class of the median point, height the mean of ranks 25..75
    med = np.argsort(a[:, 2])[50]
    assert out[0, :2].tolist() == a[med, :2].tolist() and lab[0] == med
    assert out[0, 2] == pytest.approx(np.sort(a[:, 2])[25:76].mean())
    # The maximum of the raw points lies far above the surface; the cell does not.
    assert a[:, 2].max() > 11.0 and abs(out[0, 2] - 10.0) < 0.2
    # trim 0.5: the median point itself
    out, _, _ = reduce_cells(pts, labels, 0.25, 3, trim=0.5)
    assert out[0].tolist() == a[med].tolist()


def test_interquartile_mean_cells_scatter_less_than_their_medians():
    # 2000 cells of 7 points (the pipeline's typical count), Gaussian height noise
    rng = np.random.default_rng(11)
    centres = np.column_stack([np.repeat(np.arange(50), 40), np.tile(np.arange(40), 50)]) * 0.25 + 0.125
    xy = np.repeat(centres, 7, axis=0) + rng.uniform(-0.1, 0.1, (len(centres) * 7, 2))
    pts = np.column_stack([xy, 5.0 + rng.normal(0, 0.1, len(xy))])
    iqm, _, _ = reduce_cells(pts, np.zeros(len(pts), int), 0.25, 6)
    med, _, _ = reduce_cells(pts, np.zeros(len(pts), int), 0.25, 6, trim=0.5)
    assert len(iqm) == len(med) == len(centres)
    assert np.std(iqm[:, 2] - 5.0) < 0.92 * np.std(med[:, 2] - 5.0)
    # and so the highest of a dozen cells (what the judge takes) reads less high
    top = lambda z: z[: len(z) // 12 * 12].reshape(-1, 12).max(axis=1).mean()
    assert top(iqm[:, 2] - 5.0) < 0.92 * top(med[:, 2] - 5.0)


def test_reduce_cells_rejects_a_trim_outside_its_range():
    from clearance_engine.errors import ClearanceError
    with pytest.raises(ClearanceError, match="ground_cell_trim"):
        reduce_cells(np.zeros((3, 3)), np.zeros(3, int), 0.25, 1, trim=0.6)


def test_reduce_cells_empty_and_single_point_cells():
    out, lab, sparse = reduce_cells(np.empty((0, 3)), np.empty(0, int), 0.25, 1)
    assert out.shape == (0, 3) and lab.shape == (0,) and sparse.shape == (0, 3)
    pts = np.array([[0.1, 0.1, 1.0], [5.1, 5.1, 2.0]])
    out, _, sparse = reduce_cells(pts, np.zeros(2, int), 0.25, 1)
    assert sorted(out[:, 2].tolist()) == [1.0, 2.0] and len(sparse) == 0


def test_sparse_cells_measure_nothing_but_withhold_the_clearance_beside_them():
    """Cells too thin to measure are dropped from the surface; their medians,
    handed to the judge as unmeasured, withhold the clearance to the field
    beside them (the crown's rays also end the observed column above it)."""
    from test_judge import RS, TREE

    from clearance_engine import records
    from clearance_engine.judging.judge import judge_frame

    g = (np.arange(-12, 12) + 0.5) * 0.25          # cell centres, 0.25 m cells
    xx, yy = np.meshgrid(g, g)
    centres = np.column_stack([xx.ravel(), yy.ravel()])
    rng = np.random.default_rng(7)
    crown = np.hypot(centres[:, 0], centres[:, 1]) < 0.45
    per_cell = np.where(crown, 4, 8)                  # the crown's rays: too few per cell
    xy = np.repeat(centres, per_cell, axis=0) + rng.uniform(-0.1, 0.1, (per_cell.sum(), 2))
    z = np.where(np.repeat(crown, per_cell), 17.0, 10.0) + rng.normal(0, 0.05, per_cell.sum())
    rays = np.column_stack([xy, z])
    cells, labels, sparse = reduce_cells(rays, np.full(len(rays), TREE), 0.25, 6)
    assert len(cells) == (~crown).sum() and len(sparse) == crown.sum()
    assert cells[:, 2].max() < 11.0 and sparse[:, 2].min() > 16.0

    cond = np.array([[0.0, 0.0, 20.0]])
    # As observed: the crown's rays end 3 m below the conductor. The column
    # check alone keeps it from safe; the hand-over also withholds the field's
    # 10 m, which is not the clearance.
    seen_to_crown = dict(observed_depth_m=np.array([3.0]), column_reaches_surface=np.array([True]))
    dropped = judge_frame(FrameEvidence.of(1, cond, cells, labels, **seen_to_crown), RS)
    assert dropped.status[0] == records.UNVERIFIED and dropped.clearance_m[0] == pytest.approx(10.0, abs=0.1)
    seen = judge_frame(FrameEvidence.of(1, cond, cells, labels, unmeasured_points_world=sparse, **seen_to_crown), RS)
    assert seen.status[0] == records.UNVERIFIED and np.isnan(seen.clearance_m[0])


class _Fake:
    """A line reconstructor returning one straight, level conductor 20 m long."""

    def reconstruct_lines(self, *args):
        fit = CatenaryFit(0, np.array([0.0, 0.0, 30.0]), np.array([1.0, 0.0, 0.0]),
                          np.array([0.0, -1.0, 0.0]), 0.0, 0.0, 0.0, -10.0, 10.0, 0.0, 0.05, 40, True)
        noisy = np.column_stack([np.linspace(-10, 10, 40), np.zeros(40), np.full(40, 33.0)])
        return LineReconstruction(noisy, np.zeros(40, np.int64), np.ones(40), np.zeros((40, 2)),
                                  np.ones(40), np.ones(40), (fit,))


def test_conductor_points_are_sampled_on_the_fitted_curve():
    pts, ids, sigma = _reconstruct(_Fake(), None, None, None, None, None, None, 0.5)
    assert len(pts) == 41 and set(ids.tolist()) == {0}
    np.testing.assert_allclose(sigma, 1.0)               # the line's median depth sigma
    np.testing.assert_allclose(pts[:, 2], 30.0)          # on the fit, not the raw rows at 33 m
    np.testing.assert_allclose(np.diff(pts[:, 0]), 0.5)


class _PicksyFake(_Fake):
    """Finds the line only from the profile image it accepts (records what it got)."""

    def __init__(self, accepts):
        self.accepts, self.seen = accepts, []

    def reconstruct_lines(self, cl_l, cl_r, calibration, prof_l, prof_r, up):
        self.seen.append(prof_l)
        if prof_l is self.accepts:
            return super().reconstruct_lines()
        return LineReconstruction(np.empty((0, 3)), np.empty(0, np.int64), np.empty(0), np.empty((0, 2)),
                                  np.empty(0), np.empty(0), ())


def test_lines_fall_back_to_the_detector_band_only_when_the_profile_gives_none():
    cl = np.zeros((8, 8), bool)
    cl[4, :] = True
    dog, band = np.zeros((8, 8), np.float32), np.ones((8, 8), np.float32)
    # the profile works: the band is never tried
    fake = _PicksyFake(accepts=dog)
    pts, ids, keep, coarse = reconstruct_lines(fake, None, None, (cl, cl), (dog, dog), (band, band), 0.5, 8)
    assert keep.all() and len(pts) == 41 and len(fake.seen) == 1 and not coarse.any()
    # a line whose depth is uncertain beyond the limit (the fake's: 1 m) is coarse
    _, _, _, coarse = reconstruct_lines(_PicksyFake(accepts=dog), None, None, (cl, cl), (dog, dog),
                                        (band, band), 0.5, 8, max_sigma_m=0.5)
    assert coarse.all()
    # a two-peaked bundle profile gives no line: the band does
    fake = _PicksyFake(accepts=band)
    pts, ids, keep, coarse = reconstruct_lines(fake, None, None, (cl, cl), (dog, dog), (band, band), 0.5, 8)
    assert keep.all() and len(pts) == 41 and [x is band for x in fake.seen] == [False, True] and coarse.all()
    # too few points from both: nothing kept
    pts, ids, keep, _ = reconstruct_lines(fake, None, None, (cl, cl), (dog, dog), (band, band), 0.5, 100)
    assert not keep.any()
    # no centreline in one image: nothing to fall back to
    fake = _PicksyFake(accepts=band)
    reconstruct_lines(fake, None, None, (cl, np.zeros_like(cl)), (dog, dog), (band, band), 0.5, 8)
    assert len(fake.seen) == 1


def test_cross_profile_peaks_on_the_line_not_on_the_drawn_band():
    from clearance_engine.onboard.pipeline import cross_profile

    h, w = 60, 80
    y = np.arange(h, dtype=np.float64)[:, None]
    centre = 30.4                                   # true sub-pixel centre row
    img = 200.0 - 120.0 * np.exp(-0.5 * ((y - centre) / 1.2) ** 2) * np.ones((1, w))
    img = np.clip(img, 0, 255).astype(np.uint8)
    centreline = np.zeros((h, w), bool)
    centreline[31, :] = True                        # the detector's row, 0.6 px off
    prof = cross_profile(img, centreline)
    col = prof[:, 40].astype(np.float64)
    assert col[:25].sum() == 0 and col[37:].sum() == 0          # only within the band
    rows = np.arange(h)
    peak = rows[np.argmax(col)]
    win = slice(peak - 2, peak + 3)
    est = (col[win] * rows[win]).sum() / col[win].sum()
    assert abs(est - centre) < 0.2
    assert cross_profile(img, np.zeros((h, w), bool)).max() == 0


def test_lines_off_the_design_conductors_are_dropped_and_the_rest_named(repo_root):
    from types import SimpleNamespace

    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig

    corridor = load_corridor(repo_root / "fixtures" / "flights" / "farmland-survey-s0" / "corridor.yaml")
    c = corridor.conductors[0]
    span = corridor.span(c.span_id)
    n = np.array([-span.direction[1], span.direction[0], 0.0])
    on = c.points_world(np.linspace(150.0, 160.0, 21))
    off = on + 30.0 * n                                       # 30 m beside: no conductor there
    pipe = SimpleNamespace(corridor=corridor, config=PipelineConfig())
    pts = np.vstack([on, off])
    line_id = np.r_[np.zeros(21, int), np.ones(21, int)]
    match = Pipeline.match_design(pipe, pts)
    assert np.all(match.plan_m[:21] < 1e-6) and np.all(match.conductor_id[:21] == c.id)
    keep = Pipeline.plausible_lines(pipe, match, line_id)
    # the line on the design conductor stays; one far beside every conductor is a wrong pairing
    assert np.all(match.plan_m[21:] > PipelineConfig().line_plan_gate_m)
    assert keep[:21].all() and not keep[21:].any()
    far = on + np.array([0.0, 0.0, 40.0])                    # 40 m above: not a conductor
    m2 = Pipeline.match_design(pipe, far)
    assert not Pipeline.plausible_lines(pipe, m2, np.zeros(21, int)).any()
    assert all(i is None for i in m2.conductor_id)


def test_plumb_line_roi_is_a_gapless_band_down_each_column():
    from types import SimpleNamespace

    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig

    # A camera at the origin looking along +y, image y down (-z): rect = (x, -z, y).
    f, cx, cy, h, w = 500.0, 320.0, 240.0, 480, 640
    pipe = SimpleNamespace(config=PipelineConfig(roi_half_width_px=10, roi_drop_m=30.0),
                           rect={1: SimpleNamespace(focal_px=f, cx_px=cx, cy_px=cy)},
                           world_to_rect=lambda k, pose, p: p[:, [0, 2, 1]] * [1.0, -1.0, 1.0])
    cond = np.array([[0.0, 30.0, 10.0]])      # drops 0.5 m apart project 8.3 rows apart
    roi = Pipeline.plumb_line_roi(pipe, 1, None, cond, (h, w))
    top, bottom = int(cy - f * 10.0 / 30.0), h      # v of the conductor, then off the image
    assert roi[top + 1:bottom, int(cx)].all()       # no gaps between the drop samples
    assert roi[300, int(cx) - 9:int(cx) + 10].all() and not roi[300, int(cx) + 12:].any()
    assert not roi[:top - 12].any()
    assert not Pipeline.plumb_line_roi(pipe, 1, None, np.empty((0, 3)), (h, w)).any()


def test_default_ground_options_build_a_refining_matcher():
    from clearance_engine.onboard.pipeline import PipelineConfig
    from clearance_engine.plugins.ground_stereo import SgbmGroundReconstructor

    backend = SgbmGroundReconstructor(**PipelineConfig().ground_options)   # the default backend
    assert backend.refine is not None and backend.stride_px == 3 and backend.min_depth_m == 10.0


class _FakeDetector:
    """Centreline on row ``line_row`` of the images whose first pixel is
    nonzero; records what it was asked."""

    def __init__(self, line_row=40, with_rows=True):
        self.line_row, self.calls = line_row, []
        if not with_rows:
            self.detect = self._detect_whole

    def _out(self, image, rows):
        h, w = image.shape[:2]
        prob, centre = np.zeros((h, w), np.float32), np.zeros((h, w), bool)
        if image[0, 0, 0]:
            centre[self.line_row, 5:w - 5] = True
            prob[self.line_row - 1:self.line_row + 2] = 0.9
        if rows is not None:
            prob[~rows], centre[~rows] = 0.0, False
        return prob, centre

    def detect(self, image, rows=None):
        self.calls.append((int(image[0, 0, 1]), rows))
        return self._out(image, rows)

    def _detect_whole(self, image):
        self.calls.append((int(image[0, 0, 1]), None))
        return self._out(image, None)


def _fake_pipeline(detector, margin=3):
    from clearance_engine import backends as bk
    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig

    pipe = object.__new__(Pipeline)
    pipe.config = PipelineConfig(right_rows_margin_px=margin)
    pipe.detector, pipe._pool, pipe._since_side, pipe._design_dz_m = detector, None, None, None
    pipe._detect_rows = "rows" in bk.abilities_of(bk.LINE_DETECTOR, detector)
    return pipe


def _image(lines: bool, tag: int):
    img = np.zeros((64, 48, 3), np.uint8)
    img[0, 0] = (255 if lines else 0, tag, 0)
    return img


def test_right_images_searched_only_in_the_left_centreline_rows():
    det = _FakeDetector(line_row=40)
    pipe = _fake_pipeline(det, margin=3)
    # pair 0 sees sky on the left (no line); pair 1 sees a line in both
    out = pipe._detect_lines({0: (_image(False, 1), _image(True, 2)),
                              1: (_image(True, 3), _image(True, 4))})
    assert [c[0] for c in det.calls] == [1, 3, 4]            # lefts first; right 2 skipped
    assert det.calls[0][1] is None and det.calls[1][1] is None
    rows = det.calls[2][1]
    assert rows.shape == (64,) and np.flatnonzero(rows).tolist() == list(range(37, 44))
    (_, _), (prob_r0, cl_r0) = out[0]
    assert prob_r0.shape == (64, 48) and not prob_r0.any() and not cl_r0.any()
    assert out[1][0][1][40].any() and out[1][1][1][40].any()
    assert list(out) == [0, 1]


def test_detector_without_rows_gets_the_whole_right_image():
    det = _FakeDetector(with_rows=False)
    pipe = _fake_pipeline(det)
    assert not pipe._detect_rows
    out = pipe._detect_lines({1: (_image(True, 3), _image(True, 4)),
                              0: (_image(False, 1), _image(True, 2))})
    assert [c[0] for c in det.calls] == [3, 1, 4] and all(r is None for _, r in det.calls)
    assert out[1][1][1].any() and not out[0][1][1].any()


def test_backends_that_take_rows_or_flags():
    from clearance_engine import backends as bk
    from clearance_engine.plugins.ground_stereo import (
        SgbmGroundReconstructor,
        SiftGroundReconstructor,
    )
    from clearance_engine.plugins.learned import LearnedLineDetector
    from clearance_engine.plugins.line_detection import ClassicalLineDetector

    assert bk.abilities_of(bk.LINE_DETECTOR, ClassicalLineDetector()) == {"rows"}
    # the learned detector's detect(image) has no rows: whole-image detection
    assert bk.abilities_of(bk.LINE_DETECTOR, object.__new__(LearnedLineDetector)) == frozenset()
    assert bk.abilities_of(bk.GROUND_RECONSTRUCTOR, SgbmGroundReconstructor()) == {"roi", "flags"}
    assert bk.abilities_of(bk.GROUND_RECONSTRUCTOR, object.__new__(SiftGroundReconstructor)) == {"roi"}


def test_pipeline_rejects_a_ground_cell_trim_outside_its_range_before_it_starts():
    from clearance_engine.errors import ClearanceError
    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig
    with pytest.raises(ClearanceError, match="PipelineConfig.ground_cell_trim"):
        Pipeline(None, None, PipelineConfig(ground_cell_trim=0.7))


def test_rays_on_both_sides_flags_cells_where_the_rays_end_on_one_side():
    """Rays cover the top half of the image (rows < 300): a cell whose
    vertical crosses that border, or leaves the image, collects rays from
    one side only; cells well inside the covered half, or far from any ray,
    pass (the latter collect no rays anyway)."""
    f, cx, cy, h, w = 3000.0, 399.5, 299.5, 600, 800
    up = np.array([0.0, -np.sqrt(0.5), -np.sqrt(0.5)])         # pitched 45 deg down
    uu, vv = np.meshgrid(np.arange(0, w, 3.0), np.arange(0, 300, 3.0))
    z = 40.0
    rays = np.column_stack([(uu.ravel() - cx) / f * z, (vv.ravel() - cy) / f * z, np.full(uu.size, z)])

    def cell(u, v):
        return np.array([(u - cx) / f * z, (v - cy) / f * z, z])

    cells = np.array([cell(400, 150), cell(400, 300), cell(400, 290), cell(400, 312), cell(400, 4),
                      cell(400, 520)])
    got = rays_on_both_sides(cells, up, rays, (f, cx, cy), (h, w), 1.0, 0.35, 0.3, grid_px=3)
    assert got.tolist() == [True, False, False, False, False, True]
    # a looser bound passes the cells a few rows off the border
    loose = rays_on_both_sides(cells, up, rays, (f, cx, cy), (h, w), 1.0, 0.35, 0.95, grid_px=3)
    assert loose[[0, 5]].all() and loose.sum() >= 3


def test_span_directions_reach_the_line_reconstructor_in_the_camera_frame(repo_root):
    """The design conductors' plan chords, one per span (its conductors are
    parallel to a few hundredths of a degree), handed to the line
    reconstructor as horizontal directions in the rectified camera frame."""
    import math

    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard.flight import open_flight
    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig, design_directions
    from clearance_engine.onboard.run import build_registry
    from clearance_engine.onboard.sources import RecordedFlightSource

    flight = repo_root / "fixtures" / "flights" / "farmland-survey-s0"
    corridor = load_corridor(flight / "corridor.yaml")
    spans, dirs = design_directions(corridor)
    assert [sp.id for sp in spans] == sorted({c.span_id for c in corridor.conductors})
    for sp, d in zip(spans, dirs):
        assert float(d @ sp.direction) > math.cos(math.radians(0.1))
    source = RecordedFlightSource(open_flight(flight))
    pipe = Pipeline(source.rig, corridor, PipelineConfig(), registry=build_registry())
    try:
        assert pipe._line_along                    # the default reconstructor takes along_cam
        pose = pipe._pose(next(iter(source)), 1)
        along = pipe._along_rect(1, pose)
        assert along.shape == (len(dirs), 3)
        np.testing.assert_allclose(np.linalg.norm(along, axis=1), 1.0)
        assert np.all(np.abs(along @ pipe._up_rect(1, pose)) < 1e-3)      # horizontal
        back = pipe.rect_to_world(1, pose, np.vstack([np.zeros(3), 10.0 * along[0]]))
        d = back[1] - back[0]
        assert abs(d[2]) < 0.01 and float(d[:2] @ dirs[0]) / np.linalg.norm(d[:2]) > math.cos(math.radians(0.1))
        assert pipe._along_rect(1, pose, reach_m=-1.0) is None             # no span that near
        # perceive hands them over, pair by pair, to a reconstructor that takes them
        real, handed = pipe.line3d, []

        class Recording:
            def reconstruct_lines(self, *args, along_cam=None):
                handed.append(along_cam)
                return real.reconstruct_lines(*args, along_cam=along_cam)

        pipe.line3d = Recording()
        pipe.perceive(next(iter(source)))
        assert len(handed) == len(PipelineConfig().line_pairs)
        np.testing.assert_allclose(handed[1], along)
    finally:
        pipe.close()


def test_a_stage_over_its_budget_k_frame_sets_in_a_row_is_logged_once(caplog):
    from clearance_engine.onboard.pipeline import BudgetWatch

    watch = BudgetWatch({"line_detection": 0.05, "ground_3d": 0.06}, k=3)
    slow, fast = {"line_detection": 0.08, "ground_3d": 0.01}, {"line_detection": 0.01, "ground_3d": 0.01}
    with caplog.at_level("WARNING"):
        hits = [watch.update(ts, t) for ts, t in enumerate([slow, slow, fast, slow, slow, slow, slow])]
    assert hits == [[], [], [], [], [], ["line_detection"], []]
    assert watch.over == {"line_detection": 6, "ground_3d": 0}
    assert watch.reported == [(5, "line_detection", 0.08)]
    assert "stage line_detection over its 50 ms budget for 3 frame sets in a row (frame set 5: 80 ms)" in caplog.text


def test_stage_budgets_fit_the_camera_rate_and_show_in_plugins_list():
    from clearance_engine import backends as bk
    from clearance_engine.onboard.pipeline import STAGES
    from clearance_engine.pluginmanager import list_plugins

    assert set(bk.STAGE_BUDGETS_S) == set(STAGES)
    assert sum(bk.STAGE_BUDGETS_S.values()) <= 0.2 + 1e-9          # 5 Hz
    details = {k: v for p in list_plugins() for k, v in p["details"].items()}
    assert details["line_detector:classical"]["budget_s"] == bk.STAGE_BUDGETS_S["line_detection"]
    assert details["ground_reconstructor:sgbm"]["stage"] == "ground_3d"
    assert sum(d["default"] for k, d in details.items() if k.startswith("line_detector:")) == 1


def test_left_images_are_searched_whole_every_n_frame_sets_and_in_predicted_rows_between():
    """Between whole searches a left image is searched in the rows a design
    conductor or the last centrelines predict (issue 22); with neither, not
    at all; the counters and rows are the pipeline's state (exact resume)."""
    import dataclasses

    det = _FakeDetector(line_row=40)
    pipe = _fake_pipeline(det, margin=3)
    pipe.config = dataclasses.replace(pipe.config, full_search_every=3, line_search_rows_px=5)
    pipe._design_samples, pipe._since_full, pipe._prev_rows = np.empty((0, 3)), {}, {}
    seen = []
    for tag in range(1, 7):
        det.calls.clear()
        rows = pipe._search_rows(None, 0, (64, 48))
        out = pipe._detect_lines({0: (_image(True, tag), _image(True, 100 + tag))}, {0: rows})
        pipe._prev_rows[0] = out[0][0][1].any(axis=1)
        left = [r for t, r in det.calls if t == tag]
        seen.append(None if rows is None else np.flatnonzero(rows).tolist())
        if rows is not None:
            assert left and left[0] is rows                         # the left image got the rows
    # whole searches: the 1st, then every 3rd from half a period on (3 // 2:
    # the 3rd, 6th), off the side band's frame sets (1st, 4th)
    assert [r is None for r in seen] == [True, False, True, False, False, True]
    assert seen[1] == seen[3] == list(range(35, 46))                # last centreline row 40 +- 5
    # the state round-trips what the next frame set depends on
    pipe.fusion = type("F", (), {"state": lambda self: {}, "restore": lambda self, s: None})()
    state = pipe.state()
    fresh = _fake_pipeline(_FakeDetector(line_row=40), margin=3)
    fresh.config = pipe.config
    fresh.fusion = pipe.fusion
    fresh._design_samples = np.empty((0, 3))
    fresh.restore_state(state)
    assert fresh._since_full == pipe._since_full
    assert (fresh._prev_rows[0] == pipe._prev_rows[0]).all()
    pipe._design_dz_m = 0.75
    fresh.restore_state(pipe.state())
    assert fresh._design_dz_m == 0.75
    # no prediction and nothing seen before: the pair is not searched
    pipe._prev_rows, pipe._since_full = {}, {0: 0}
    det.calls.clear()
    rows = pipe._search_rows(None, 0, (64, 48))
    out = pipe._detect_lines({0: (_image(True, 9), _image(True, 109))}, {0: rows})
    assert rows is not None and not rows.any() and det.calls == [] and not out[0][0][1].any()


def test_whole_line_searches_and_side_bands_meet_only_on_the_first_frame_set():
    """Issue 22 (p95 latency): with the defaults (both every 5th) the two
    heaviest steps of a frame set fall on different frame sets after the first."""
    pipe = _fake_pipeline(_FakeDetector(line_row=40))
    pipe._design_samples, pipe._since_full, pipe._prev_rows = np.empty((0, 3)), {}, {}
    whole, side = [], []
    for _ in range(16):
        whole.append(pipe._search_rows(None, 0, (64, 48)) is None)
        side.append(pipe._side_due())
    assert np.flatnonzero(whole).tolist() == [0, 3, 8, 13]
    assert np.flatnonzero(side).tolist() == [0, 5, 10, 15]


def test_after_a_measurement_the_search_band_follows_the_measured_sag_and_narrows():
    """Issue 22: design conductor rows are searched line_search_rows_m up and
    down until conductors are measured; then the design moved by their
    median height off it, line_search_tracked_m up and down."""
    import dataclasses
    from types import SimpleNamespace

    pipe = _fake_pipeline(_FakeDetector(line_row=40), margin=3)
    pipe.config = dataclasses.replace(pipe.config, full_search_every=100, line_search_rows_px=0,
                                      line_search_rows_m=4.0, line_search_tracked_m=1.5)
    # a conductor 20 m ahead at height 0; rectified y is down, depth is world y
    pipe._design_samples = np.column_stack([np.linspace(-2, 2, 9), np.full(9, 20.0), np.zeros(9)])
    pipe.rect = {0: SimpleNamespace(focal_px=100.0, cx_px=24.0, cy_px=32.0)}
    pipe._pose = lambda fs, k: None
    pipe.world_to_rect = lambda k, pose, p: np.column_stack([p[:, 0], -p[:, 2], p[:, 1]])
    pipe._prev_rows = {}

    def band(dz_m):
        pipe._design_dz_m, pipe._since_full = dz_m, {0: 0}
        rows = np.flatnonzero(pipe._search_rows(None, 0, (64, 48)))
        return int(rows.min()), int(rows.max())

    assert band(None) == (12, 52)              # 32 -+ 100 * 4 / 20
    assert band(0.0) == (24, 40)               # 32 -+ 100 * 1.5 / 20, floor / ceil
    assert band(1.0) == (19, 35)               # moved up by 100 * 1 / 20 rows
    pipe.config = dataclasses.replace(pipe.config, line_search_tracked_m=0.0)
    assert band(1.0) == (12, 52)               # 0: never narrowed


def test_not_measured_reason_names_where_a_seen_line_was_lost():
    from clearance_engine.onboard.pipeline import not_measured_reason
    from clearance_engine.records import LINE_NOT_MEASURED_REASONS as R

    line = np.zeros((8, 8), bool)
    line[3] = True
    none = np.zeros((8, 8), bool)
    t, f = np.array([True, True]), np.array([False, False])
    assert not_measured_reason(none, line, t, t, t) is None            # no line seen on the left
    assert not_measured_reason(line, line, t, t, t) is None            # measured
    assert not_measured_reason(line, none, f, None, None) == R[0]
    assert not_measured_reason(line, line, f, None, None) == R[1]
    assert not_measured_reason(line, line, t, f, f) == R[2]
    assert not_measured_reason(line, line, t, t, f) == R[3]


def test_a_line_seen_but_not_measured_is_a_counted_reason_in_the_run_summary(tmp_path):
    """The published fixture flight (256x192): its upper pair sees the
    conductors, but their depth is too uncertain to measure from; the run
    reports no measurement, and says why per frame set."""
    from clearance_engine.onboard.run import run_flight
    from clearance_engine.records import LINE_NOT_MEASURED_REASONS

    flight = Path(__file__).resolve().parents[2] / "fixtures" / "flights" / "farmland-published-s0"
    s = run_flight(flight, tmp_path / "p.db")
    assert s.measurements == 0 and s.judged >= 1
    assert s.lines_seen_not_measured and set(s.lines_seen_not_measured) <= set(LINE_NOT_MEASURED_REASONS)
    assert 1 <= sum(s.lines_seen_not_measured.values()) <= s.judged * 2      # two line pairs at most
    assert s.to_dict()["lines_seen_not_measured"] == s.lines_seen_not_measured


def test_the_side_band_is_matched_on_the_first_and_every_nth_frame_set_and_resumes_exactly():
    """Issue 23: the side band (wind swing, fall-in) is matched on a schedule
    whose counter is the pipeline's state, so a resumed run matches it on
    the same frame sets as an uninterrupted one."""
    import dataclasses

    pipe = _fake_pipeline(_FakeDetector(line_row=40))
    pipe.config = dataclasses.replace(pipe.config, side_band_every=3)
    pipe._since_side, pipe._since_full, pipe._prev_rows = None, {}, {}
    pipe.fusion = type("F", (), {"state": lambda self: {}, "restore": lambda self, s: None})()
    due = [pipe._side_due() for _ in range(4)]
    assert due == [True, False, False, True]
    state = pipe.state()
    fresh = _fake_pipeline(_FakeDetector(line_row=40))
    fresh.config, fresh.fusion = pipe.config, pipe.fusion
    fresh.restore_state(state)
    assert [fresh._side_due() for _ in range(5)] == [pipe._side_due() for _ in range(5)] == \
        [False, False, True, False, False]
    pipe.config = dataclasses.replace(pipe.config, side_band_every=0)
    assert not any(pipe._side_due() for _ in range(4))              # 0: never


def test_side_cells_are_kept_out_to_the_band_beyond_the_outermost_conductor(repo_root, monkeypatch):
    """_side_band keeps the matched cells within side_band_m of each span's
    outermost conductor and drops those beyond or off the line."""
    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig, _outer_offsets

    corridor = load_corridor(repo_root / "fixtures" / "flights" / "farmland-survey-s0" / "corridor.yaml")
    outer = _outer_offsets(corridor)
    span = corridor.spans[0]
    assert outer[span.id] == max(max(abs(c.attach_from[0]), abs(c.attach_to[0]))
                                 for c in corridor.conductors if c.span_id == span.id)
    u = span.direction
    normal = np.array([u[1], -u[0]])
    lateral = np.array([outer[span.id] + 2.0, outer[span.id] + 15.5, outer[span.id] + 16.5, -(outer[span.id] + 40.0)])
    xy = span.xy_at(np.full(4, 0.5 * span.length_m)) + lateral[:, None] * normal
    cells = np.column_stack([xy, np.full(4, 10.0)])
    pipe = object.__new__(Pipeline)
    pipe.config, pipe.corridor, pipe._outer_offset_m = PipelineConfig(), corridor, outer
    # the matcher and the reduction are exercised end to end elsewhere; here the kept band
    pipe.rect_to_world = lambda k, pose, p: cells
    import clearance_engine.onboard.pipeline as pl
    monkeypatch.setattr(pl, "reduce_cells", lambda ends, labels, *a, **k: (ends, labels, np.empty((0, 3))))
    kept, labels = pipe._side_band(1, None, np.zeros((4, 3)), np.zeros(4, np.uint8), np.ones(4, bool))
    got = np.round(np.abs(corridor.locate(kept).lateral_m) - outer[span.id], 1)
    assert sorted(got.tolist()) == [2.0, 15.5]


def test_the_per_frame_set_affine_map_agrees_with_the_exact_geodetic_chain(repo_root):
    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard.flight import open_flight
    from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig
    from clearance_engine.onboard.run import build_registry
    from clearance_engine.onboard.sources import RecordedFlightSource

    flight = repo_root / "fixtures" / "flights" / "farmland-survey-s0"
    source = RecordedFlightSource(open_flight(flight))
    pipe = Pipeline(source.rig, load_corridor(flight / "corridor.yaml"), PipelineConfig(),
                    registry=build_registry())
    try:
        rng = np.random.default_rng(3)
        pts = rng.uniform(-140.0, 140.0, (500, 3))
        pts[:, 2] = np.abs(pts[:, 2]) + 5.0                  # in front of the camera
        for fs in list(source)[:3]:
            for k in (0, 1):
                pose = pipe._pose(fs, k)
                exact = pipe.exact_rect_to_world(k, pose, pts)
                # within 5 mm out to 250 m (second order: the projection's plan terms)
                assert np.abs(pipe.rect_to_world(k, pose, pts) - exact).max() < 0.005
                assert np.abs(pipe.world_to_rect(k, pose, exact) - pts).max() < 0.005
                # heights: the Earth's curvature is put back (without it, 2.6 mm at 180 m)
                far = np.array([[180.0, 0.0, 10.0]])
                assert abs(pipe.rect_to_world(k, pose, far)[0, 2] - pipe.exact_rect_to_world(k, pose, far)[0, 2]) < 3e-4
    finally:
        pipe.close()


def test_points_matched_together_are_split_back_by_the_pixel_they_came_from():
    """The side band is matched in one call with the plumb-line bands; each
    point goes back to its part by the pixel it was triangulated from."""
    from clearance_engine.onboard.pipeline import _in_mask, _Pinhole

    calib = _Pinhole(400.0, 319.5, 239.5, 0.3)
    side = np.zeros((480, 640), bool)
    side[:, :200] = True
    ys, xs = np.mgrid[0:480:7, 0:640:7]
    z = np.linspace(12.0, 60.0, xs.size)
    pts = np.column_stack([(xs.ravel() - calib.cx_px) * z / calib.focal_px,
                           (ys.ravel() - calib.cy_px) * z / calib.focal_px, z])
    np.testing.assert_array_equal(_in_mask(pts, calib, side), xs.ravel() < 200)
    assert not _in_mask(pts, calib, None).any()
    behind = np.array([[2.0, 0.0, -5.0], [np.nan, 0.0, 10.0], [-500.0, 0.0, 10.0]])
    assert not _in_mask(behind, calib, side).any()          # behind, NaN, outside the image


def test_water_takes_its_surface_from_the_banks_or_proves_nothing():
    """Issue 21: a reflection on water matches below the surface (clearance
    read long, free space proved through the water). Water ends are raised
    up their rays to the lowest bank level within reach; with no bank seen
    they are dropped (unverified); ends above the bank level stay."""
    from clearance_engine.onboard.pipeline import RIVER_CLASS, water_from_banks

    rng = np.random.default_rng(0)
    camera = np.array([0.0, 0.0, 40.0])
    bank_xy = rng.uniform([-10, -10], [-4, 10], (400, 2))                   # banks west of x = -4
    bank = np.column_stack([bank_xy, 1.0 + 0.25 * (-4 - bank_xy[:, 0]) + rng.normal(0, 0.05, 400)])
    water_xy = rng.uniform([-4, -10], [0, 10], (300, 2))
    water = np.column_stack([water_xy, np.full(300, -1.5)])                 # reflections, 2.5 m deep
    water[:20, 2] = 2.0                                                     # debris above the level
    far = np.array([[30.0, 0.0, -1.5]])                                      # water with no bank near
    rays = np.vstack([bank, water, far])
    cls = np.r_[np.zeros(400, int), np.full(301, RIVER_CLASS)]
    out, kept, moved = water_from_banks(rays, cls, np.ones(len(rays), bool), camera, reach_m=4.0)
    assert not kept[-1] and kept[:-1].all()                                 # no bank: nothing proved
    assert np.array_equal(out[:400], bank) and not moved[:400].any()        # banks untouched
    assert not moved[400:420].any() and np.array_equal(out[400:420], water[:20])
    raised = out[420:700]
    near_edge = water_xy[20:, 0] < -3.0                                      # next to the bank's foot
    assert moved[420:700].all() and np.all(raised[:, 2] >= 0.9)
    assert np.abs(raised[near_edge, 2] - 1.0).max() < 0.3                   # the bank's foot, about 1.0 m
    # moved along its own ray: camera, old end and new end are collinear
    d_old, d_new = water[20:] - camera, raised - camera
    np.testing.assert_allclose(np.cross(d_old, d_new), 0.0, atol=1e-6)
    none = water_from_banks(water, np.full(300, RIVER_CLASS), np.ones(300, bool), camera, 4.0)
    assert not none[1].any()                                                # water alone: all dropped
