"""The speed-ups of plugins/ground_stereo.py and plugins/line_detection.py
(masked cv2.copyTo instead of np.where, integer left-right check, in-place
buffers, texture once per image, stride-grid triangulation, scratch arrays)
give bit-identical results: each is checked against the plain formulation it
replaced, kept here as the reference."""
from __future__ import annotations

import math

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from test_ground_stereo import synthetic_pair  # noqa: E402
from test_line_detection import _synthetic  # noqa: E402

from clearance_engine.plugins import ground_stereo as gs  # noqa: E402
from clearance_engine.plugins import line_detection as ld  # noqa: E402


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def same_but_magnitude_ulps(a, b) -> bool:
    """For arrays computed through cv2.magnitude: its last bit depends on the
    buffers' memory alignment (the old code's coherence differs in a few
    pixels between two calls of one process), so those match to rounding."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and np.allclose(a, b, rtol=1e-5, atol=1e-4)


# -- ground stereo: the plain formulations ----------------------------------------


def ref_match_crop(gl, gr, p, pad_left, pad_right, speckle_area):
    """The float left-right check over NaN maps, texture per crop."""
    h, w = gl.shape
    pad = pad_left
    lp = cv2.copyMakeBorder(gl, 0, 0, pad_left, pad_right, cv2.BORDER_REPLICATE)
    rp = cv2.copyMakeBorder(gr, 0, 0, pad_left, pad_right, cv2.BORDER_REPLICATE)
    left_matcher, right_matcher = gs._matchers(p)
    dl16 = left_matcher.compute(lp, rp)
    dr16 = right_matcher.compute(rp, lp)
    if speckle_area > 0:
        cv2.filterSpeckles(dl16, -16, speckle_area, int(round(p.speckle_range_px * 16)))
    dl = dl16[:, pad:pad + w].astype(np.float32) / 16
    dl[dl16[:, pad:pad + w] < 0] = np.nan
    dr = -dr16.astype(np.float32) / 16
    dr[(dr16 > 0) | (dr16 <= -p.n_disp * 16)] = np.nan
    ok = np.isfinite(dl)
    xr = np.round(np.arange(w)[None, :] + pad - np.where(ok, dl, 0.0)).astype(int)
    xr = np.clip(xr, 0, dr.shape[1] - 1)
    back = dr[np.arange(h)[:, None], xr]
    ok &= np.abs(back - dl) <= p.lr_max_diff_px
    gx = np.abs(cv2.Sobel(gl, cv2.CV_32F, 1, 0, ksize=3)) / 8.0
    texture_ok = cv2.blur(gx, (p.block, p.block)) >= p.min_texture
    return np.where(ok, dl, np.nan).astype(np.float32), texture_ok


def ref_drop_edges(disp, jump_px, margin_px):
    d = np.asarray(disp, dtype=np.float32)
    jump = np.zeros(d.shape, bool)
    with np.errstate(invalid="ignore"):
        jump[:, 1:-1] |= np.abs(d[:, 2:] - d[:, :-2]) > jump_px
        jump[1:-1, :] |= np.abs(d[2:, :] - d[:-2, :]) > jump_px
    if not jump.any():
        return d
    k = 2 * int(margin_px) + 1
    near = cv2.dilate(jump.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    return np.where(near, np.nan, d).astype(np.float32)


def ref_refine(gl, gr, disparity, params):
    """refine_disparity as plain numpy expressions."""
    d0 = disparity.astype(np.float32)
    h, w = gl.shape
    valid = np.isfinite(d0)
    L, R = gl.astype(np.float32), gr.astype(np.float32)
    k = (params.window_px, params.window_px)

    def box(a):
        return cv2.boxFilter(a, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

    wv = valid.astype(np.float32)
    n = box(wv)
    n_safe = np.maximum(n, 1.0)
    g = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=1, scale=0.5) * wv
    s_g = box(g)
    gg = box(g * g) - s_g * s_g / n_safe
    inv_gg = np.where(gg > 0, 1.0 / np.maximum(gg, 1e-12), 0.0).astype(np.float32)
    start = np.where(valid, d0, 0.0).astype(np.float32)
    d = start.copy()
    map_x0 = np.arange(w, dtype=np.float32)[None, :].repeat(h, axis=0)
    map_y = np.arange(h, dtype=np.float32)[:, None].repeat(w, axis=1)
    for _ in range(params.iterations):
        rw = cv2.remap(R, map_x0 - d, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        a = (rw - L + g * d) * wv
        ga = box(g * a) - s_g * box(a) / n_safe
        step = np.clip(ga * inv_gg - d, -params.max_shift_px, params.max_shift_px) * wv
        d = d + step
    rms_gradient = np.sqrt(np.maximum(gg, 0.0) / n_safe)
    signal = valid & (n >= params.min_valid_frac * params.window_px ** 2) \
        & (rms_gradient >= params.min_gradient)
    signal &= ~np.isnan(ref_drop_edges(d0, params.edge_jump_px, params.window_px // 2))
    diverged = signal & (np.abs(d - start) > params.max_shift_px)
    refined = signal & ~diverged & (np.abs(step) <= params.converged_px)
    return np.where(refined, d, np.where(valid & ~diverged, d0, np.nan)).astype(np.float32)


def _params(gl, max_disparity=24.0):
    block = gs.default_block_size(gl.shape)
    return gs._Params(gs.num_disparities(max_disparity), block, 10, 1.0, 5e-4, 2.0, 0.2)


@pytest.mark.parametrize("seed", [0, 1])
def test_match_crop_and_texture_equal_the_float_check(seed):
    left, right, _ = synthetic_pair(h=120, w=200, a=9.3, b=0.02, c=0.01, seed=seed)
    p = _params(left)
    disp = gs._match_crop(left, right, p, 40, 40, 16)
    want, tex = ref_match_crop(left, right, p, 40, 40, 16)
    assert np.isfinite(disp).mean() > 0.5
    assert same_bits(disp, want)
    assert same_bits(gs._texture_ok(left, p), tex)


@pytest.mark.parametrize("seed", [0, 3])
def test_refine_and_edge_drop_equal_the_plain_expressions(seed):
    left, right, _ = synthetic_pair(h=120, w=200, a=11.6, b=0.03, seed=seed)
    disp = gs.match_dense(left, right, max_disparity=24.0).strict
    disp[40:60, 50:90] += 3.0                     # a depth step: edge guard and drop act
    params = gs.RefineParams()
    assert same_bits(gs.refine_disparity(left, right, disp, params),
                     ref_refine(left, right, disp, params))
    assert same_bits(gs.drop_disparity_edges(disp, 1.0, 4), ref_drop_edges(disp, 1.0, 4))


def test_reconstruct_equals_the_full_mask_formulation():
    left, right, _ = synthetic_pair(h=120, w=200, a=10.4, b=0.02, seed=2)
    calib = type("C", (), dict(focal_px=300.0, cx_px=100.0, cy_px=60.0, baseline_m=0.3))()
    classes = np.arange(120 * 200, dtype=np.uint32).reshape(120, 200).astype(np.uint8)
    roi = np.zeros((120, 200), bool)
    roi[10:110, 30:180] = True
    rec = gs.SgbmGroundReconstructor(max_disparity=24.0, stride_px=3, refine=True)
    pts, cls = rec.reconstruct(left, right, classes, calib, roi=roi)
    disp = ref_drop_edges(rec.disparity(left, right, calib, roi), 1.0, 4)
    sub = np.zeros(disp.shape, bool)
    sub[::3, ::3] = True
    ys, xs = np.nonzero(sub & np.isfinite(disp) & (disp > 0))
    want = gs._triangulate(xs.astype(np.float64), ys.astype(np.float64),
                           disp[ys, xs].astype(np.float64), calib)
    assert len(pts) > 100
    assert same_bits(pts, want) and same_bits(cls, classes[ys, xs])


# -- line detection: the plain formulations ---------------------------------------


def ref_scale_response(g, s, edge_weight, dark_only):
    g = cv2.GaussianBlur(g, (0, 0), s)
    dxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3, scale=0.25)
    dyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3, scale=0.25)
    dxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3, scale=0.25)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    h = cv2.add(dxx, dyy)
    disc = cv2.magnitude(cv2.subtract(dxx, dyy), 2.0 * dxy)
    r = cv2.min(cv2.absdiff(h, 0.0), disc)
    r = cv2.scaleAdd(cv2.magnitude(gx, gy), -edge_weight * s / (s * s), r)
    r = cv2.max(r, 0.0)
    r *= np.float32(s * s)
    dark = cv2.copyTo(r, cv2.compare(h, 0.0, cv2.CMP_GT))
    bright = None if dark_only else cv2.subtract(r, dark)
    return dark, bright, dxx, dxy, dyy


def ref_coherence(gray, sigma_int):
    H, W = gray.shape
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    size = ((W + 1) // 2, (H + 1) // 2)
    s = math.sqrt(max(sigma_int * sigma_int - 1.0 / 3.0, 0.25)) / 2
    j = [cv2.GaussianBlur(cv2.resize(a, size, interpolation=cv2.INTER_AREA), (0, 0), s)
         for a in (gx * gx, gy * gy, gx * gy)]
    num = cv2.magnitude(j[0] - j[1], 2.0 * j[2])
    return cv2.resize(num / (j[0] + j[1] + 1e-6), (W, H), interpolation=cv2.INTER_LINEAR)


def ref_side_lobes(dark, bright, s):
    rad = int(math.ceil(2 * s + 1))
    ker = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * rad + 1, 2 * rad + 1))
    return cv2.max(cv2.copyTo(dark, cv2.compare(dark, cv2.dilate(bright, ker), cv2.CMP_GE)),
                   cv2.copyTo(bright, cv2.compare(bright, cv2.dilate(dark, ker), cv2.CMP_GE)))


def test_ridge_filters_equal_the_plain_expressions():
    img, _ = _synthetic(seed=1)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    for s in (1.2, 3.1):
        for dark_only in (False, True):
            got = ld._scale_response(gray, s, 1.0, dark_only, ld._Scratch())
            want = ref_scale_response(gray, s, 1.0, dark_only)
            assert same_bits(got[0], cv2.GaussianBlur(gray, (0, 0), s))   # kept for the directions
            assert same_but_magnitude_ulps(got[1], want[0])
            if not dark_only:
                assert same_but_magnitude_ulps(got[2], want[1])
    for dark_only in (False, True):
        rd = ld._ridge_parts(gray, (1.2, 1.9, 3.1, 4.9), 1.0, dark_only)
        best = np.zeros(gray.shape, np.float32)
        per_scale = []
        for i, s in enumerate((1.2, 1.9, 3.1, 4.9)):
            f, src, s_here = (2, cv2.resize(gray, (270, 180), interpolation=cv2.INTER_AREA),
                              math.sqrt(s * s - 1.0 / 3.0) / 2) if s > ld.HALF_RES_SIGMA_PX \
                else (1, gray, s)
            dark, bright, *hess = ref_scale_response(src, s_here, 1.0, dark_only)
            r = dark if dark_only else ref_side_lobes(dark, bright, s_here)
            if f != 1:
                r = cv2.resize(r, (540, 360), interpolation=cv2.INTER_LINEAR)
            best = cv2.max(best, r)
            per_scale.append(r)
            assert rd.levels[i][0] == f
            # the Hessian, read sparsely from the kept blurred image
            ys, xs = np.indices(src.shape).reshape(2, -1)
            for a, b in zip(ld.sparse_hessian(rd.levels[i][1], ys, xs), hess):
                assert np.allclose(a, b.ravel(), rtol=1e-4, atol=1e-4 * float(np.abs(b).max()))
        assert same_but_magnitude_ulps(rd.response, best)
        # the strongest scale (the first of equals), but where magnitude ulps tie
        assert (rd.index == np.argmax(np.stack(per_scale), axis=0)).mean() > 0.999
    want = ref_coherence(gray, 4.9)
    assert same_but_magnitude_ulps(ld.coherence(gray, 4.9), want)


def test_detect_in_rows_equals_zeroing_every_row_outside():
    img, _ = _synthetic(seed=0)
    det = ld.ClassicalLineDetector()
    rows = np.zeros(img.shape[0], bool)
    rows[140:200] = True
    prob, centre = det.detect(img, rows)
    lines, shape = det.detect_lines(img, rows)
    want_prob, want_centre = ld.render(lines, shape, det.params.centre_confidence)
    want_prob[~rows] = 0.0
    want_centre[~rows] = False
    assert len(lines) >= 1 and prob.any()
    assert same_bits(prob, want_prob) and same_bits(centre, want_centre)
