"""Classical power line detector, its evaluation and its CLI commands."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from clearance_engine.backends import LINE_DETECTOR, LineDetector
from clearance_engine.cli.detect import command as detect_command
from clearance_engine.cli.detect import eval_detection
from clearance_engine.errors import ClearanceError, ShapeError
from clearance_engine.plugins import line_detection as ld
from clearance_engine.plugins.evaluation import detection as le


def _textured(h=360, w=540, seed=0):
    """Ground-like clutter: smooth blobs, short random strokes, noise."""
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(60, 200, (h // 8, w // 8)).astype(np.float32), (0, 0), 1.5)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    for _ in range(60):                      # short strokes: clutter, not conductors
        x, y = rng.integers(0, w), rng.integers(0, h)
        a = rng.uniform(0, math.pi)
        ln = rng.uniform(8, 30)
        cv2.line(img, (int(x), int(y)), (int(x + ln * math.cos(a)), int(y + ln * math.sin(a))),
                 float(rng.uniform(40, 220)), 2)
    img += rng.normal(0, 4, img.shape).astype(np.float32)
    return img


def _synthetic(seed=0):
    """Three dark conductors and one bright one, nearly parallel, across a
    textured background. Returns the BGR image and the (x0, y0, x1, y1) lines."""
    img = _textured(seed=seed)
    lines = [(0, 60, 539, 100), (0, 150, 539, 180), (0, 250, 539, 270), (0, 320, 539, 300)]
    for i, (x0, y0, x1, y1) in enumerate(lines):
        val = 255.0 if i == 3 else 15.0
        cv2.line(img, (x0, y0), (x1, y1), val, 3, lineType=cv2.LINE_AA)
    img = np.clip(img, 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), lines


def _dist_to_lines(shape, lines):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    d = np.full(shape, np.inf)
    for x0, y0, x1, y1 in lines:
        nx, ny = -(y1 - y0), (x1 - x0)
        n = math.hypot(nx, ny)
        d = np.minimum(d, np.abs((xx - x0) * nx + (yy - y0) * ny) / n)
    return d


def test_detector_finds_thin_lines_on_texture():
    img, lines = _synthetic()
    prob, centre = ld.ClassicalLineDetector().detect(img)
    d = _dist_to_lines(prob.shape, lines)
    # every conductor is covered along most of the image width
    for x0, y0, x1, y1 in lines:
        xs = np.arange(10, 530)
        ys = np.rint(y0 + (y1 - y0) * (xs - x0) / (x1 - x0)).astype(int)
        hit = [centre[max(y - 2, 0):y + 3, x].any() for x, y in zip(xs, ys)]
        assert np.mean(hit) > 0.9
    # few centreline pixels away from the conductors
    assert (d[centre] > 3).mean() < 0.05
    assert (prob[d > 6] > 0.5).mean() < 0.005


def test_output_contract():
    img, _ = _synthetic(seed=3)
    det = ld.ClassicalLineDetector()
    assert isinstance(det, LineDetector)
    prob, centre = det.detect(img)
    assert prob.shape == centre.shape == img.shape[:2]
    assert prob.dtype == np.float32 and centre.dtype == bool
    assert prob.min() >= 0 and prob.max() <= 1 and prob.max() > 0.5
    assert not (centre & (prob == 0)).any()
    # 1 px wide: thinning removes nothing more
    assert np.array_equal(cv2.ximgproc.thinning(centre.astype(np.uint8) * 255) > 0, centre)


def test_blank_and_bad_input():
    prob, centre = ld.ClassicalLineDetector().detect(np.full((120, 200, 3), 128, np.uint8))
    assert prob.max() == 0 and not centre.any()
    with pytest.raises(ShapeError):
        ld.ClassicalLineDetector().detect(np.zeros((50, 50), np.uint8))
    with pytest.raises(ClearanceError):
        ld.ClassicalLineDetector(no_such_option=1)


def test_large_image_processed_downscaled_keeps_size():
    img, lines = _synthetic(seed=5)
    big = cv2.resize(img, (1280, 960), interpolation=cv2.INTER_LINEAR)
    prob, centre = ld.ClassicalLineDetector().detect(big)
    assert prob.shape == (960, 1280)
    scaled = [(x0 * 1280 / 540, y0 * 960 / 360, x1 * 1280 / 540, y1 * 960 / 360)
              for x0, y0, x1, y1 in lines]
    d = _dist_to_lines(prob.shape, scaled)
    assert centre.sum() > 3 * 1200
    assert (d[centre] > 6).mean() < 0.05


def test_registered_as_line_detector_plugin():
    specs = ld.clearance_register_line_detectors()
    assert [(s.kind, s.name) for s in specs] == [(LINE_DETECTOR, "classical")]
    assert isinstance(specs[0].factory(), LineDetector)


def test_outline_is_band_boundary():
    line = ld.DetectedLine(np.array([[10.0, 50.0], [190.0, 50.0]]), 3.0, 0.8, 0.0)
    o = ld.outline([line], (100, 200))
    col = np.nonzero(o[:, 100])[0]
    assert list(col) == [47, 53] and np.allclose(o[col, 100], 0.8)
    thin = ld.DetectedLine(np.array([[10.0, 50.0], [190.0, 50.0]]), 0.5, 0.8, 0.0)
    assert np.count_nonzero(ld.outline([thin], (100, 200))[:, 100]) == 1


def _pld(shared_data):
    root = shared_data / "pld-uav"
    if not root.is_dir():
        pytest.fail(f"PLD-UAV not found at {root}")
    return root


def test_beats_canny_on_real_photos(shared_data):
    root = _pld(shared_data)
    pairs = le.load_pairs(root / "PLDU")[:2] + le.load_pairs(root / "PLDM")[:2]
    fns = le.method_maps()
    masks = [m for _, _, m in pairs]
    scores = {k: le.score_maps([fns[k](img) for _, img, _ in pairs], masks, nthresh=9)
              for k in ("ours", "canny", "lsd")}
    assert scores["ours"].ods_f > scores["canny"].ods_f + 0.15
    assert scores["ours"].ods_f > scores["lsd"].ods_f
    assert scores["ours"].ods_f > 0.5


def test_cli_detect_writes_pngs_of_input_size(tmp_path):
    src = tmp_path / "photos"
    src.mkdir()
    img, _ = _synthetic(seed=1)
    cv2.imwrite(str(src / "a.jpg"), img)
    cv2.imwrite(str(src / "b.png"), cv2.resize(img, (300, 200)))
    (src / "notes.txt").write_text("not an image")
    out = tmp_path / "maps"
    res = CliRunner().invoke(detect_command, ["--images", str(src), "--out", str(out)])
    assert res.exit_code == 0, res.output
    a = cv2.imread(str(out / "a.png"), cv2.IMREAD_UNCHANGED)
    b = cv2.imread(str(out / "b.png"), cv2.IMREAD_UNCHANGED)
    assert a.dtype == np.uint8 and a.shape == (360, 540) and a.max() > 128
    assert b.shape == (200, 300)
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "b.png"]


def test_cli_detect_errors(tmp_path):
    res = CliRunner().invoke(detect_command, ["--images", str(tmp_path / "nope"),
                                              "--out", str(tmp_path / "o")])
    assert isinstance(res.exception, ClearanceError)
    res = CliRunner().invoke(detect_command, ["--images", str(tmp_path), "--out",
                                              str(tmp_path / "o"), "--backend", "nope"])
    assert isinstance(res.exception, ClearanceError)


def test_cli_eval_detection_prints_table(tmp_path):
    ds = tmp_path / "set"
    (ds / "images").mkdir(parents=True)
    (ds / "masks").mkdir()
    for i in range(2):
        img, lines = _synthetic(seed=10 + i)
        mask = np.zeros(img.shape[:2], np.uint8)
        for x0, y0, x1, y1 in lines:
            cv2.line(mask, (x0, y0), (x1, y1), 255, 1)
        cv2.imwrite(str(ds / "images" / f"{i}.png"), img)
        cv2.imwrite(str(ds / "masks" / f"{i}.png"), mask)
    res = CliRunner().invoke(eval_detection, [str(ds), "--nthresh", "5"])
    assert res.exit_code == 0, res.output
    rows = {ln.split()[0]: ln.split()[1:] for ln in res.output.splitlines()
            if ln.split() and ln.split()[0] in ("ours", "canny", "lsd")}
    assert set(rows) == {"ours", "canny", "lsd"}
    assert all(len(v) == 5 for v in rows.values())
    assert "set (2 images)" in res.output
    assert float(rows["ours"][0]) > float(rows["canny"][0])
    res = CliRunner().invoke(eval_detection, [str(tmp_path / "missing")])
    assert isinstance(res.exception, ClearanceError)


def test_half_resolution_scale_matches_full_resolution(monkeypatch):
    # a dark bar 8 px wide: its scale (4 px) is filtered on the half-resolution copy
    img = np.full((120, 160), 180.0, np.float32)
    img[56:64, :] = 60.0
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    assert 4.0 > ld.HALF_RES_SIGMA_PX
    r_half, n_half, s_half = ld.ridge_response(img, (4.0,), 1.0)
    monkeypatch.setattr(ld, "HALF_RES_SIGMA_PX", 99.0)
    r_full, n_full, _ = ld.ridge_response(img, (4.0,), 1.0)
    col_h, col_f = r_half[:, 80], r_full[:, 80]
    assert abs(int(np.argmax(col_h)) - int(np.argmax(col_f))) <= 1
    # the half-resolution grid samples an off-grid centre up to 1 full px
    # away, where the gradient term bites: lower, but not by more than ~25 %
    assert 0.75 * col_f.max() < col_h.max() <= 1.05 * col_f.max()
    assert col_f.max() > 40                      # the bar responds at all
    y = int(np.argmax(col_h))
    # across-line direction is vertical (pi/2) in both
    assert abs(abs(math.sin(n_half[y, 80])) - 1) < 0.02 and abs(abs(math.sin(n_full[y, 80])) - 1) < 0.02
    assert s_half[y, 80] == pytest.approx(4.0)


@pytest.mark.parametrize("seed", [0, 2])
def test_long_faint_conductor_over_clutter_gets_a_centreline(seed):
    """A 1-px conductor 50 gray levels dark across cluttered ground (the lower
    pair's case): its evidence grows with its length, so it reaches the
    centreline mask; short clutter strokes of any contrast do not."""
    img = _textured(seed=seed)
    m = np.zeros(img.shape, np.float32)
    cv2.line(m, (0, 120), (539, 200), 1.0, 1, lineType=cv2.LINE_AA)
    bgr = cv2.cvtColor(np.clip(img - 50.0 * m, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    det = ld.ClassicalLineDetector()
    lines, shape = det.detect_lines(bgr)
    _, centre = ld.render(lines, shape, det.params.centre_confidence)
    xs = np.arange(10, 530)
    ys = np.rint(120 + 80 * xs / 539).astype(int)
    hit = [centre[y - 2:y + 3, x].any() for x, y in zip(xs, ys)]
    assert np.mean(hit) > 0.8
    d = _dist_to_lines(centre.shape, [(0, 120, 539, 200)])
    assert (d[centre] > 3).mean() < 0.02          # the 60 clutter strokes stay out
    # without the length evidence the same conductor scores lower (on the
    # fixed contrast term: against its flanks' level, snr_ref, it is sure either way)
    conf = max(ln.confidence for ln in ld.ClassicalLineDetector(snr_ref=0).detect_lines(bgr)[0])
    conf0 = max(ln.confidence for ln in
                ld.ClassicalLineDetector(length_evidence=0, snr_ref=0).detect_lines(bgr)[0])
    assert conf >= det.params.centre_confidence and conf > conf0 + 0.05


def _flight_frames(repo_root, flight, cams):
    base = repo_root / "fixtures" / "flights" / flight
    out = []
    for cam in cams:
        for p in sorted((base / "mav0" / cam / "data").glob("*.png")):
            mask = cv2.imread(str(base / "groundtruth" / "masks" / cam / p.name), cv2.IMREAD_GRAYSCALE)
            out.append((cv2.imread(str(p)), mask > 0))
    assert out, f"no frames in {base}"
    return out


def test_rendered_flight_centrelines_on_conductors_and_none_on_clutter(repo_root):
    """Small rendered flights (scale 0.2, 256x192) with the renderer's
    conductor masks: the upper pair's conductors against sky come out as
    centrelines on the conductors; frames without conductors (ground with
    trees, road, crop rows; sky) give no centreline at all."""
    from clearance_engine.evaluation.metrics_detection import thin

    det = ld.ClassicalLineDetector()
    tp = n_pred = rec = n_true = 0
    for img, mask in _flight_frames(repo_root, "farmland-published-s0", ("cam0", "cam1")):
        _, centre = det.detect(img)
        dist_mask = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
        dist_centre = cv2.distanceTransform((~centre).astype(np.uint8), cv2.DIST_L2, 5)
        skel = thin(mask)
        tp += int((centre & (dist_mask <= 1.5)).sum())
        n_pred += int(centre.sum())
        rec += int((skel & (dist_centre <= 1.5)).sum())
        n_true += int(skel.sum())
    assert n_true > 0 and tp / n_pred > 0.95 and rec / n_true > 0.9
    empty = _flight_frames(repo_root, "farmland-published-s0", ("cam2", "cam3")) \
        + _flight_frames(repo_root, "farmland-survey-s0", ("cam0", "cam1"))
    for img, mask in empty:
        assert not mask.any()
        assert not det.detect(img)[1].any()


def _band_rows(centre, margin):
    rows = centre.any(axis=1)
    c = np.concatenate([[0], np.cumsum(rows)])
    i = np.arange(rows.size)
    return c[np.minimum(i + margin + 1, rows.size)] - c[np.maximum(i - margin, 0)] > 0


@pytest.mark.parametrize("size", [(540, 360), (1080, 720)])
def test_rows_restrict_detection_and_keep_the_whole_image_result_inside(size):
    """detect(image, rows): outside the rows nothing; inside them the ridge
    pixels are exactly the whole image's (strips carry enough context rows,
    also when the image is processed downscaled) and the lines come out as on
    the whole image."""
    bgr, _ = _synthetic(seed=3)
    bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_LINEAR)
    det = ld.ClassicalLineDetector()
    centre = det.detect(bgr)[1]
    # the band of the two middle conductors only (y 150..270 of 360)
    sy = size[1] / 360
    rows = np.zeros(size[1], bool)
    rows[int(135 * sy):int(285 * sy)] = True
    prob_b, centre_b = det.detect(bgr, rows=rows)
    assert not centre_b[~rows].any() and not prob_b[~rows].any()
    if size == (540, 360):
        # the segments are not exactly the whole image's: the probabilistic
        # Hough draws its votes from the point set, which the rows change;
        # on the upscaled copy the in-row ridge pixels alone (the whole
        # image's, below) give other segments and lines, so the line-level
        # check is on the native size only
        inside = centre & rows[:, None]
        assert inside.sum() > 0.4 * centre.sum()
        dist = cv2.distanceTransform((~centre_b).astype(np.uint8), cv2.DIST_L2, 5)
        assert (dist[inside] <= 1.5).mean() > 0.98
        dist_full = cv2.distanceTransform((~centre).astype(np.uint8), cv2.DIST_L2, 5)
        assert (dist_full[centre_b] <= 1.5).mean() > 0.98
        full = [ln.confidence for ln in det.detect_lines(bgr)[0]]
        for ln in det.detect_lines(bgr, rows)[0]:
            if ln.confidence >= 0.5:
                assert any(abs(ln.confidence - c) < 0.05 for c in full)

    # the ridge pixels in the rows are the whole image's, one by one
    h0, w0 = bgr.shape[:2]
    scale = min(1.0, det.params.work_diag_px / math.hypot(h0, w0))
    img = bgr if scale == 1.0 else cv2.resize(bgr, (round(w0 * scale), round(h0 * scale)),
                                                interpolation=cv2.INTER_AREA)
    _, resp, ys, xs, _, _ = det._ridge_pixels(img)
    resp = resp.copy()          # a scratch array: the strips below reuse it
    # odd band starts too: rows 1-2 px off an even work row
    for lo, hi in ((int(135 * sy), int(285 * sy)), (int(137 * sy) + 1, int(181 * sy) + 1)):
        r = np.zeros(h0, bool)
        r[lo:hi] = True
        _, _, ys_b, xs_b, _, st_b, _ = det._ridge_pixels_in_rows(img, r, h0)
        work_rows = np.zeros(img.shape[0], bool)
        work_rows[int(lo * scale):int(math.ceil(hi * scale))] = True
        sel = work_rows[ys]
        assert sel.sum() > 100
        a = set(zip(ys[sel].tolist(), xs[sel].tolist()))
        b = set(zip(ys_b.tolist(), xs_b.tolist()))
        assert a == b
        assert np.allclose(np.sort(resp[ys[sel], xs[sel]]), np.sort(st_b), atol=1e-3)


def test_rows_none_selected_and_bad_rows():
    bgr, _ = _synthetic(seed=1)
    det = ld.ClassicalLineDetector()
    prob, centre = det.detect(bgr, rows=np.zeros(bgr.shape[0], bool))
    assert prob.shape == bgr.shape[:2] and not prob.any() and not centre.any()
    full = det.detect(bgr)
    every = det.detect(bgr, rows=np.ones(bgr.shape[0], bool))
    assert (every[1] == full[1]).mean() > 0.999
    with pytest.raises(ShapeError):
        det.detect(bgr, rows=np.ones(bgr.shape[0] + 1, bool))


def test_rows_of_a_rendered_pair_find_the_right_image_conductors(repo_root):
    """The pipeline's use: the right image of a rendered upper pair searched
    only in the rows of the left image's centrelines finds the same
    centrelines as the whole right image."""
    det = ld.ClassicalLineDetector()
    lefts = _flight_frames(repo_root, "farmland-published-s0", ("cam0",))
    rights = _flight_frames(repo_root, "farmland-published-s0", ("cam1",))
    n = common = 0
    for (left, _), (right, _) in zip(lefts, rights):
        cl = det.detect(left)[1]
        if not cl.any():
            continue
        full = det.detect(right)[1]
        band = det.detect(right, rows=_band_rows(cl, 5))[1]
        dist = cv2.distanceTransform((~band).astype(np.uint8), cv2.DIST_L2, 5)
        n += int(full.sum())
        common += int((full & (dist <= 1.5)).sum())
    assert n > 0 and common / n > 0.95


def _coverage(centre, lines):
    out = []
    for x0, y0, x1, y1 in lines:
        xs = np.arange(10, 530)
        ys = np.rint(y0 + (y1 - y0) * (xs - x0) / (x1 - x0)).astype(int)
        out.append(np.mean([centre[max(y - 2, 0):y + 3, x].any() for x, y in zip(xs, ys)]))
    return out


def test_an_under_exposed_image_finds_the_same_lines(monkeypatch):
    """-1.5 EV scales every contrast by 0.35: the detector judges relative
    contrast (ClassicalParams.reference_gray), so the lines stay found; an
    image at normal exposure is left as it is."""
    img, lines = _synthetic(seed=1)
    dark = np.clip(img.astype(np.float32) * 2 ** -1.5, 0, 255).astype(np.uint8)
    det = ld.ClassicalLineDetector()
    assert ld.exposure_gain(img, 70.0, 4.0) == 1.0
    assert ld.exposure_gain(dark, 70.0, 4.0) > 1.5
    _, centre = det.detect(dark)
    assert min(_coverage(centre, lines)) > 0.9
    # what the gain buys, on its own (following faint lines, grow_snr, and
    # seeding against the local texture, SEED_SNR, also find these lines
    # without it)
    monkeypatch.setattr(ld, "SEED_SNR", 0.0)
    _, with_gain = ld.ClassicalLineDetector(grow_snr=0.0).detect(dark)
    _, off = ld.ClassicalLineDetector(reference_gray=0.0, grow_snr=0.0).detect(dark)
    assert min(_coverage(off, lines)) < min(_coverage(with_gain, lines))


def _survey_render(scene, family, seed, kf_index):
    """The lower left camera (cam2) of a survey key frame, as
    benchmarks/detection_families.py renders it: (clean render, camera, key frame)."""
    from clearance_engine.fixtures import render as rnd
    from clearance_engine.fixtures import sim
    from clearance_engine.fixtures.world import build_world

    world = build_world(scene, seed, family=family)
    kf = sim.plan_flight(world, "survey", 2, 1, seed=seed)[kf_index]
    cam = sim.build_rig(sim.rig_spec("survey"), 1.0, seed).cameras[2]
    view = rnd.view_for(world, cam, *world.pose_to_geodetic(kf.position_world, kf.R_world_body))
    return rnd.render(world, view), cam, kf


def _recall_precision(centre, mask):
    """Share of the mask's skeleton within 3 px of the centreline, share of
    the centreline within 3 px of the mask."""
    from clearance_engine.evaluation.metrics_detection import thin

    to_centre = cv2.distanceTransform((~centre).astype(np.uint8), cv2.DIST_L2, 5)
    to_mask = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    skel = thin(mask)
    return (to_centre[skel] <= 3).mean(), (to_mask[centre] <= 3).mean() if centre.any() else 1.0


@pytest.fixture(scope="module")
def stubble_render():
    return _survey_render("farmland", "stubble", 1, 0)[0]


# what the old detector was: no following of faint lines, no contrast against the local texture
WITHOUT_ROBUSTNESS = {"grow_snr": 0.0, "snr_ref": 0.0}


@pytest.mark.parametrize("effect", [{"jpeg_quality": 60}, {"defocus_sigma_px": 1.0}])
def test_a_conductor_over_stubble_under_jpeg_or_defocus_is_followed(stubble_render, effect, monkeypatch):
    """JPEG 60 or 1 px of defocus halve a thin conductor's ridge response
    over stubble: its ridge pixels break up, so the Hough extent and with it
    the confidence fall (0.25, under centre_confidence). Followed along the
    dense response where it stands out of its flanks (grow_snr), and judged
    against the local texture level (snr_ref), both conductors are found
    across the frame; the stubble gives no line."""
    from clearance_engine.fixtures import effects as fx

    mask = np.asarray(stubble_render.conductor_mask, bool)
    img = fx.apply_effects(stubble_render.image, fx.CameraEffects(**effect), np.random.default_rng(0))
    recall, precision = _recall_precision(ld.ClassicalLineDetector().detect(img)[1], mask)
    # JPEG 60: 0.915 since session 17's seeding (1.00 before): both
    # conductors span the frame, one's last tenth is fitted 3 px off
    assert recall > 0.9 and precision > 0.99
    monkeypatch.setattr(ld, "SEED_SNR", 0.0)      # nor seeding below ``contrast`` (session 17)
    old_recall, _ = _recall_precision(ld.ClassicalLineDetector(**WITHOUT_ROBUSTNESS).detect(img)[1], mask)
    assert old_recall < 0.2
    monkeypatch.undo()
    # the textured ground below the conductors, on its own: no line
    ground = img[420:]
    assert not mask[420:].any()
    assert not ld.ClassicalLineDetector().detect(np.ascontiguousarray(ground))[1].any()


def test_a_faint_conductor_over_plain_roofs_is_judged_against_the_local_texture():
    """Village, plain roofs, the seed's random camera effects (-1.3 EV,
    defocus 1 px, JPEG 64): the followed conductors span the frame but their
    contrast (about 5.7 gray levels) against the fixed contrast_ref leaves
    them at 0.29. Their response is ~15 times their flanks' (plain ground),
    so against the local texture level (snr_ref) they are sure."""
    from clearance_engine.fixtures import effects as fx

    clean, cam, kf = _survey_render("village", "plain-roofs", 2, 0)
    eff = fx.sample_effects(np.random.default_rng([2, 29, kf.index, cam.index]), focal_px=cam.intrinsics[0])
    img = fx.apply_effects(clean.image, eff, np.random.default_rng([2, 13, kf.index, cam.index]))
    mask = np.asarray(clean.conductor_mask, bool)
    recall, precision = _recall_precision(ld.ClassicalLineDetector().detect(img)[1], mask)
    assert recall > 0.95 and precision > 0.99
    fixed_only, _ = _recall_precision(ld.ClassicalLineDetector(snr_ref=0.0).detect(img)[1], mask)
    assert fixed_only < 0.2


def test_converging_conductors_are_not_taken_for_one(monkeypatch):
    """Two conductors that converge in perspective (7 px apart at one end,
    meeting at the other, 0.7 deg apart): their median offset is inside a
    band, but most of their overlap is not, so both are kept; judged by the
    median (as before) the weaker one was dropped (PLDM image 12)."""
    xs = np.linspace(0, 540, 28)
    strong = ld.DetectedLine(np.stack([xs, np.full_like(xs, 100.0)], 1), 1.5, 0.8, 0.0)
    weak = ld.DetectedLine(np.stack([xs, 100.0 + 7.0 * xs / 540], 1), 1.5, 0.6, math.atan2(7, 540))
    assert len(ld._suppress_duplicates([strong, weak], math.radians(2.0), 1.0)) == 2
    # the same line seen twice (1 px apart along its whole length) is one
    twin = ld.DetectedLine(strong.points_px + [0.0, 1.0], 1.5, 0.6, 0.0)
    assert len(ld._suppress_duplicates([strong, twin], math.radians(2.0), 1.0)) == 1
    monkeypatch.setattr(ld, "DUPLICATE_OVERLAP_PCT", 50.0)
    assert len(ld._suppress_duplicates([strong, weak], math.radians(2.0), 1.0)) == 1


@pytest.fixture(scope="module")
def effects_seed2():
    """Survey cam2 of key frame 0, seed 2, with the seed's random camera
    effects (-1.3 EV, gamma 1.2, defocus 1 px, JPEG 64: the frame on which
    crop rows and stubble lost both conductors): family -> (image, mask)."""
    from clearance_engine.fixtures import effects as fx

    out = {}
    for family in ("croprows-oblique", "croprows-parallel", "stubble"):
        clean, cam, kf = _survey_render("farmland", family, 2, 0)
        eff = fx.sample_effects(np.random.default_rng([2, 29, kf.index, cam.index]), focal_px=cam.intrinsics[0])
        img = fx.apply_effects(clean.image, eff, np.random.default_rng([2, 13, kf.index, cam.index]))
        out[family] = (img, np.asarray(clean.conductor_mask, bool))
    return out


@pytest.mark.parametrize("family, without, why", [
    # 2-3 gray levels of ridge response, under ``contrast``: no ridge
    # pixels, no Hough segment; seeded where it beats the local texture
    ("croprows-oblique", {"SEED_SNR": 0.0}, "seeding against the local texture"),
    # followed where it beats its flanks, though under 2 gray levels
    ("croprows-parallel", {"GROW_FLOOR": 2.0}, "following below 2 gray levels"),
    # crop rows spoil the cross profile (half width 10 px): the two
    # conductors, 16 px apart, were taken for one
    ("croprows-parallel", {"HW_PER_SIGMA": 0.0}, "half width bounded by the ridge scale"),
    # one conductor never makes a Hough segment; its neighbour finds it
    ("stubble", {"SIB_SNR": 0.0}, "siblings of a followed line"),
])
def test_conductors_under_camera_effects_over_crop_rows_and_stubble(effects_seed2, monkeypatch, family,
                                                                   without, why):
    """Both conductors found across the frame (recall > 0.95, precision >
    0.99); without the fix named in ``why`` recall falls under 0.9."""
    img, mask = effects_seed2[family]
    recall, precision = _recall_precision(ld.ClassicalLineDetector().detect(img)[1], mask)
    assert recall > 0.95 and precision > 0.99, why
    for name, value in without.items():
        monkeypatch.setattr(ld, name, value)
    old_recall, _ = _recall_precision(ld.ClassicalLineDetector().detect(img)[1], mask)
    assert old_recall < 0.9, why


@pytest.mark.parametrize("family", ["croprows-oblique", "croprows-parallel", "stubble"])
def test_textured_ground_under_camera_effects_gives_no_line(effects_seed2, family):
    """The crop rows or stubble below the conductors, on their own (with the
    lowered seeding, the siblings and the following): no centreline."""
    img, mask = effects_seed2[family]
    assert not mask[420:].any()
    prob, centre = ld.ClassicalLineDetector().detect(np.ascontiguousarray(img[420:]))
    assert not centre.any()


def test_a_sibling_over_crop_rows_must_run_as_far_as_its_template(monkeypatch):
    """Crop rows parallel to the line (seed 1, its random effects; seeding at
    6.5 x the local texture): a thin crop-row ridge about 170 px beside the
    conductors is followed as a sibling across the frame, with evidence on
    about half of it.
    A conductor of the same span runs as far as its neighbour does, with
    evidence along most of it (SIB_COVER), so it is refused; without that
    rule a third of the centreline is off the conductors."""
    from clearance_engine.fixtures import effects as fx

    clean, cam, kf = _survey_render("farmland", "croprows-parallel", 1, 0)
    eff = fx.sample_effects(np.random.default_rng([1, 29, kf.index, cam.index]), focal_px=cam.intrinsics[0])
    img = fx.apply_effects(clean.image, eff, np.random.default_rng([1, 13, kf.index, cam.index]))
    mask = np.asarray(clean.conductor_mask, bool)
    monkeypatch.setattr(ld, "SEED_SNR", 6.5)
    recall, precision = _recall_precision(ld.ClassicalLineDetector().detect(img)[1], mask)
    assert recall > 0.85 and precision > 0.99
    monkeypatch.setattr(ld, "SIB_COVER", 0.0)
    _, loose = _recall_precision(ld.ClassicalLineDetector().detect(img)[1], mask)
    assert loose < 0.8


# -- speed (session 18): sparse directions, scratch arrays ------------------------


@pytest.mark.parametrize("shape", [(37, 53), (2, 5), (1, 4)])
def test_sparse_hessian_equals_the_dense_sobel_derivatives(shape):
    """The directions are read at the seed pixels only: there, borders
    included, the three second derivatives are the dense 3x3 Sobel's."""
    rng = np.random.default_rng(3)
    g = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.2)
    ys, xs = np.indices(shape).reshape(2, -1)
    got = ld.sparse_hessian(g, ys, xs)
    for (dx, dy), a in zip(((2, 0), (1, 1), (0, 2)), got):
        want = cv2.Sobel(g, cv2.CV_32F, dx, dy, ksize=3, scale=0.25).ravel()
        assert a.dtype == np.float32 and np.allclose(a, want, rtol=1e-5, atol=1e-4)


def test_scratch_arrays_are_reused_by_name_and_kept_per_thread():
    import threading

    ws = ld._Scratch()
    a = ws.get("x", (4, 6))
    assert a.shape == (4, 6) and a.dtype == np.float32 and a.flags.c_contiguous
    assert np.shares_memory(a, ws.get("x", (3, 5)))             # smaller: the same buffer
    big = ws.get("x", (10, 10))
    assert big.shape == (10, 10) and not np.shares_memory(a, big)  # larger: grown
    assert ws.get("x", (2, 2), np.uint8).dtype == np.uint8
    assert not np.shares_memory(ws.get("y", (4, 6)), ws.get("x", (4, 6)))
    other = []
    t = threading.Thread(target=lambda: other.append(ld._scratch()))
    t.start()
    t.join()
    assert ld._scratch() is ld._scratch() and other[0] is not ld._scratch()


def _tinted(seed):
    """_synthetic at 1280x960, tinted so the chroma channel has structure."""
    bgr, _ = _synthetic(seed)
    bgr = bgr.astype(np.int16) + np.array([25, 0, -20], np.int16)
    return cv2.resize(np.clip(bgr, 0, 255).astype(np.uint8), (1280, 960))


def test_detection_on_two_threads_equals_one_at_a_time():
    """The pipeline runs a pair's two images on two threads with one
    detector: each thread has its own scratch arrays, and nothing a call
    returns lives in one (a later call leaves it as it was)."""
    from concurrent.futures import ThreadPoolExecutor

    imgs = [_tinted(0), _tinted(1)]
    rows = np.zeros(960, bool)
    rows[250:750] = True
    det = ld.ClassicalLineDetector()
    calls = [(imgs[0], None), (imgs[1], None), (imgs[0], rows), (imgs[1], rows)]
    want = [det.detect(*c) for c in calls]
    assert all(w[1].any() for w in want)
    first = det.detect(imgs[0])
    det.detect(imgs[1], rows)
    assert np.array_equal(first[0], want[0][0]) and np.array_equal(first[1], want[0][1])
    with ThreadPoolExecutor(2) as pool:
        for _ in range(2):
            for got, w in zip(pool.map(lambda c: det.detect(*c), calls), want):
                assert np.array_equal(got[0], w[0]) and np.array_equal(got[1], w[1])


def test_a_dark_image_is_brightened_on_a_copy():
    """The exposure gain is applied in place on the detector's own
    downscaled copy, never on the caller's image (at or below the work
    size there is no copy)."""
    bgr, _ = _synthetic(0)
    dark = bgr // 4
    det = ld.ClassicalLineDetector()
    assert ld.exposure_gain(dark, det.params.reference_gray, det.params.max_gain) > 1.0
    for img in (dark, cv2.resize(dark, (1280, 960))):
        before = img.copy()
        assert det.detect(img)[1].any()
        assert np.array_equal(img, before)


def test_thinning_with_the_set_pixels_given_equals_the_scan():
    """render hands thin the drawn pixels (cv2.findNonZero), skipping its
    own scan of the whole box: the same skeleton."""
    from clearance_engine.evaluation.metrics_detection import thin

    mask = np.zeros((120, 200), np.uint8)
    cv2.polylines(mask, [np.array([[5, 10], [190, 100], [20, 110]], np.int32).reshape(-1, 1, 2)], False, 255, 5)
    cv2.circle(mask, (60, 40), 12, 255, -1)
    pts = cv2.findNonZero(mask).reshape(-1, 2)
    got = thin(mask > 0, points=(pts[:, 1], pts[:, 0]))
    want = thin(mask > 0)
    assert np.array_equal(got, want) and want.sum() < 0.5 * (mask > 0).sum()


def test_stripes_wider_than_any_conductor_scale_are_not_lines_but_a_wide_conductor_on_sky_is():
    """Issue 21 (survey croprows-parallel with camera effects): field stripes
    at the widest ridge scale, as strong as their neighbours, are dropped by
    the wide-line flank test; a dark band as wide on plain sky is kept."""
    H, W = 960, 1280
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    rng = np.random.default_rng(5)
    t = -np.sin(np.radians(8.0)) * xx + np.cos(np.radians(8.0)) * yy
    tex = cv2.GaussianBlur(rng.normal(0, 12, (H, W)).astype(np.float32), (0, 0), 3)
    img = np.clip(120 + 25 * np.cos(2 * np.pi * t / 60.0) + tex, 0, 255)     # 60 px rows
    stripes = cv2.merge([img * 0.6, img * 0.9, img]).astype(np.uint8)
    det = ld.ClassicalLineDetector()
    lines, _ = det.detect_lines(stripes)
    # (a ridge along the top border, at another scale and angle, is not one of them)
    along = [ln for ln in lines if ln.confidence >= det.params.centre_confidence
             and abs(math.degrees(ln.angle_rad) - 8.0) < 2.0]
    assert not along
    sky = np.full((H, W), 200, np.float32) + cv2.GaussianBlur(rng.normal(0, 3, (H, W)).astype(np.float32), (0, 0), 2)
    band = np.zeros((H, W), np.uint8)
    cv2.line(band, (0, 300), (W - 1, 420), 1, 22)
    sky[band > 0] = 60
    lines, _ = det.detect_lines(cv2.merge([sky] * 3).astype(np.uint8))
    kept = [ln for ln in lines if ln.confidence >= det.params.centre_confidence]
    assert len(kept) == 1 and kept[0].half_width_px > 8
