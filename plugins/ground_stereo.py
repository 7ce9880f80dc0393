"""Ground stereo of the lower pair: dense semi-global matching and sparse SIFT.

Dense (:func:`compute_disparity`, backend ``"sgbm"``)
-----------------------------------------------------
OpenCV's semi-global block matcher (``MODE_SGBM_3WAY``) on the gray images,
with the checks that make its output trustworthy and the steps that make it
complete where the application wants completeness:

* **Borders.** Both images are padded by the disparity range (edge
  replication) before matching: plain SGBM never evaluates the first
  ``numDisparities`` columns; padded, those pixels get a disparity (their
  right-view match may be in the padding, which the left-right check then
  rejects honestly).
* **Smoothness** ``P1 = 8 * b^2``, ``P2 = 32 * b^2`` (b = block size; the
  OpenCV-documented scaling of the penalties with the window area, one
  channel). Block size from image size: ``min(H, W) / 200`` rounded, made
  odd (upwards), at least 3: 3 px for a short side under 700 px, 5 px
  under 1100 px (the 960-px lower camera), 7 px under 1500 px.
* **Sub-pixel.** SGBM's parabola through the aggregated cost of the best
  and its two neighbouring disparities (1/16 px resolution).
* **Uniqueness.** The best cost must beat the second best (outside +-1)
  by ``uniqueness_ratio`` percent.
* **Left-right consistency.** A right-view matcher
  (``cv2.ximgproc.createRightMatcher``) gives the right disparity map; a
  left pixel is kept when ``|d_L(x) - d_R(x - d_L(x))| <= lr_max_diff_px``.
* **Speckles.** Connected regions (4-neighbours differing by at most
  ``speckle_range_px``) smaller than ``speckle_area_frac`` of the image are
  removed (isolated blobs are mismatches).
* **Texture.** Pixels whose mean absolute horizontal gradient over the block
  is below ``min_texture`` (gray levels per pixel) carry no matchable
  signal and are rejected.

* **Sub-pixel refinement** (``refine``, off by default): the checked map
  is refined by 1-D Lucas-Kanade on the intensities (:func:`refine_disparity`),
  once over the matched rectangles and before the ROI cut. SGM's parabola
  is pulled towards integer disparities (on the rendered survey flights its
  median error swings by +-0.25 px with the true disparity's fractional
  part); the fit removes that and most of the noise (error MAD 0.10-0.21 ->
  0.03-0.05 px at half scale there).

The survivors form the **strict** map: NaN where nothing is reliable (the
validity mask the onboard pipeline needs). With ``fill_holes=True`` the
pixels that passed every check but the texture one keep their SGM value
and the remaining holes are filled along each row (within the ROI) from the
*background* side: the smaller of the two nearest valid disparities, as a
hole next to a depth edge is almost always occluded background; then the
filled pixels are median-smoothed (5x5) to remove streaks. Valid pixels
keep their values.

Region of interest: ``roi`` (an (H, W) bool mask of the left image) limits
the work to row strips and column intervals covering the mask (plus the
disparity range and context margins), matched independently; pixels
outside the mask are NaN. Cost scales with the covered area; where the
crops' margins would add up to more than the whole image, the whole image is
matched once instead.

Sparse (:func:`match_sparse`, backend ``"sift"``)
--------------------------------------------------
SIFT keypoints in both images; for each left descriptor the two nearest
right descriptors, Lowe's ratio test, then the epipolar check on the winner
(same rectified row within ``max_row_diff_px``, disparity in
``[0, max_disparity]``) and a mutual nearest-neighbour check. Disparities
are sub-pixel (keypoint positions).
"""
from __future__ import annotations

import functools
import inspect
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from clearance_engine.arrays import check_shape
from clearance_engine.backends import GROUND_RECONSTRUCTOR, BackendSpec
from clearance_engine.errors import PluginError, ShapeError, closest
from clearance_engine.hookspecs import hookimpl

_SUBPIX = 16           # OpenCV stores disparities in 1/16 px


# -------------------------------------------------------------------------
# Dense
# -------------------------------------------------------------------------


@dataclass(frozen=True)
class DenseResult:
    """Output of :func:`match_dense`.

    strict: (H, W) float32, px, left-view disparity; NaN = no reliable value.
    filled: (H, W) float32, px, the strict map with holes filled inside the
            ROI (None unless filling was asked for); NaN outside the ROI and
            where a row's run of the ROI holds no valid pixel at all.
    """

    strict: np.ndarray
    filled: np.ndarray | None

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool, pixels with a reliable (strict) disparity."""
        return np.isfinite(self.strict)


def default_block_size(shape: tuple[int, ...]) -> int:
    """Block size, px: ``round(min(H, W) / 200)``, made odd upwards, at least 3."""
    b = int(round(min(shape[:2]) / 200.0))
    b = max(3, b)
    return b if b % 2 else b + 1


def num_disparities(max_disparity: float) -> int:
    """OpenCV's numDisparities covering ``[0, max_disparity]``: a multiple of 16."""
    return max(16, int(math.ceil((math.floor(max_disparity) + 1) / 16.0)) * 16)


def _gray(image: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img, dtype=np.uint8), cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise ShapeError(f"{name}: expected (H, W) or (H, W, 3) image, got shape {img.shape}")
    if img.dtype != np.uint8:
        raise ShapeError(f"{name}: expected uint8, got {img.dtype}")
    return np.ascontiguousarray(img)


def _check_pair(left, right, max_disparity):
    gl, gr = _gray(left, "left"), _gray(right, "right")
    if gl.shape != gr.shape:
        raise ShapeError(f"right: shape {gr.shape} does not match left {gl.shape}")
    if not (math.isfinite(max_disparity) and max_disparity >= 1):
        raise PluginError(f"ground stereo: max_disparity must be >= 1 px, got {max_disparity}")
    return gl, gr


def _fill_background(strict: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Fill NaN pixels of ``region`` along rows with the smaller neighbour value.

    Neighbours are the nearest valid pixels left and right in the same run
    of ``region`` on that row (never across a gap of the ROI); a hole with
    none stays NaN.
    """
    h, w = strict.shape
    valid = np.isfinite(strict) & region
    holes = region & ~valid
    out = np.where(valid, strict, np.nan).astype(np.float32)
    if not holes.any():
        return out
    cols = np.arange(w, dtype=np.int32)[None, :]
    left_idx = np.maximum.accumulate(np.where(valid, cols, np.int32(-1)), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, np.int32(w))[:, ::-1], axis=1)[:, ::-1]
    hy, hx = np.nonzero(holes)                  # work on the holes only
    li, ri = left_idx[hy, hx], right_idx[hy, hx]
    left_ok, right_ok = li >= 0, ri < w
    li, ri = np.clip(li, 0, w - 1), np.clip(ri, 0, w - 1)
    if not region.all():
        # Outside-ROI pixels are barriers: a neighbour beyond one is void.
        gaps = np.cumsum(~region, axis=1, dtype=np.int32)
        here = gaps[hy, hx]
        left_ok &= gaps[hy, li] == here
        right_ok &= gaps[hy, ri] == here
    lv = np.where(left_ok, strict[hy, li], np.inf)
    rv = np.where(right_ok, strict[hy, ri], np.inf)
    fill = np.fmin(lv, rv)
    fill[~np.isfinite(fill)] = np.nan
    out[hy, hx] = fill
    # 5x5 median over the filled pixels whose neighbourhood is all known:
    # removes the row-to-row streaks of the scanline fill.
    known = np.isfinite(out)
    if known.any():
        med = cv2.medianBlur(np.where(known, out, 0).astype(np.float32), 5)
        full = cv2.boxFilter(known.astype(np.float32), -1, (5, 5), normalize=False,
                             borderType=cv2.BORDER_CONSTANT) > 24.5
        smooth = holes & known & full
        out[smooth] = med[smooth]
    return out


@dataclass(frozen=True)
class _Params:
    n_disp: int
    block: int
    uniqueness: int
    lr_max_diff_px: float
    speckle_area_frac: float
    speckle_range_px: float
    min_texture: float


def _nan_except(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(H, W) float32: ``values`` where ``keep`` (bool), NaN elsewhere.

    cv2.copyTo under a mask: the same result as np.where(keep, values, nan)
    without its per-pixel branching (several ms on a half-valid frame)."""
    out = np.full(values.shape, np.nan, np.float32)
    return cv2.copyTo(np.ascontiguousarray(values, np.float32), keep.view(np.uint8), out)


def _texture_ok(gl: np.ndarray, p: "_Params") -> np.ndarray:
    """(H, W) bool, pixels whose mean |d/dx| over the block is at least
    ``min_texture`` (gray levels / px); all True when that is 0."""
    if p.min_texture <= 0:
        return np.ones(gl.shape, bool)
    gx = np.abs(cv2.Sobel(gl, cv2.CV_32F, 1, 0, ksize=3)) / 8.0   # gray levels / px
    return cv2.blur(gx, (p.block, p.block)) >= p.min_texture


def _matchers(p: "_Params"):
    """The left-view SGBM matcher and its right-view twin (stateless between
    compute calls, so one pair serves every crop)."""
    b2 = p.block * p.block
    left_matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=p.n_disp, blockSize=p.block, P1=8 * b2, P2=32 * b2,
        disp12MaxDiff=-1, uniquenessRatio=p.uniqueness, speckleWindowSize=0, speckleRange=0,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    return left_matcher, cv2.ximgproc.createRightMatcher(left_matcher)


def _match_crop(gl: np.ndarray, gr: np.ndarray, p: _Params, pad_left: int, pad_right: int,
                speckle_area: int, matchers=None, pool: ThreadPoolExecutor | None = None) -> np.ndarray:
    """Checked float32 disparity of one (crop of a) gray pair: NaN where the
    uniqueness, speckle or left-right check failed.

    ``pad_left`` / ``pad_right`` columns of edge replication stand in for the
    context missing beyond the image border; they are cut off again.
    ``pool``: the thread the right view is matched on (one is started
    when None).
    """
    if pool is None:
        with ThreadPoolExecutor(1, thread_name_prefix="sgbm-right") as own:
            return _match_crop(gl, gr, p, pad_left, pad_right, speckle_area, matchers, own)
    h, w = gl.shape
    pad = pad_left
    lp = cv2.copyMakeBorder(gl, 0, 0, pad_left, pad_right, cv2.BORDER_REPLICATE)
    rp = cv2.copyMakeBorder(gr, 0, 0, pad_left, pad_right, cv2.BORDER_REPLICATE)
    left_matcher, right_matcher = matchers if matchers is not None else _matchers(p)
    # The two views' matches are independent and release the GIL: the right
    # one on a thread of its own shortens the perception thread's path.
    right = pool.submit(right_matcher.compute, rp, lp)
    dl16 = left_matcher.compute(lp, rp)
    dr16 = right.result()                      # negative disparities of the right view

    if speckle_area > 0:
        cv2.filterSpeckles(dl16, -_SUBPIX, speckle_area, int(round(p.speckle_range_px * _SUBPIX)))
    dl16 = dl16[:, pad:pad + w]
    # Left-right consistency, looked up at the rounded right-view column, in
    # OpenCV's 1/16-px integers (exact; no float maps with NaN). x - d_L is
    # a multiple of 1/16 below 2^12, exact in float32; np.rint rounds half
    # to even like np.round. Unmatched left pixels (dl16 < 0) look up
    # anything: they fail the first test.
    xr = np.rint(np.arange(pad, pad + w, dtype=np.float32) - dl16 * np.float32(1.0 / _SUBPIX))
    xr = np.clip(xr.astype(np.intp), 0, dr16.shape[1] - 1)
    back16 = np.take(dr16.ravel(), xr + (np.arange(h) * dr16.shape[1])[:, None])
    # |d_R - d_L| <= tol with d_R = -back16 / 16 (valid: in (-n_disp, 0]);
    # the tolerance compares as float32 as it did against float32 maps.
    tol16 = _SUBPIX * float(np.float32(p.lr_max_diff_px))
    ok = (dl16 >= 0) & (back16 <= 0) & (back16 > -p.n_disp * _SUBPIX) \
        & (np.abs(dl16.astype(np.int32) + back16) <= tol16)
    return _nan_except(dl16.astype(np.float32) / _SUBPIX, ok)


def _refine_box(gl: np.ndarray, gr: np.ndarray, disp: np.ndarray, params: "RefineParams") -> np.ndarray:
    """:func:`refine_disparity` on the bounding box of the finite pixels (plus
    the right-view columns they reach); elsewhere NaN as given."""
    finite = np.isfinite(disp)
    rows, cols = np.flatnonzero(finite.any(axis=1)), np.flatnonzero(finite.any(axis=0))
    if rows.size == 0:
        return disp
    pad = params.window_px // 2 + 2
    reach = int(math.ceil(float(np.nanmax(disp)) + params.max_shift_px))
    ya, yb = max(0, rows[0] - pad), min(gl.shape[0], rows[-1] + 1 + pad)
    xa, xb = max(0, cols[0] - pad - reach), min(gl.shape[1], cols[-1] + 1 + pad)
    out = disp.copy()
    out[ya:yb, xa:xb] = refine_disparity(gl[ya:yb, xa:xb], gr[ya:yb, xa:xb], disp[ya:yb, xa:xb], params)
    return out


def _intervals(cols: np.ndarray, gap: int) -> list[tuple[int, int]]:
    """[start, stop) runs of True in ``cols``, runs closer than ``gap`` merged."""
    idx = np.flatnonzero(cols)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > gap)
    starts = np.r_[idx[0], idx[breaks + 1]]
    stops = np.r_[idx[breaks], idx[-1]] + 1
    return list(zip(starts.tolist(), stops.tolist()))


def match_histogram(image: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(H, W) uint8 ``image`` with its gray-level histogram mapped onto
    ``reference``'s (a monotonic look-up table from the two cumulative
    histograms). The two cameras of a pair may expose differently (their
    own exposure, gamma, gain): the matcher compares gray levels, so a
    right view 1-2 EV brighter matches nothing. A pair exposed alike maps
    to itself (within a level)."""
    hist_i = np.bincount(image.ravel(), minlength=256).astype(np.float64)
    hist_r = np.bincount(reference.ravel(), minlength=256).astype(np.float64)
    cdf_i = np.cumsum(hist_i) / max(hist_i.sum(), 1.0)
    cdf_r = np.cumsum(hist_r) / max(hist_r.sum(), 1.0)
    # each level goes to the reference level at the same cumulative share (its bin's middle)
    mid = cdf_i - 0.5 * hist_i / max(hist_i.sum(), 1.0)
    lut = np.clip(np.searchsorted(cdf_r, mid, side="left"), 0, 255).astype(np.uint8)
    return cv2.LUT(image, lut)


def _roi_crops(region: np.ndarray, strip_rows: int | None, row_margin: int, ctx: int) -> list[tuple]:
    """The crops that cover ``region``: row strips, and in each the column
    intervals holding region pixels, as ``(y0, y1, ya, yb, x0, x1, xa, xb)``
    (kept rows and columns, then the matched ones with their margins)."""
    h, w = region.shape
    step = int(strip_rows) if strip_rows else max(64, h // 8)
    out = []
    for y0 in range(0, h, step):
        y1 = min(h, y0 + step)
        ya, yb = max(0, y0 - row_margin), min(h, y1 + row_margin)
        for x0, x1 in _intervals(region[y0:y1].any(axis=0), gap=2 * ctx):
            out.append((y0, y1, ya, yb, x0, x1, max(0, x0 - ctx), min(w, x1 + ctx)))
    return out


@dataclass(frozen=True)
class SgmOptions:
    """Tuning of the semi-global matcher of :func:`match_dense` (its
    keyword options, and the sgbm backend's, by these names).

    block_size: odd int, px, or None for :func:`default_block_size`.
    uniqueness_ratio: int, percent margin of the best cost.
    lr_max_diff_px: float, px, left-right consistency tolerance.
    speckle_area_frac: float, blobs below this share of the image area are
    removed (0 disables). speckle_range_px: float, px, disparity step inside
    one blob. min_texture: float, gray levels / px, minimum mean |d/dx| over
    the block (0 disables). strip_rows: int or None, row strip height for
    ROI matching. histogram_levels: float, gray levels: when mapping the
    right view's histogram onto the left's moves its pixels by more than
    this on average, the cameras exposed apart and the mapped right view is
    matched (:func:`match_histogram`; the camera effects drawn per camera
    of session 17 left rendered pairs 11 levels apart; 0 disables).
    """

    block_size: int | None = None
    uniqueness_ratio: int = 10
    lr_max_diff_px: float = 1.0
    speckle_area_frac: float = 5e-4
    speckle_range_px: float = 2.0
    min_texture: float = 0.2
    strip_rows: int | None = None
    histogram_levels: float = 5.0


def match_dense(left: np.ndarray, right: np.ndarray, *, max_disparity: float,
                roi: np.ndarray | None = None, fill_holes: bool = False,
                refine: "RefineParams | dict | bool | None" = None, **sgm_options) -> DenseResult:
    """Dense left-view disparity, strict and (optionally) hole-filled.

    :param left: (H, W, 3) uint8 BGR or (H, W) uint8 gray, rectified left.
    :param right: same shape and dtype, rectified right.
    :param max_disparity: float, px, largest disparity searched (>= 1);
        rounded up to OpenCV's multiple of 16 levels.
    :param roi: (H, W) bool or None; only these left pixels are matched.
    :param fill_holes: also return the filled map (see module docstring).
    :param sgm_options: the fields of :class:`SgmOptions` (block_size,
        uniqueness_ratio, lr_max_diff_px, speckle_area_frac,
        speckle_range_px, min_texture, strip_rows); another name is a
        TypeError.
    :param refine: RefineParams, a dict of its fields, True (defaults) or
        None / False: sub-pixel refinement of the checked map by
        :func:`refine_disparity`, over the matched rectangles before the ROI
        cut (windows keep their context); pixels whose fit moves them more
        than ``max_shift_px`` become NaN. The filled map is seeded from the
        refined values.
    :returns: DenseResult with float32 (H, W) maps, NaN = none.
    """
    o = SgmOptions(**sgm_options)
    gl, gr = _check_pair(left, right, max_disparity)
    if o.histogram_levels > 0:
        matched = match_histogram(gr, gl)
        # only a pair that really exposed apart (a few levels of difference is
        # the views' own content: Middlebury motorcycle 3.0, rendered pairs 0.9)
        if float(np.mean(cv2.absdiff(matched, gr))) > o.histogram_levels:
            gr = matched
    h, w = gl.shape
    block = default_block_size(gl.shape) if o.block_size is None else int(o.block_size)
    if block < 1 or block % 2 == 0:
        raise PluginError(f"ground stereo: block_size must be odd and >= 1, got {block}")
    p = _Params(num_disparities(max_disparity), block, int(o.uniqueness_ratio),
                float(o.lr_max_diff_px), float(o.speckle_area_frac), float(o.speckle_range_px),
                float(o.min_texture))

    refine_params = _refine_params(refine)
    speckle_area = int(round(p.speckle_area_frac * h * w)) if p.speckle_area_frac > 0 else 0
    if speckle_area:
        speckle_area = max(16, speckle_area)
    # Context each side: the disparity range (a left pixel's match lies up to
    # n_disp to its left, a right pixel's up to n_disp to its right) plus
    # room for windows and SGM paths; padding only where the image ends.
    col_margin = 2 * block + 16
    ctx = p.n_disp + col_margin
    matchers = _matchers(p)
    # Texture once on the whole image: a crop's inner pixels lie farther
    # from its cut than the Sobel + block reach, so their values are the same.
    texture_ok = _texture_ok(gl, p)
    # one thread matches the right views of every crop of this call
    with ThreadPoolExecutor(1, thread_name_prefix="sgbm-right") as pool:
        if roi is None:
            region = np.ones((h, w), bool)
            checked = _match_crop(gl, gr, p, ctx, ctx, speckle_area, matchers, pool)
            if refine_params is not None:
                checked = refine_disparity(gl, gr, checked, refine_params)
            keep = texture_ok
        else:
            region = check_shape(roi, [h, w], "roi", dtype=bool)
            crops = _roi_crops(region, o.strip_rows, block + 8, ctx)
            # The crops' margins overlap: where they cover more than the whole
            # image would (bands over most of a survey frame: 1.4x), one match
            # of the whole image is cheaper, and its paths see more context.
            if sum((yb - ya) * (x1 - x0 + 2 * ctx) for _, _, ya, yb, x0, x1, _, _ in crops) >= h * (w + 2 * ctx):
                checked = _match_crop(gl, gr, p, ctx, ctx, speckle_area, matchers, pool)
            else:
                checked = np.full((h, w), np.nan, np.float32)
                for y0, y1, ya, yb, x0, x1, xa, xb in crops:
                    crop = _match_crop(gl[ya:yb, xa:xb], gr[ya:yb, xa:xb], p,
                                       ctx - (x0 - xa), ctx - (xb - x1), speckle_area, matchers, pool)
                    checked[y0:y1, x0:x1] = crop[y0 - ya:y1 - ya, x0 - xa:x1 - xa]
            if refine_params is not None:
                # Once over the matched rectangles (not per crop: their margins
                # overlap), before the ROI cut so windows keep their context.
                checked = _refine_box(gl, gr, checked, refine_params)
            keep = texture_ok & region
    strict = _nan_except(checked, keep)
    filled = None
    if fill_holes:
        # Seeds: every checked value; SGM's propagation into weakly textured
        # areas beats a scanline fill there, it is only too weak to be strict.
        filled = _fill_background(_nan_except(checked, region), region)
        filled[~region] = np.nan
        filled = filled.astype(np.float32)
    return DenseResult(strict, filled)


def compute_disparity(left: np.ndarray, right: np.ndarray, *, max_disparity: float,
                      roi: np.ndarray | None = None, fill_holes: bool = False,
                      **options) -> np.ndarray:
    """Dense left-view disparity of a rectified pair.

    :param left: (H, W, 3) uint8 BGR or (H, W) uint8, rectified left image.
    :param right: same shape, rectified right image.
    :param max_disparity: float, px, largest disparity searched.
    :param roi: (H, W) bool or None: match only these left pixels.
    :param fill_holes: False (strict: NaN where unreliable) or True (holes
        inside the ROI filled from the background side).
    :param options: further keyword arguments of :func:`match_dense`.
    :returns: (H, W) float32, px, ``x_right = x_left - d``; NaN = none.
    """
    res = match_dense(left, right, max_disparity=max_disparity, roi=roi,
                      fill_holes=fill_holes, **options)
    return res.filled if fill_holes else res.strict


def _refine_params(refine) -> "RefineParams | None":
    if refine is None or refine is False:
        return None
    if refine is True:
        return RefineParams()
    if isinstance(refine, RefineParams):
        return refine
    if isinstance(refine, dict):
        fields = list(RefineParams.__dataclass_fields__)
        for key in refine:
            if key not in fields:
                hint = closest(key, fields)
                raise PluginError(f"disparity refinement: unknown option '{key}'"
                                  + (f" (did you mean '{hint}'?)" if hint else ""))
        return RefineParams(**refine)
    raise PluginError(f"disparity refinement: refine must be a dict, True or None, got {refine!r}")


@dataclass(frozen=True)
class RefineParams:
    """Tuning of :func:`refine_disparity` (see there), px unless noted.

    window_px: odd window side; iterations: Gauss-Newton steps;
    max_shift_px: largest move from the input (beyond it the input was
    wrong); min_gradient: gray levels / px, RMS of the window's zero-mean x
    gradient below which the fit is not trusted; converged_px: largest
    last update of a refined pixel; min_valid_frac: share of the window
    that must hold input disparities; edge_jump_px: pixels within half a
    window of an input jump larger than this (between pixels 2 apart) are
    left alone (0: no such guard).
    """

    window_px: int = 9
    iterations: int = 3
    max_shift_px: float = 1.0
    min_gradient: float = 1.0
    converged_px: float = 0.05
    min_valid_frac: float = 0.5
    edge_jump_px: float = 1.0

    def __post_init__(self):
        if self.window_px < 3 or self.window_px % 2 == 0:
            raise PluginError(f"disparity refinement: window_px must be odd and >= 3, got {self.window_px}")
        if self.iterations < 1:
            raise PluginError(f"disparity refinement: iterations must be >= 1, got {self.iterations}")
        if not (self.max_shift_px > 0 and self.min_gradient >= 0 and self.converged_px > 0
                and 0 < self.min_valid_frac <= 1 and self.edge_jump_px >= 0):
            raise PluginError("disparity refinement: need max_shift_px > 0, min_gradient >= 0, "
                              "converged_px > 0, 0 < min_valid_frac <= 1, edge_jump_px >= 0")


@functools.lru_cache(maxsize=4)
def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) float32 x and y of every pixel (read-only, kept: a fresh pair
    per call costs page faults on every frame)."""
    xs = np.arange(w, dtype=np.float32)[None, :].repeat(h, axis=0)
    ys = np.arange(h, dtype=np.float32)[:, None].repeat(w, axis=1)
    xs.flags.writeable = ys.flags.writeable = False
    return xs, ys


def _gradient_sums(L, wv, n_safe, box, tmp):
    """The fixed parts of :func:`refine_disparity`'s window fits: g (the
    masked x gradient), its window sums s_g, the window's gradient energy gg
    and 1 / gg (0 where gg <= 0). ``tmp``: a float32 scratch buffer."""
    # The left view's gradient (central differences) stands in for the warped
    # right one's: the window sums of g then stay fixed over the iterations.
    g = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    g *= wv
    s_g = box(g)
    # gg = box(g * g) - s_g * s_g / n_safe
    gg = box(np.multiply(g, g, out=tmp))
    np.multiply(s_g, s_g, out=tmp)
    tmp /= n_safe
    gg -= tmp
    # 1 / gg where gg > 0, else 0: the reciprocal is finite, so multiplying
    # by the mask is exact (and cheaper than np.where)
    inv_gg = np.maximum(gg, 1e-12)
    np.divide(1.0, inv_gg, out=inv_gg)
    inv_gg *= gg > 0
    return g, s_g, gg, inv_gg


def refine_disparity(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                     params: RefineParams = RefineParams()) -> np.ndarray:
    """Sub-pixel refinement of a dense disparity map by 1-D Lucas-Kanade.

    Per pixel, ``d`` minimises ``sum_w (R(x - d, y) - L(x, y) - c)^2`` over
    the ``window_px`` square window ``w`` around it (``c``: a free intensity
    offset between the views, so a brightness difference does not bias
    ``d``). Gauss-Newton from the input map, vectorised over the whole map:
    the right image (bicubic) and its x gradient are warped by each pixel's
    current ``d_j``; linearised there, ``R(x_j - d) ~ R_w,j - g_j (d - d_j)``
    with ``g`` the mean of both views' gradients, so every window is a line
    fit of ``a_j = R_w,j - L_j + g_j d_j`` against ``g_j``; its slope is the
    new ``d`` (box-filter sums). Building the fit from each neighbour's own
    linearisation (rather than summing their residuals as an update) keeps
    the iteration an average, which converges; the residual-sum form
    amplifies the modes where the box filter's spectrum is negative.

    SGM's sub-pixel step (a parabola through three aggregated costs) is
    biased towards integer disparities and carries the aggregation's noise;
    the refinement fits the intensities themselves. Per pixel, where the
    window holds enough signal (at least ``min_valid_frac`` of it with input
    disparities, RMS zero-mean gradient >= ``min_gradient``, no input jump
    within half a window): converged -> the refined value; moved more than
    ``max_shift_px`` from the input -> NaN (the input was wrong: SGM is
    within a pixel where it is right). Elsewhere the fit is no evidence
    either way and the input value stays.

    :param left, right: (H, W) uint8 gray or (H, W, 3) BGR, rectified pair.
    :param disparity: (H, W) float, px, ``x_right = x_left - d``; NaN = none.
    :returns: (H, W) float32, px; NaN where the input had none or diverged.
    """
    gl, gr = _gray(left, "left"), _gray(right, "right")
    if gr.shape != gl.shape:
        raise ShapeError(f"right: shape {gr.shape} does not match left {gl.shape}")
    d0 = check_shape(disparity, list(gl.shape), "disparity").astype(np.float32)
    h, w = gl.shape
    valid = np.isfinite(d0)
    if not valid.any():
        return d0.copy()
    L = gl.astype(np.float32)
    R = gr.astype(np.float32)
    k = (params.window_px, params.window_px)

    def box(a, dst=None):
        return cv2.boxFilter(a, -1, k, dst=dst, normalize=False, borderType=cv2.BORDER_CONSTANT)

    # Same arithmetic (operation order included) as the plain expressions in
    # the comments, in a few reused buffers: fresh frame-sized temporaries
    # cost page faults that outweigh the arithmetic itself.
    tmp = np.empty((h, w), np.float32)
    wv = valid.astype(np.float32)
    n = box(wv)
    n_safe = np.maximum(n, 1.0)
    g, s_g, gg, inv_gg = _gradient_sums(L, wv, n_safe, box, tmp)
    start = cv2.copyTo(d0, valid.view(np.uint8), np.zeros((h, w), np.float32))
    d = start.copy()
    map_x0, map_y = _pixel_grid(h, w)
    map_x, rw, a, ga = (np.empty((h, w), np.float32) for _ in range(4))
    step = np.zeros((h, w), np.float32)
    for _ in range(params.iterations):
        # Bilinear warp: measured on the rendered flights it leaves less
        # residual bias by fractional disparity than bicubic (0.01 vs 0.035 px).
        np.subtract(map_x0, d, out=map_x)
        rw = cv2.remap(R, map_x, map_y, cv2.INTER_LINEAR, dst=rw, borderMode=cv2.BORDER_REPLICATE)
        # a = (rw - L + g * d) * wv
        np.subtract(rw, L, out=a)
        a += np.multiply(g, d, out=tmp)
        a *= wv
        # ga = box(g * a) - s_g * box(a) / n_safe
        ga = box(np.multiply(g, a, out=tmp), dst=ga)
        tmp = box(a, dst=tmp)
        tmp *= s_g
        tmp /= n_safe
        ga -= tmp
        # step = clip(ga * inv_gg - d, -max_shift, max_shift) * wv; d = d + step
        np.multiply(ga, inv_gg, out=step)
        step -= d
        np.clip(step, -params.max_shift_px, params.max_shift_px, out=step)
        step *= wv
        d += step
    rms_gradient = np.sqrt(np.divide(np.maximum(gg, 0.0, out=tmp), n_safe, out=tmp), out=tmp)
    signal = valid & (n >= params.min_valid_frac * params.window_px ** 2) \
        & (rms_gradient >= params.min_gradient)
    if params.edge_jump_px > 0:
        # A window across a depth edge mixes two surfaces: leave those alone.
        near = _near_jumps(d0, params.edge_jump_px, params.window_px // 2)
        if near is not None:
            signal &= near == 0
    diverged = signal & (np.abs(d - start) > params.max_shift_px)
    refined = signal & ~diverged & (np.abs(step) <= params.converged_px)
    out = _nan_except(d0, valid & ~diverged)
    return cv2.copyTo(d, refined.view(np.uint8), out)


def plumb_line_roi(shape: tuple[int, ...], points_cam: np.ndarray, down_cam: np.ndarray,
                   calibration, *, drop_m: float = 60.0, half_width_px: int = 24,
                   samples: int = 32, min_depth_m: float = 0.5) -> np.ndarray:
    """Bands around the image of the plumb lines below conductor points.

    Each point ``p`` is followed down ``p + t * down_cam``, ``t`` in
    ``[0, drop_m]``; the projected polyline (pinhole of ``calibration``)
    is drawn ``2 * half_width_px + 1`` px wide. Where the ground lies on
    that line is exactly what the judge asks for, so matching only there is
    enough.

    :param shape: (H, W[, 3]) of the (left) image.
    :param points_cam: (N, 3) float64, m, conductor points in this camera's
        frame (x right, y down, z forward); NaN rows are skipped.
    :param down_cam: (3,) float64, the gravity direction in the same frame
        (from the pose; normalised here).
    :param calibration: StereoCalibration (focal_px, cx_px, cy_px).
    :param drop_m: float, m, how far below each point to follow the line.
    :param half_width_px: int, px, band half width (pose and line errors).
    :param samples: int, points per plumb line (curved by perspective only
        in spacing: the polyline is exact for a pinhole).
    :param min_depth_m: float, m, parts closer than this (or behind) are cut.
    :returns: (H, W) bool ROI of the left image.
    """
    h, w = int(shape[0]), int(shape[1])
    pts = check_shape(points_cam, ["N", 3], "points_cam")
    down = check_shape(down_cam, [3], "down_cam")
    norm = float(np.linalg.norm(down))
    if not (norm > 0 and np.isfinite(norm)):
        raise PluginError(f"plumb_line_roi: down_cam must be a finite non-zero vector, got {down}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    mask = np.zeros((h, w), np.uint8)
    if len(pts) == 0:
        return mask.astype(bool)
    t = np.linspace(0.0, float(drop_m), int(samples))
    line = pts[:, None, :] + t[None, :, None] * (down / norm)[None, None, :]   # (N, S, 3)
    z = line[..., 2]
    f, cx, cy = float(calibration.focal_px), float(calibration.cx_px), float(calibration.cy_px)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([f * line[..., 0] / z + cx, f * line[..., 1] / z + cy], axis=-1)
    front = z > min_depth_m
    far = 4.0 * max(h, w)          # keep cv2's integer coordinates in range
    polys = []
    for k in range(len(pts)):
        seg = uv[k][front[k]]
        if len(seg) >= 2:
            polys.append(np.round(np.clip(seg, -far, far)).astype(np.int32))
        elif len(seg) == 1:
            polys.append(np.repeat(np.round(np.clip(seg, -far, far)).astype(np.int32), 2, axis=0))
    cv2.polylines(mask, polys, False, 1, thickness=2 * int(half_width_px) + 1)
    return mask.astype(bool)


# -------------------------------------------------------------------------
# Sparse
# -------------------------------------------------------------------------


@dataclass(frozen=True)
class SparseMatches:
    """Sparse left-right matches of a rectified pair.

    points_left_px: (N, 2) float64, px, (x, y) of the left keypoints.
    disparity_px:   (N,) float64, px, ``x_left - x_right`` (>= 0).
    row_diff_px:    (N,) float64, px, ``y_right - y_left`` (epipolar residual).
    """

    points_left_px: np.ndarray
    disparity_px: np.ndarray
    row_diff_px: np.ndarray

    def to_image(self, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) float32 disparity, NaN except at the rounded keypoints."""
        out = np.full(shape[:2], np.nan, np.float32)
        xy = np.round(self.points_left_px).astype(int)
        ok = (xy[:, 0] >= 0) & (xy[:, 0] < shape[1]) & (xy[:, 1] >= 0) & (xy[:, 1] < shape[0])
        out[xy[ok, 1], xy[ok, 0]] = self.disparity_px[ok]
        return out


def _right_view_mask(mask_left: np.ndarray, reach_px: int) -> np.ndarray:
    """Right-image columns a left mask can match: x - d for d in [0, reach_px].

    :param mask_left: (H, W) uint8 (0 / 255).
    :returns: (H, W) uint8, the mask spread ``reach_px`` columns to the left.
    """
    # dilate: dst(x) = max src(x + i - anchor), i in [0, reach]; anchor 0
    # makes dst(x) = max src(x .. x + reach).
    return cv2.dilate(mask_left, np.ones((1, reach_px + 1), np.uint8), anchor=(0, 0),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)


def match_sparse(left: np.ndarray, right: np.ndarray, *, max_disparity: float,
                 roi: np.ndarray | None = None, ratio: float = 0.75,
                 max_row_diff_px: float = 1.0, max_features: int = 4000,
                 mutual: bool = True) -> SparseMatches:
    """SIFT matches along epipolar rows (see module docstring).

    :param left: (H, W, 3) uint8 BGR or (H, W) uint8, rectified left.
    :param right: same shape, rectified right.
    :param max_disparity: float, px, largest accepted disparity.
    :param roi: (H, W) bool or None, left pixels where keypoints may lie.
    :param ratio: Lowe's ratio (best / second best descriptor distance).
    :param max_row_diff_px: float, px, epipolar tolerance.
    :param max_features: int, keypoints per image (strongest kept).
    :param mutual: also require the left point to be the right point's best.
    :returns: SparseMatches (possibly empty).
    """
    gl, gr = _check_pair(left, right, max_disparity)
    h, w = gl.shape
    mask_l = mask_r = None
    if roi is not None:
        region = check_shape(roi, [h, w], "roi", dtype=bool)
        mask_l = region.astype(np.uint8) * 255
        mask_r = _right_view_mask(mask_l, int(math.ceil(max_disparity)) + 1)
    sift = cv2.SIFT_create(nfeatures=int(max_features))
    kl, dl = sift.detectAndCompute(gl, mask_l)
    kr, dr = sift.detectAndCompute(gr, mask_r)
    empty = SparseMatches(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    if dl is None or dr is None or len(kl) == 0 or len(kr) < 2:
        return empty
    pl = np.array([k.pt for k in kl], np.float64)
    pr = np.array([k.pt for k in kr], np.float64)
    # Lowe's test over ALL right descriptors (a match must be distinctive in
    # the whole image, not just among the few on its row), then the
    # epipolar / range check on the winner.
    bf = cv2.BFMatcher(cv2.NORM_L2)
    knn = bf.knnMatch(dl, dr, k=2)
    pairs = np.array([(m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance)
                      for m in knn if len(m) == 2], np.float64).reshape(-1, 4)
    i, j = pairs[:, 0].astype(int), pairs[:, 1].astype(int)
    keep = pairs[:, 2] < ratio * pairs[:, 3]
    if mutual:
        back = np.full(len(pr), -1)
        for m in bf.match(dr, dl):
            back[m.queryIdx] = m.trainIdx
        keep &= back[j] == i
    disp = pl[i, 0] - pr[j, 0]
    dy = pr[j, 1] - pl[i, 1]
    keep &= (np.abs(dy) <= max_row_diff_px) & (disp >= 0) & (disp <= max_disparity)
    return SparseMatches(pl[i[keep]], disp[keep], dy[keep])


def estimate_max_disparity(left: np.ndarray, right: np.ndarray, *, upper_px: float | None = None,
                           percentile: float = 99.0, margin: float = 1.2) -> float:
    """A search range from sparse SIFT matches: a high percentile x margin, px.

    :param left, right: rectified pair as in :func:`match_sparse`.
    :param upper_px: float or None, largest range considered (default: a
        quarter of the image width).
    :returns: float, px, at least 16; ``upper_px`` when there are too few
        matches (fewer than 8) to tell.
    """
    w = np.asarray(left).shape[1]
    upper = float(upper_px) if upper_px is not None else max(16.0, w / 4.0)
    m = match_sparse(left, right, max_disparity=upper)
    if len(m.disparity_px) < 8:
        return upper
    return float(min(upper, max(16.0, margin * np.percentile(m.disparity_px, percentile))))


# -------------------------------------------------------------------------
# Backends
# -------------------------------------------------------------------------


def _max_disparity(calibration, max_disparity, min_depth_m) -> float:
    if min_depth_m is not None:
        return float(calibration.focal_px) * float(calibration.baseline_m) / float(min_depth_m)
    return float(max_disparity)


def _triangulate(x_px, y_px, d_px, calibration) -> np.ndarray:
    """(N, 3) float64 left-camera points, m, from pixel (x, y) and disparity."""
    f, b = float(calibration.focal_px), float(calibration.baseline_m)
    z = f * b / d_px
    return np.column_stack([(x_px - float(calibration.cx_px)) * z / f,
                            (y_px - float(calibration.cy_px)) * z / f, z]).astype(np.float64)


def _check_options(options: dict, func, backend: str) -> dict:
    """Unknown option names fail at creation, naming the closest valid one
    (func's keywords; match_dense's: SgmOptions' fields and refine)."""
    valid = ([*SgmOptions.__dataclass_fields__, "refine"] if func is match_dense else
             [k for k in inspect.signature(func).parameters
              if k not in ("left", "right", "max_disparity", "roi", "fill_holes")])
    for key in options:
        if key not in valid:
            hint = closest(key, valid)
            raise PluginError(f"{backend} ground reconstructor: unknown option '{key}'"
                              + (f" (did you mean '{hint}'?)" if hint else ""))
    return dict(options)


def _check_classes(classes_left, shape) -> np.ndarray:
    return check_shape(classes_left, list(shape[:2]), "classes_left", dtype=np.uint8)


def drop_disparity_edges(disp: np.ndarray, jump_px: float, margin_px: int) -> np.ndarray:
    """(H, W) float32 disparity with NaN within ``margin_px`` of a jump.

    A jump: the disparities of two valid pixels 2 px apart (in x or y) differ
    by more than ``jump_px``. NaN (unmatched) neighbours are no jump."""
    d = np.asarray(disp, dtype=np.float32)
    near = _near_jumps(d, jump_px, margin_px)
    if near is None:
        return d
    return _nan_except(d, near == 0)


def _near_jumps(d: np.ndarray, jump_px: float, margin_px: int) -> np.ndarray | None:
    """(H, W) uint8, 1 within ``margin_px`` of a jump (see
    :func:`drop_disparity_edges`) of the float32 map ``d``; None: no jump."""
    jump = np.zeros(d.shape, bool)
    with np.errstate(invalid="ignore"):
        dx = np.abs(d[:, 2:] - d[:, :-2]) > jump_px
        dy = np.abs(d[2:, :] - d[:-2, :]) > jump_px
    jump[:, 1:-1] |= dx
    jump[1:-1, :] |= dy
    if not jump.any():
        return None
    k = 2 * int(margin_px) + 1
    return cv2.dilate(jump.view(np.uint8), np.ones((k, k), np.uint8))


class SgbmGroundReconstructor:
    """Dense ground points from :func:`match_dense` (strict pixels only).

    max_disparity:  float, px, search range (ignored when min_depth_m is set).
    min_depth_m:    float, m, or None: range = focal_px * baseline_m / min_depth_m.
    stride_px:      int, >= 1, keep every stride-th pixel in x and y (the
                    judge does not need every pixel).
    edge_jump_px, edge_margin_px: pixels within ``edge_margin_px`` of a
                    disparity jump larger than ``edge_jump_px`` (between
                    neighbours 2 px apart) are dropped: block matching
                    fattens a foreground edge (a crown seen against the
                    ground) onto the background, and those pixels would
                    triangulate in mid-air, above the ground they show.
                    edge_margin_px 0 disables.
    measure_jump_px: float or None: pixels within ``edge_margin_px`` of a
                    smaller jump than ``edge_jump_px``, larger than this, are
                    kept but flagged as not measuring a height (reconstruct's
                    ``flags``): block matching ramps a crown's edge into its
                    background over several pixels rather than jumping, and
                    on the ramp the points land behind the crown (on rendered
                    farmland a ray grazing a crown rim lands a median 0.74 m
                    beyond it); they still count as seen. None: no flag.
    refine:         None (off), True or a dict of :class:`RefineParams`:
                    sub-pixel refinement of the matched map (see
                    :func:`refine_disparity`), before the edge drop.
    options:        keyword arguments of :func:`match_dense` (block_size,
                    uniqueness_ratio, lr_max_diff_px, min_texture, ...);
                    fill_holes is refused (points must be measured).
    """

    def __init__(self, max_disparity: float = 64.0, min_depth_m: float | None = None,
                 stride_px: int = 1, edge_jump_px: float = 1.0, edge_margin_px: int = 4,
                 measure_jump_px: float | None = None, refine=None, **options):
        if "fill_holes" in options:
            raise PluginError("sgbm ground reconstructor: fill_holes is not allowed "
                              "(filled pixels are not measurements)")
        if int(stride_px) < 1:
            raise PluginError(f"sgbm ground reconstructor: stride_px must be >= 1, got {stride_px}")
        if min_depth_m is not None and not min_depth_m > 0:
            raise PluginError(f"sgbm ground reconstructor: min_depth_m must be > 0, got {min_depth_m}")
        self.max_disparity, self.min_depth_m = float(max_disparity), min_depth_m
        self.stride_px, self.options = int(stride_px), _check_options(options, match_dense, "sgbm")
        if not edge_jump_px > 0 or int(edge_margin_px) < 0:
            raise PluginError("sgbm ground reconstructor: need edge_jump_px > 0 and edge_margin_px >= 0")
        self.edge_jump_px, self.edge_margin_px = float(edge_jump_px), int(edge_margin_px)
        if measure_jump_px is not None and not 0 < measure_jump_px <= edge_jump_px:
            raise PluginError("sgbm ground reconstructor: measure_jump_px must be in (0, edge_jump_px], "
                              f"got {measure_jump_px}")
        self.measure_jump_px = None if measure_jump_px is None else float(measure_jump_px)
        self.refine = _refine_params(refine)

    def disparity(self, image_left, image_right, calibration, roi=None) -> np.ndarray:
        """(H, W) float32 strict disparity, px (NaN = none), refined when configured."""
        md = _max_disparity(calibration, self.max_disparity, self.min_depth_m)
        return match_dense(image_left, image_right, max_disparity=md, roi=roi,
                           fill_holes=False, refine=self.refine, **self.options).strict

    def reconstruct(self, image_left, image_right, classes_left, calibration,
                    roi: np.ndarray | None = None, flags: bool = False):
        """See :class:`clearance_engine.backends.GroundReconstructor`.

        :param roi: (H, W) bool or None, left pixels to match (e.g. bands
            around projected conductor plumb lines).
        :param flags: also return (M,) bool, True where a point measures a
            height (see ``measure_jump_px``).
        :returns: (M, 3) float64 points_cam, m, and (M,) uint8 classes[, flags].
        """
        classes = _check_classes(classes_left, np.asarray(image_left).shape)
        disp = self.disparity(image_left, image_right, calibration, roi)
        ramp = None
        if self.edge_margin_px > 0:
            if flags and self.measure_jump_px is not None:
                ramp = _near_jumps(disp, self.measure_jump_px, self.edge_margin_px)
            disp = drop_disparity_edges(disp, self.edge_jump_px, self.edge_margin_px)
        # Only the stride grid is triangulated: test it alone (row-major
        # order on the grid is the full image's order of those pixels).
        s = self.stride_px
        grid = disp[::s, ::s]
        ys, xs = np.nonzero(np.isfinite(grid) & (grid > 0))
        d = grid[ys, xs].astype(np.float64)
        ys, xs = ys * s, xs * s
        pts = _triangulate(xs.astype(np.float64), ys.astype(np.float64), d, calibration)
        if not flags:
            return pts, classes[ys, xs]
        measures = np.ones(len(pts), bool) if ramp is None else ramp[ys, xs] == 0
        return pts, classes[ys, xs], measures


class SiftGroundReconstructor:
    """Sparse ground points from :func:`match_sparse`.

    max_disparity, min_depth_m: as :class:`SgbmGroundReconstructor`.
    options: keyword arguments of :func:`match_sparse` (ratio,
             max_row_diff_px, max_features, mutual).
    """

    def __init__(self, max_disparity: float = 64.0, min_depth_m: float | None = None, **options):
        if min_depth_m is not None and not min_depth_m > 0:
            raise PluginError(f"sift ground reconstructor: min_depth_m must be > 0, got {min_depth_m}")
        self.max_disparity, self.min_depth_m = float(max_disparity), min_depth_m
        self.options = _check_options(options, match_sparse, "sift")

    def reconstruct(self, image_left, image_right, classes_left, calibration,
                    roi: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """See :class:`clearance_engine.backends.GroundReconstructor`."""
        shape = np.asarray(image_left).shape
        classes = _check_classes(classes_left, shape)
        md = _max_disparity(calibration, self.max_disparity, self.min_depth_m)
        m = match_sparse(image_left, image_right, max_disparity=md, roi=roi, **self.options)
        ok = m.disparity_px > 0
        xy, d = m.points_left_px[ok], m.disparity_px[ok]
        pts = _triangulate(xy[:, 0], xy[:, 1], d, calibration)
        xi = np.clip(np.round(xy[:, 0]).astype(int), 0, shape[1] - 1)
        yi = np.clip(np.round(xy[:, 1]).astype(int), 0, shape[0] - 1)
        return pts, classes[yi, xi]


@hookimpl
def clearance_register_ground_reconstructors() -> list[BackendSpec]:
    return [
        BackendSpec(GROUND_RECONSTRUCTOR, "sgbm", SgbmGroundReconstructor,
                    "dense semi-global matching, left-right/uniqueness/texture checked, ROI-restricted"),
        BackendSpec(GROUND_RECONSTRUCTOR, "sift", SiftGroundReconstructor,
                    "sparse SIFT matches, ratio test and epipolar (same-row) check", priority=-1),
    ]
