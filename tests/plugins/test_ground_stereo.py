"""Ground stereo (plugins/ground_stereo.py), its Middlebury evaluation
(plugins/evaluation/stereo.py) and the `stereo` CLI commands."""
from __future__ import annotations

import shutil
from dataclasses import dataclass

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from click.testing import CliRunner  # noqa: E402

from clearance_engine.backends import GROUND_RECONSTRUCTOR, GroundReconstructor  # noqa: E402
from clearance_engine.cli import stereo as cli_stereo  # noqa: E402
from clearance_engine.errors import PluginError, ShapeError  # noqa: E402
from clearance_engine.plugins import ground_stereo as gs  # noqa: E402
from clearance_engine.plugins.evaluation import stereo as se  # noqa: E402


def synthetic_pair(h=240, w=320, a=12.3, b=0.0, c=0.0, seed=0):
    """A textured rectified pair with left-view disparity d = a + b x + c y, px.

    Left(x, y) = T(x, y); right(x_r, y) = T(x_l, y) with x_l - d(x_l, y) =
    x_r, i.e. x_l = (x_r + a + c y) / (1 - b) (sub-pixel via bicubic remap).
    Returns (left uint8 (H, W), right uint8 (H, W), gt float64 (H, W) px).
    """
    rng = np.random.default_rng(seed)
    base = rng.random((h // 2 + 8, w // 2 + 8)).astype(np.float32)
    base = cv2.GaussianBlur(cv2.resize(base, (w + 16, h + 16), interpolation=cv2.INTER_CUBIC),
                            (0, 0), 1.0)
    base = (base - base.min()) / (base.max() - base.min()) * 255.0
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    left = cv2.remap(base, xs + 8, ys + 8, cv2.INTER_CUBIC)
    right = cv2.remap(base, (xs + a + c * ys) / (1 - b) + 8, ys + 8, cv2.INTER_CUBIC)
    gt = a + b * xs.astype(np.float64) + c * ys
    return (left.clip(0, 255).astype(np.uint8), right.clip(0, 255).astype(np.uint8), gt)


@pytest.fixture(scope="module")
def constant_pair():
    return synthetic_pair(a=12.3)


@pytest.fixture(scope="module")
def planar_pair():
    return synthetic_pair(a=10.0, b=0.02, c=0.01, seed=1)


@dataclass
class Calib:
    focal_px: float = 500.0
    cx_px: float = 160.0
    cy_px: float = 120.0
    baseline_m: float = 0.3


# ------------------------------------------------------------------ dense


@pytest.mark.parametrize("pair_name", ["constant_pair", "planar_pair"])
def test_dense_recovers_known_disparity(pair_name, request):
    left, right, gt = request.getfixturevalue(pair_name)
    res = gs.match_dense(left, right, max_disparity=31, fill_holes=True)
    assert res.strict.dtype == np.float32 and res.strict.shape == gt.shape
    err = np.abs(res.strict - gt)
    valid = np.isfinite(err)
    # Away from the occluded left strip (x < d) almost everything is matched...
    assert valid[:, 40:].mean() > 0.97
    # ...and to sub-pixel accuracy.
    assert np.mean(err[valid] <= 0.5) > 0.99
    assert np.median(err[valid]) < 0.25
    # Filled: complete, and the holes take plausible values.
    assert np.isfinite(res.filled).all()
    assert np.mean(np.abs(res.filled - gt) <= 1.0) > 0.99
    np.testing.assert_array_equal(res.filled[valid], res.strict[valid])


def test_strict_marks_unreliable_pixels_nan(constant_pair):
    left, right, gt = constant_pair
    left, right = left.copy(), right.copy()
    # A flat (textureless) patch, seen by both cameras.
    left[100:160, 150:230] = 128
    right[100:160, 138:218] = 128
    strict = gs.compute_disparity(left, right, max_disparity=31)
    filled = gs.compute_disparity(left, right, max_disparity=31, fill_holes=True)
    assert np.isnan(strict[110:150, 165:215]).all()
    assert np.isfinite(filled[110:150, 165:215]).all()
    # Left strip whose match would lie left of the right image (x < d = 12.3).
    assert np.isnan(strict[:, :8]).mean() > 0.9
    assert np.isfinite(filled[:, :8]).all()
    # Plain SGBM with the same range leaves its first numDisparities columns empty.
    plain = se.plain_sgbm(left, right, 32)
    assert np.isnan(plain[:, :32]).all()


def test_fill_takes_background_side():
    strict = np.array([[5.0, 5.0, np.nan, np.nan, 9.0, 9.0, np.nan]] * 7, np.float32)
    out = gs._fill_background(strict, np.ones(strict.shape, bool))
    np.testing.assert_allclose(out[3], [5, 5, 5, 5, 9, 9, 9])
    # Never across a gap of the ROI: the second run has no valid pixel.
    strict = np.array([[4.0, np.nan, 0, np.nan, np.nan, 7.0]] * 7, np.float32)
    region = np.array([[True, True, False, True, True, True]] * 7)
    out = gs._fill_background(strict, region)
    np.testing.assert_allclose(out[3], [4, 4, np.nan, 7, 7, 7])
    region[:, 5] = False
    out = gs._fill_background(strict, region)
    assert np.isnan(out[3, 2:]).all()


def test_roi_restricts_matching(planar_pair):
    left, right, gt = planar_pair
    roi = np.zeros(gt.shape, bool)
    roi[40:200, 150:190] = True              # a band, ~10 % of the image
    roi[30:60, 250:300] = True
    res = gs.match_dense(left, right, max_disparity=31, roi=roi, fill_holes=True, strip_rows=64)
    assert np.isnan(res.strict[~roi]).all() and np.isnan(res.filled[~roi]).all()
    assert np.isfinite(res.strict[roi]).mean() > 0.97
    assert np.mean(np.abs(res.strict[roi] - gt[roi]) <= 0.5) > 0.99
    assert np.isfinite(res.filled[roi]).all()


def test_an_roi_over_most_of_the_image_is_matched_as_the_whole_image_once(planar_pair, monkeypatch):
    """Issue 22: strips' margins over a wide ROI would cover more than the
    image (a survey frame's plumb bands: 1.4x); then one whole-image match,
    cut to the ROI, is the cheaper and equal answer. A thin band still
    matches in crops."""
    left, right, gt = planar_pair
    calls = []
    real = gs._match_crop
    monkeypatch.setattr(gs, "_match_crop", lambda gl, *a: calls.append(gl.shape) or real(gl, *a))
    wide = np.ones(gt.shape, bool)
    wide[:, 100:110] = False                                   # a conductor's strip cut out
    res = gs.match_dense(left, right, max_disparity=31, roi=wide, strip_rows=64)
    assert calls == [gt.shape]
    whole = gs.match_dense(left, right, max_disparity=31)
    np.testing.assert_array_equal(np.isnan(res.strict), np.isnan(whole.strict) | ~wide)
    np.testing.assert_array_equal(res.strict[wide & np.isfinite(res.strict)],
                                  whole.strict[wide & np.isfinite(res.strict)])
    calls.clear()
    band = np.zeros(gt.shape, bool)
    band[40:200, 150:170] = True
    gs.match_dense(left, right, max_disparity=31, roi=band, strip_rows=64)
    assert len(calls) == 4 and all(c[1] < gt.shape[1] for c in calls)      # 4 strips of 64 rows


def test_roi_touching_left_border_and_empty_roi(constant_pair):
    left, right, gt = constant_pair
    roi = np.zeros(gt.shape, bool)
    roi[:, 20:60] = True
    d = gs.compute_disparity(left, right, max_disparity=31, roi=roi)
    assert np.isnan(d[~roi]).all()
    assert np.mean(np.abs(d[roi] - gt[roi]) <= 0.5) > 0.97
    nothing = gs.compute_disparity(left, right, max_disparity=31, roi=np.zeros(gt.shape, bool))
    assert np.isnan(nothing).all()


def test_dense_input_errors(constant_pair):
    left, right, _ = constant_pair
    with pytest.raises(ShapeError):
        gs.compute_disparity(left, right[:, :-1], max_disparity=31)
    with pytest.raises(ShapeError):
        gs.compute_disparity(left.astype(np.float32), right, max_disparity=31)
    with pytest.raises(PluginError):
        gs.compute_disparity(left, right, max_disparity=0)
    with pytest.raises(ShapeError):
        gs.compute_disparity(left, right, max_disparity=31, roi=np.ones((3, 3), bool))
    with pytest.raises(PluginError):
        gs.compute_disparity(left, right, max_disparity=31, block_size=4)


def test_block_size_and_num_disparities_rules():
    assert gs.default_block_size((288, 384)) == 3
    assert gs.default_block_size((960, 1280)) == 5
    assert gs.default_block_size((2000, 3000)) == 11
    assert gs.num_disparities(15) == 16 and gs.num_disparities(16) == 32
    assert gs.num_disparities(60) == 64


# ------------------------------------------------------------------ sparse


def test_sift_sparse_points_have_correct_disparities(planar_pair):
    left, right, gt = planar_pair
    m = gs.match_sparse(left, right, max_disparity=31)
    n = len(m.disparity_px)
    assert n > 200                           # sparse, but plenty on texture
    assert m.points_left_px.shape == (n, 2) and m.disparity_px.shape == (n,)
    x, y = m.points_left_px[:, 0], m.points_left_px[:, 1]
    err = np.abs(m.disparity_px - (10.0 + 0.02 * x + 0.01 * y))
    assert np.median(err) < 0.2
    assert np.mean(err <= 0.5) > 0.95
    assert np.all(np.abs(m.row_diff_px) <= 1.0)           # epipolar check
    assert np.all((m.disparity_px >= 0) & (m.disparity_px <= 31))
    img = m.to_image(gt.shape)
    assert img.dtype == np.float32 and 0 < np.isfinite(img).sum() <= n


def test_sift_roi_and_disparity_range(constant_pair):
    left, right, _ = constant_pair
    roi = np.zeros(left.shape, bool)
    roi[:, 160:240] = True
    m = gs.match_sparse(left, right, max_disparity=31, roi=roi)
    assert len(m.disparity_px) > 20
    assert np.all((m.points_left_px[:, 0] >= 159) & (m.points_left_px[:, 0] <= 240))
    # The true disparity (12.3) is outside a 0..8 range: (almost) nothing survives.
    few = gs.match_sparse(left, right, max_disparity=8)
    assert len(few.disparity_px) < 0.05 * len(gs.match_sparse(left, right, max_disparity=31).disparity_px)


def test_right_view_mask_spreads_towards_smaller_x():
    m = np.zeros((2, 30), np.uint8)
    m[:, 20] = 255
    r = gs._right_view_mask(m, 5)
    np.testing.assert_array_equal(np.flatnonzero(r[0]), np.arange(15, 21))


def test_estimate_max_disparity_covers_truth(planar_pair):
    left, right, gt = planar_pair
    est = gs.estimate_max_disparity(left, right)
    assert gt.max() <= est <= 2.0 * gt.max()


# ------------------------------------------------------------------ backends


def test_backends_registered_and_follow_protocol():
    specs = {s.name: s for s in gs.clearance_register_ground_reconstructors()}
    assert set(specs) == {"sgbm", "sift"}
    for s in specs.values():
        assert s.kind == GROUND_RECONSTRUCTOR
        assert isinstance(s.factory(), GroundReconstructor)
    assert specs["sgbm"].priority > specs["sift"].priority
    with pytest.raises(PluginError, match="did you mean 'block_size'"):
        specs["sgbm"].factory(blok_size=5)
    with pytest.raises(PluginError):
        specs["sgbm"].factory(fill_holes=True)


def test_registry_resolves_the_backends_by_name():
    from clearance_engine import pluginmanager

    pm = pluginmanager.new_plugin_manager(allowlist="", entry_points=False, defaults=())
    pm.register(gs, name="ground_stereo")
    reg = pluginmanager.Registry.from_plugin_manager(pm)
    assert reg.names(GROUND_RECONSTRUCTOR) == ["sgbm", "sift"]
    assert reg.get(GROUND_RECONSTRUCTOR).name == "sgbm"           # the default
    assert isinstance(reg.create(GROUND_RECONSTRUCTOR, "sift", ratio=0.8),
                      gs.SiftGroundReconstructor)


@pytest.mark.parametrize("name", ["sgbm", "sift"])
def test_backend_triangulates_with_classes(name, constant_pair):
    left, right, _ = constant_pair
    calib = Calib()
    classes = np.zeros(left.shape, np.uint8)
    classes[:, 160:] = 2
    backend = gs.SgbmGroundReconstructor(max_disparity=31, stride_px=2) if name == "sgbm" \
        else gs.SiftGroundReconstructor(max_disparity=31)
    bgr_l, bgr_r = cv2.cvtColor(left, cv2.COLOR_GRAY2BGR), cv2.cvtColor(right, cv2.COLOR_GRAY2BGR)
    pts, cls = backend.reconstruct(bgr_l, bgr_r, classes, calib)
    assert pts.dtype == np.float64 and pts.shape[1] == 3 and len(pts) == len(cls) > 100
    z_true = calib.focal_px * calib.baseline_m / 12.3
    assert np.median(np.abs(pts[:, 2] - z_true)) < 0.02 * z_true
    # Back-projection lands on the pixel whose class was carried.
    u = pts[:, 0] * calib.focal_px / pts[:, 2] + calib.cx_px
    assert np.all(cls[u > 161] == 2) and np.all(cls[u < 159] == 0)
    # ROI: only points from the band.
    roi = np.zeros(left.shape, bool)
    roi[:, 200:260] = True
    pts_roi, _ = backend.reconstruct(bgr_l, bgr_r, classes, calib, roi=roi)
    u = pts_roi[:, 0] * calib.focal_px / pts_roi[:, 2] + calib.cx_px
    assert len(pts_roi) > 0 and np.all((u > 199) & (u < 260))


def test_min_depth_sets_the_range(constant_pair):
    left, right, _ = constant_pair
    calib = Calib()                               # f * B = 150 px m
    assert gs._max_disparity(calib, 64.0, 5.0) == pytest.approx(30.0)
    assert gs._max_disparity(calib, 64.0, None) == 64.0
    near = gs.SgbmGroundReconstructor(min_depth_m=150.0 / 31)   # range 31 px: finds d = 12.3
    pts = near.reconstruct(left, right, np.zeros(left.shape, np.uint8), calib)[0]
    z_true = 150.0 / 12.3
    assert np.mean(np.abs(pts[:, 2] - z_true) < 0.05 * z_true) > 0.99
    with pytest.raises(PluginError):
        gs.SgbmGroundReconstructor(min_depth_m=0.0)


# ------------------------------------------------------------------ evaluation


@pytest.fixture(scope="module")
def stereo_dir(shared_data):
    return shared_data / "stereo"


@pytest.mark.parametrize("pair", ["tsukuba", "venus", "motorcycle"])
def test_ours_beats_plain_sgbm_by_25_percent(pair, stereo_dir):
    r = se.evaluate_pair(se.load_pair(stereo_dir / pair))
    ours, strict, plain = r.score("ours"), r.score("ours strict"), r.score("plain SGBM")
    assert ours.bad_nonocc <= 0.75 * plain.bad_nonocc
    assert ours.bad_all < plain.bad_all
    assert ours.density == pytest.approx(100.0)
    # Strict keeps a validity mask and is more accurate where it answers.
    assert 80.0 < strict.density < 100.0
    assert strict.bad_nonocc_valid < ours.bad_nonocc_valid
    # Same disparity range for both (the pair's maximum, rounded up to 16).
    assert r.num_disp >= r.pair.max_disparity_px and r.num_disp % 16 == 0


def test_load_pair_sources(stereo_dir):
    t = se.load_pair(stereo_dir / "tsukuba")
    assert (t.max_disparity_px, t.max_source) == (15.0, "info.txt line 2")
    assert t.calibration is None
    m = se.load_pair(stereo_dir / "motorcycle")
    assert m.max_source == "ground truth max" and m.max_disparity_px >= np.nanmax(m.gt_disparity_px)
    assert m.calibration["focal_px"] == pytest.approx(994.978)
    assert m.masks["nonocc"].sum() < m.masks["all"].sum()


def test_png_ground_truth_decodes_like_npz(stereo_dir, tmp_path):
    src = stereo_dir / "tsukuba"
    for name in ("imL.png", "imR.png", "groundtruth.png", "nonocc.png", "all.png", "info.txt"):
        shutil.copy(src / name, tmp_path / name)
    png, npz = se.load_pair(tmp_path), se.load_pair(src)
    np.testing.assert_array_equal(png.gt_disparity_px, npz.gt_disparity_px)
    for k in ("nonocc", "all"):
        np.testing.assert_array_equal(png.masks[k], npz.masks[k])


def test_find_pairs_errors(tmp_path):
    with pytest.raises(PluginError):
        se.find_pairs(tmp_path)
    with pytest.raises(PluginError):
        se.find_pairs(tmp_path / "missing")


# ------------------------------------------------------------------ CLI


def _write_pair(tmp_path, left, right):
    lp, rp = tmp_path / "l.png", tmp_path / "r.png"
    cv2.imwrite(str(lp), left)
    cv2.imwrite(str(rp), right)
    return lp, rp


@pytest.mark.parametrize("extra", [["--max-disparity", "31"], ["--max-disparity", "31", "--fill-holes"],
                                   [], ["--backend", "sift", "--max-disparity", "31"]])
def test_cli_stereo_writes_float32_npy(extra, tmp_path, constant_pair):
    left, right, gt = constant_pair
    lp, rp = _write_pair(tmp_path, left, right)
    out = tmp_path / "disp.npy"
    res = CliRunner().invoke(cli_stereo.command, ["--left", str(lp), "--right", str(rp),
                                                  "--out", str(out), *extra])
    assert res.exit_code == 0, res.output
    d = np.load(out)
    assert d.dtype == np.float32 and d.shape == gt.shape
    valid = np.isfinite(d)
    assert valid.any() and np.mean(np.abs(d[valid] - gt[valid]) <= 0.5) > 0.95
    if "--fill-holes" in extra:
        assert valid.all()


def test_cli_stereo_size_mismatch_is_a_user_error(tmp_path, constant_pair):
    left, right, _ = constant_pair
    lp, rp = _write_pair(tmp_path, left, right[:, :-4])
    res = CliRunner().invoke(cli_stereo.command, ["--left", str(lp), "--right", str(rp),
                                                  "--out", str(tmp_path / "d.npy")])
    assert isinstance(res.exception, ShapeError)      # the main group turns it into exit 2
    assert not (tmp_path / "d.npy").exists()


def test_cli_eval_stereo_prints_table(stereo_dir):
    res = CliRunner().invoke(cli_stereo.eval_stereo, [str(stereo_dir / "tsukuba")])
    assert res.exit_code == 0, res.output
    assert "tsukuba" in res.output and "plain SGBM" in res.output and "bad-2 nonocc" in res.output
    res = CliRunner().invoke(cli_stereo.eval_stereo, [str(stereo_dir / "motorcycle"), "--json"])
    assert res.exit_code == 0, res.output
    import json
    rows = json.loads(res.output)
    assert {r["method"] for r in rows} == {"ours", "ours strict", "plain SGBM"}
    assert all(r["depth_mae_m"] is not None and r["depth_mae_m"] > 0 for r in rows)


# ------------------------------------------------------------------ plumb-line ROI


def test_plumb_line_roi_projects_the_column_below_a_conductor():
    calib = Calib()                                  # f 500, cx 160, cy 120
    shape = (240, 320)
    # Camera level, looking forward; a conductor 2 m above the axis, 20 m ahead.
    pts = np.array([[0.0, -2.0, 20.0], [np.nan, 0.0, 1.0]])
    roi = gs.plumb_line_roi(shape, pts, np.array([0.0, 9.81, 0.0]), calib, half_width_px=5)
    top = int(round(120 - 500 * 2.0 / 20.0))         # v of the conductor: 70
    assert roi[top + 1:, 160].all()                  # the column below it, to the image edge
    assert not roi[: top - 6, 160].any()             # nothing above the conductor
    assert roi[150, 155:166].all() and not roi[150, :150].any() and not roi[150, 171:].any()
    # A camera pitched so that "down" has a forward part: the line converges
    # to the vanishing point of gravity, still a band through the conductor.
    down = np.array([0.0, 1.0, -0.3])
    tilted = gs.plumb_line_roi(shape, np.array([[1.0, -2.0, 20.0]]), down, calib)
    assert tilted[top, 160 + 25] and 0.01 < tilted.mean() < 0.5
    assert not gs.plumb_line_roi(shape, np.zeros((0, 3)), down, calib).any()
    with pytest.raises(PluginError):
        gs.plumb_line_roi(shape, pts, np.zeros(3), calib)


def test_plumb_line_roi_feeds_the_matcher(planar_pair):
    left, right, gt = planar_pair
    calib = Calib()
    pts = np.array([[-3.0, -2.0, 20.0], [3.0, -2.0, 20.0]])
    roi = gs.plumb_line_roi(gt.shape, pts, np.array([0.0, 1.0, 0.0]), calib, half_width_px=10)
    d = gs.compute_disparity(left, right, max_disparity=31, roi=roi)
    assert np.isnan(d[~roi]).all() and np.mean(np.abs(d[roi] - gt[roi]) <= 0.5) > 0.97


def test_cli_stereo_unreadable_image_is_a_user_error(tmp_path):
    bad = tmp_path / "l.png"
    bad.write_text("not an image")
    res = CliRunner().invoke(cli_stereo.command, ["--left", str(bad), "--right", str(bad),
                                                  "--out", str(tmp_path / "d.npy")])
    assert isinstance(res.exception, PluginError) and "cannot read image" in str(res.exception)


def test_pixels_at_a_disparity_jump_are_dropped_and_flat_ones_kept():
    from clearance_engine.plugins.ground_stereo import drop_disparity_edges

    d = np.full((40, 60), 10.0, np.float32)
    d[:, 30:] = 20.0                         # a foreground edge at column 30
    d[0:5, 0:5] = np.nan
    out = drop_disparity_edges(d, 1.0, 3)
    assert np.isnan(out[:, 26:34]).all()     # the jump and 3 px each side
    assert np.isfinite(out[10:, :25]).all() and np.isfinite(out[:, 36:]).all()
    # Next to unmatched pixels there is no jump.
    assert np.isfinite(out[6:10, 0:10]).all()
    flat = np.full((10, 10), 5.0, np.float32)
    assert np.array_equal(drop_disparity_edges(flat, 1.0, 3), flat)


def test_points_on_a_disparity_ramp_are_seen_but_do_not_measure(monkeypatch):
    # A crown edge that block matching ramped into its background (0.15 px per
    # px: 0.3 px between neighbours 2 px apart), a flat ground beside it and a
    # true jump: the ramp's points come back flagged, the jump's not at all.
    d = np.full((40, 90), 10.0, np.float32)
    d[:, 30:40] = 10.0 + 0.15 * np.arange(1, 11, dtype=np.float32)
    d[:, 40:60] = 11.5
    d[:, 60:] = 14.0                                     # a 2.5 px jump at column 60
    backend = gs.SgbmGroundReconstructor(max_disparity=31, measure_jump_px=0.2, edge_margin_px=3)
    monkeypatch.setattr(backend, "disparity", lambda *a, **k: d.copy())
    img = np.zeros((40, 90, 3), np.uint8)
    classes = np.zeros((40, 90), np.uint8)
    calib = Calib()
    pts, cls, measures = backend.reconstruct(img, img, classes, calib, flags=True)
    assert len(pts) == len(cls) == len(measures) and measures.dtype == bool
    u = np.round(pts[:, 0] * calib.focal_px / pts[:, 2] + calib.cx_px).astype(int)
    assert not measures[(u >= 30) & (u < 40)].any()            # the ramp
    assert measures[u < 25].all() and measures[(u >= 44) & (u < 55)].all()   # flat either side
    assert not ((u >= 57) & (u < 63)).any()                     # the jump and its margin: dropped
    # without flags: the same points, and the protocol's pair
    pts2, cls2 = backend.reconstruct(img, img, classes, calib)
    assert np.array_equal(pts, pts2) and np.array_equal(cls, cls2)
    plain = gs.SgbmGroundReconstructor(max_disparity=31, edge_margin_px=3)
    monkeypatch.setattr(plain, "disparity", lambda *a, **k: d.copy())
    assert plain.reconstruct(img, img, classes, calib, flags=True)[2].all()
    with pytest.raises(PluginError, match="measure_jump_px"):
        gs.SgbmGroundReconstructor(measure_jump_px=2.0)


# ------------------------------------------------------------------ sub-pixel refinement


def _fraction_bias(err, gt, bins=8):
    """Largest |median error| over the bins of the true disparity's fractional part."""
    frac = np.floor((gt % 1.0) * bins).astype(int)
    return max(abs(np.median(err[frac == b])) for b in range(bins) if (frac == b).sum() > 50)


def test_refinement_removes_sgm_pixel_locking(planar_pair):
    left, right, gt = planar_pair                 # d = 10 + 0.02 x + 0.01 y: every fraction
    sgm = gs.match_dense(left, right, max_disparity=31).strict
    ref = gs.match_dense(left, right, max_disparity=31, refine=True).strict
    both = np.isfinite(sgm) & np.isfinite(ref)
    assert both.sum() > 0.9 * np.isfinite(sgm).sum()          # refinement keeps the pixels
    e_sgm, e_ref = (sgm - gt)[both], (ref - gt)[both]
    # SGM's parabola is pulled towards integer disparities; the fit is not.
    assert _fraction_bias(e_sgm, gt[both]) > 0.05
    assert _fraction_bias(e_ref, gt[both]) < 0.5 * _fraction_bias(e_sgm, gt[both])
    assert np.median(np.abs(e_ref)) < 0.5 * np.median(np.abs(e_sgm))
    assert np.median(np.abs(e_ref)) < 0.05


def test_refinement_ignores_a_brightness_offset(planar_pair):
    left, right, gt = planar_pair
    brighter = np.clip(right.astype(np.int16) + 20, 0, 255).astype(np.uint8)
    start = (gt + 0.3).astype(np.float32)                     # a start 0.3 px off
    ref = gs.refine_disparity(left, brighter, start)
    inner = (slice(20, -20), slice(40, -20))
    err = np.abs(ref[inner] - gt[inner])
    assert np.isfinite(ref[inner]).mean() > 0.95
    assert np.median(err[np.isfinite(err)]) < 0.05


def test_refinement_rejects_wrong_inputs_and_keeps_what_it_cannot_judge(planar_pair):
    left, right, gt = planar_pair
    start = gt.astype(np.float32).copy()
    start[100:140, 150:200] += 3.0                            # SGM locked onto a wrong match
    start[10:20, 60:80] = np.nan                              # a hole stays a hole
    ref = gs.refine_disparity(left, right, start)
    assert np.isnan(ref[110:130, 160:190]).mean() > 0.9
    assert np.isnan(ref[10:20, 60:80]).all()
    # Without texture there is no signal: the input value stays.
    flat_l, flat_r = np.full_like(left, 90), np.full_like(right, 90)
    d = np.full(left.shape, 7.25, np.float32)
    np.testing.assert_array_equal(gs.refine_disparity(flat_l, flat_r, d), d)


def test_refinement_options_are_checked():
    with pytest.raises(PluginError, match="window_px"):
        gs.SgbmGroundReconstructor(refine={"windw_px": 9})
    with pytest.raises(PluginError, match="odd"):
        gs.RefineParams(window_px=8)
    with pytest.raises(PluginError):
        gs.match_dense(np.zeros((32, 32), np.uint8), np.zeros((32, 32), np.uint8),
                       max_disparity=8, refine="yes")
    assert gs.SgbmGroundReconstructor(refine=True).refine == gs.RefineParams()
    assert gs.SgbmGroundReconstructor(refine={"iterations": 2}).refine.iterations == 2
    assert gs.SgbmGroundReconstructor().refine is None


def test_refined_backend_triangulates_closer_to_the_truth(planar_pair):
    left, right, gt = planar_pair
    calib = Calib()
    classes = np.zeros(left.shape, np.uint8)
    roi = np.zeros(left.shape, bool)
    roi[30:210, 60:300] = True
    z_err = {}
    for refine in (None, True):
        pts, _ = gs.SgbmGroundReconstructor(max_disparity=31, refine=refine).reconstruct(
            left, right, classes, calib, roi=roi)
        u = np.round(pts[:, 0] * calib.focal_px / pts[:, 2] + calib.cx_px).astype(int)
        v = np.round(pts[:, 1] * calib.focal_px / pts[:, 2] + calib.cy_px).astype(int)
        z_true = calib.focal_px * calib.baseline_m / gt[v, u]
        z_err[refine] = np.median(np.abs(pts[:, 2] - z_true))
    assert z_err[True] < 0.5 * z_err[None]


def test_sgm_options_are_match_dense_keywords(planar_pair):
    left, right, _ = planar_pair
    # the same option by keyword and by SgmOptions' default: the same map
    a = gs.match_dense(left, right, max_disparity=31, uniqueness_ratio=gs.SgmOptions().uniqueness_ratio).strict
    b = gs.match_dense(left, right, max_disparity=31).strict
    assert np.array_equal(a, b, equal_nan=True)
    stricter = gs.match_dense(left, right, max_disparity=31, min_texture=50.0).strict
    assert np.isfinite(stricter).sum() < np.isfinite(b).sum()
    with pytest.raises(TypeError, match="blok_size"):
        gs.match_dense(left, right, max_disparity=31, blok_size=5)
    with pytest.raises(PluginError, match="did you mean 'strip_rows'"):
        gs.SgbmGroundReconstructor(strip_row=64)


def test_a_right_view_exposed_apart_is_matched_after_its_histogram_is_mapped(planar_pair):
    """Issue 21: two cameras may expose apart (their own auto exposure or
    gain; the simulator's pairs differ by up to 0.4 EV). The matcher compares gray levels, so
    the right view's histogram is mapped onto the left's first; a pair
    exposed alike is left exactly as it is."""
    left, right, gt = planar_pair
    dark = np.clip(255.0 * (right / 255.0) ** 1.6 * 0.45, 0, 255).astype(np.uint8)   # -1.2 EV, gamma 1.6
    mapped = gs.match_histogram(dark, left)
    inner = np.zeros(gt.shape, bool)
    inner[20:-20, 60:-20] = True                   # the right view's edge holds the fixture's black border
    assert np.abs(mapped.astype(int) - right.astype(int))[inner].mean() < 3.0
    def good(res):
        return float(np.mean(np.abs(res.strict[inner] - gt[inner]) <= 0.5))
    off = gs.match_dense(left, dark, max_disparity=31, histogram_levels=0)
    on = gs.match_dense(left, dark, max_disparity=31)
    assert good(on) > 0.95 and good(off) < 0.5 * good(on)
    same = gs.match_dense(left, right, max_disparity=31)
    plain = gs.match_dense(left, right, max_disparity=31, histogram_levels=0)
    np.testing.assert_array_equal(same.strict, plain.strict)             # alike: untouched
