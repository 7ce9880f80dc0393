r"""Power line 3D from a rectified stereo pair: the epipolar method, with the
ambiguities of a real line array handled (OpenCV + numpy, no weights).

Input: the left and right 1-px centreline masks of a *rectified* pair (the
line detector's output, e.g. ``cv2.ximgproc.thinning``), optionally its
probability maps, and the rectified pinhole model (``f``, ``cx``, ``cy``,
baseline ``B``; a point at left column ``x`` is at ``x - d`` in the right
image and at depth ``Z = f B / d``).

1. **Curves.** Staircase corners are removed from the thinned masks, then
   junction pixels (3+ neighbours) and their ring are cut
   out of each centreline mask, the remaining 8-connected pieces are linked
   end to end when their gap is short and their end tangents continue each
   other (bridges detector breaks and keeps two conductors that cross in the
   image apart), and curves shorter than ``min_length_frac`` of the image
   width are dropped (clutter). A curve's pixels are ordered along its
   principal axis (a conductor's image is a graph over its span direction).
2. **Sub-pixel centre** from the line's cross-profile: the probability map
   (a blurred centreline when none is given) is sampled across the local
   tangent at -2..2 px, a parabola through the peak gives a first centre,
   and the profile's centroid over +-3 px around it refines it twice
   (unbiased for any symmetric profile, also a wide flat-topped one).
3. **Row crossings.** Where a curve crosses a rectified row, a quadratic
   fitted to the sub-pixel centres over ``fit_half_window_px`` along the
   curve (in the curve's principal frame) is intersected with the row: at
   a shallow crossing the few pixels of the row's own run cannot place it.
   The *crossing angle* ``theta`` between the curve tangent and the
   row is measured there: a centre error ``s_n`` across the line becomes
   ``s_n / sin(theta)`` along the row, and a residual vertical misalignment
   ``dy`` of the rectification becomes ``dy / tan(theta)``, so crossings
   under ``min_crossing_angle_deg`` are dropped rather than matched into
   wrong depths (why the published rig rolls its upper baseline 10 deg).
4. **Matching.** Every left curve is tried against every right curve: on
   their common rows the disparities ``d = xL - xR`` inside the depth range
   are fitted with a robust disparity model (2-point RANSAC on ``d`` along
   the curve, then iteratively reweighted least squares): disparity
   continuity along the line. The model is exact for a conductor lying in
   a plane: ``d = a x + b y + c``, or with ``up_cam`` the vertical plane
   (two parameters, see ``_model_basis``; with ``along_cam``, the span
   directions the towers fix, the plane's azimuth is drawn towards the
   nearest within ``direction_gate_deg``, sigma ``direction_prior_deg``:
   on one frame's few metres of line it is the model's weakest parameter,
   see ``_solve``). Models are extracted one after
   another with the tight gate; models that interleave along the curve are
   one conductor whose centres wander more than their sigma (the same two
   curves cannot match at two depths on alternate rows) and are refitted as
   one with the gate widened to their residuals' robust scale; models on
   separate stretches stay apart (a curve that is two conductors at
   different depths in one view gets one each); a model is a
   candidate when it explains enough rows. The chosen candidates are the
   largest total of matched rows with no crossing used twice and the
   left-to-right order preserved between the views on shared rows (exact
   branch and bound). Rows that a rejected candidate explains as well, and
   that only one chosen candidate excludes, have no unique depth and are
   dropped (a line seen in one view beside its neighbour, a ghost line).
   Then a left-right check per point: a match is dropped
   when another crossing of either image lies within tolerance of where its
   model puts the partner (ambiguous), and rows where two chosen candidates
   swap order (a near and a far line crossing in the image) are dropped.
5. **Triangulation** with the model's disparity ``d`` at the row (the
   per-row ``xL - xR`` scatters by ``sigma_x = s_n / sin theta``, the model
   of the whole curve averages it; with ``up_cam`` the point is the ray's
   intersection with the conductor's vertical plane): ``Z = f B / d``,
   ``X = (x - cx) Z / f``, ``Y = (y - cy) Z / f``. ``sigma_Z = Z^2
   sigma_m / (f B)`` with ``sigma_m`` the model's own uncertainty at the
   point (least-squares covariance over the per-row ``sigma_d^2 = s_xL^2 +
   s_xR^2 + (dy / tan theta)^2``, scaled by the residuals and by the rows a
   crossing's fit window spans, plus the misalignment bias ``dy / tan
   theta`` the fit cannot average).
6. **Conductors in 3D.** Each chosen candidate is a fragment, fitted with
   a catenary in its vertical plane (``up_cam``, world up in the rectified
   camera frame; without it the plane of the significant sag, weighing the
   depth noise along the viewing ray, else the image's across-line
   direction) by reweighted Gauss-Newton with outlier rejection. Outliers
   that form a long stretch of their own are split off as another
   conductor; fragments lying on each other's catenary without covering the
   same stretch are merged (a conductor broken in the image; one disparity
   model is refitted over the merged pieces); side-by-side
   ones stay apart (resolved sub-conductors; a bundle merged in the image
   is one conductor); short ones are dropped; outliers leave the output.

Catenary parametrisation in the plane (``s`` along the horizontal span
direction from the fragment centroid, ``h`` up): ``h(s) = c + (cosh(k s +
asinh m) - sqrt(1 + m^2)) / k`` with height ``c`` and slope ``m`` at
``s = 0`` and curvature ``k = 1/a`` (``a`` = horizontal tension / weight per
length); its limit ``k -> 0`` is the straight line ``c + m s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import cv2
import numpy as np

from clearance_engine.arrays import check_shape
from clearance_engine.backends import LINE_RECONSTRUCTOR, BackendSpec
from clearance_engine.errors import PluginError, ShapeError
from clearance_engine.hookspecs import hookimpl


@dataclass(frozen=True)
class EpipolarParams:
    """Parameters of :class:`EpipolarLineReconstructor` (px are image pixels).

    min_length_frac:        image curves shorter than this fraction of the
                            image width are clutter.
    link_gap_px:            largest gap bridged between curve pieces.
    link_angle_deg:         pieces link when their end tangents and the gap
                            agree within this angle.
    tangent_half_window:    px each side of a centre for its tangent (the
                            cross-profile direction).
    fit_half_window_px:     px along the curve each side of a crossing for
                            the local quadratic intersected with the row.
    border_px:              crossings this close to the image edge are dropped
                            (their cross-profile is cut off).
    min_crossing_angle_deg: crossings whose tangent is closer than this to
                            the row (epipolar) direction are dropped.
    min_depth_m, max_depth_m: depth range searched (disparity range).
    sigma_normal_px:        floor of the centre localisation across a line.
    unsupported_sigma_normal_px: floor instead where the cross-profile is
                            empty around the centre (the centre is then the
                            detector's pixel chain, known to its pixel:
                            1/sqrt(12) px; its staircase repeats along the
                            curve, so the disparity model cannot average it:
                            on the published farmland flight such a line lay
                            0.72 m off, sigma 0.37 m with the supported floor).
    max_sigma_normal_px:    crossings whose local line fit scatters more than
                            this (a junction, a kink, clutter touching) are
                            dropped.
    row_misalignment_px:    expected residual vertical misalignment of the
                            rectification (enters sigma_d as dy / tan theta).
    match_tol_px:           floor of the disparity inlier tolerance ...
    match_nsigma:           ... else this many sigma_d.
    max_model_scale_px:     widest inlier gate of the disparity model (3 robust
                            sigmas of its residuals, at most this).
    min_match_rows:         fewest agreeing rows of a pairing.
    min_inlier_frac:        share of the common rows a pairing must explain.
    ordering_violation_frac: two pairings swapping order on more than this
                            share of their shared rows cannot both hold.
    ransac_iters, seed:     RANSAC of the disparity model (deterministic).
    min_conductor_length_m: fitted conductors shorter than this are dropped.
    min_conductor_points:   ... and those with fewer points.
    merge_tol_m:            floor of the distance under which a fragment lies
                            on another's catenary (else 3 sigma_Z).
    fit_nsigma, fit_floor_m: catenary outliers: residual over fit_nsigma
                            robust sigmas (at least fit_floor_m).
    direction_prior_deg:    with ``up_cam`` and ``along_cam``: a disparity
                            model's vertical plane is drawn towards the
                            nearest given span direction with this sigma
                            (the towers fix a conductor's plan chord; wind
                            turns it by up to ~3 deg at a span's end, see
                            PipelineConfig.line_direction_allowance_deg).
                            On one frame's 10 m of line the plane's azimuth
                            is the model's weakest parameter: its error
                            tilts the heights along the line (riverhill
                            survey s72: -0.21..+0.13 m over one line).
                            0 disables.
    direction_gate_deg:     ... only when the free fit lies within this
                            angle of that direction (another span's line,
                            or a wrong pairing, keeps its own).
    """

    min_length_frac: float = 0.05
    link_gap_px: float = 12.0
    link_angle_deg: float = 20.0
    tangent_half_window: int = 6
    fit_half_window_px: int = 40
    border_px: float = 3.0
    min_crossing_angle_deg: float = 5.0
    min_depth_m: float = 2.0
    max_depth_m: float = 1000.0
    sigma_normal_px: float = 0.05
    unsupported_sigma_normal_px: float = 0.29
    max_sigma_normal_px: float = 0.5
    row_misalignment_px: float = 0.0
    match_tol_px: float = 0.5
    match_nsigma: float = 3.0
    max_model_scale_px: float = 3.0
    min_match_rows: int = 15
    min_inlier_frac: float = 0.3
    ordering_violation_frac: float = 0.1
    ransac_iters: int = 64
    seed: int = 0
    min_conductor_length_m: float = 1.0
    min_conductor_points: int = 15
    merge_tol_m: float = 0.25
    fit_nsigma: float = 3.5
    fit_floor_m: float = 0.03
    direction_prior_deg: float = 2.0
    direction_gate_deg: float = 10.0


# --------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CatenaryFit:
    """One conductor's catenary, in the rectified left camera frame.

    line_id:         int, conductor index within the frame.
    origin_cam:      (3,) float64, m: the plane point at ``s = 0, h = 0``.
    along_cam:       (3,) float64 unit: horizontal span direction (``s``).
    up_cam:          (3,) float64 unit: the plane's vertical (``h``).
    height_m, slope, curvature_per_m: ``c``, ``m``, ``k`` of the module
                     docstring (``1 / k`` is the catenary parameter ``a``).
    s_min_m, s_max_m: observed extent along ``s``, m.
    sag_m:           largest vertical distance between the chord joining the
                     ends of the observed extent and the curve, m.
    rms_m:           rms 3D distance of the inliers to the curve, m (with a
                     known up the points lie on the vertical plane of the
                     disparity model: only the in-plane misfit).
    n_points:        inlier points.
    vertical_known:  True when ``up_cam`` came from the caller (a true
                     vertical plane), False for the plane of best fit.
    """

    line_id: int
    origin_cam: np.ndarray
    along_cam: np.ndarray
    up_cam: np.ndarray
    height_m: float
    slope: float
    curvature_per_m: float
    s_min_m: float
    s_max_m: float
    sag_m: float
    rms_m: float
    n_points: int
    vertical_known: bool

    @property
    def catenary_a_m(self) -> float:
        """Catenary parameter ``a = H / w``, m (inf for a straight fit)."""
        return math.inf if self.curvature_per_m <= 0 else 1.0 / self.curvature_per_m

    @property
    def length_m(self) -> float:
        return self.s_max_m - self.s_min_m

    def height_at(self, s_m: np.ndarray) -> np.ndarray:
        """``h(s)``, m, for (N,) float64 ``s_m``."""
        return _cat_h(np.asarray(s_m, dtype=np.float64), self.height_m, self.slope,
                      self.curvature_per_m)

    def points_at(self, s_m: np.ndarray) -> np.ndarray:
        """(N, 3) float64 camera-frame points of the curve at (N,) ``s_m``."""
        s = np.asarray(s_m, dtype=np.float64)
        return (self.origin_cam + s[:, None] * self.along_cam
                + self.height_at(s)[:, None] * self.up_cam)

    def distance(self, points_cam: np.ndarray) -> np.ndarray:
        """(N,) float64 m, approximate distance of (N, 3) points to the curve."""
        p = check_shape(points_cam, ["N", 3], "points_cam")
        return _curve_distance(p, self.origin_cam, self.along_cam, self.up_cam,
                               (self.height_m, self.slope, self.curvature_per_m))


@dataclass(frozen=True, eq=False)
class LineReconstruction:
    """What :meth:`EpipolarLineReconstructor.reconstruct_lines` returns.

    points_cam:         (N, 3) float64, m, rectified left camera frame.
    line_id:            (N,) int64, index into ``lines``.
    sigma_z_m:          (N,) float64, m, 1-sigma depth uncertainty (of the
                        disparity model at the point).
    pixels_left:        (N, 2) float64, px, (x, y) of the point in the left
                        rectified image.
    disparity_px:       (N,) float64, px: the conductor's disparity model at
                        the point (its depth is ``f B / disparity_px``).
    crossing_angle_rad: (N,) float64, rad in [0, pi/2], tangent vs row.
    lines:              tuple of CatenaryFit, one per conductor.
    stats:              dict of counts (curves, crossings dropped for the
                        angle, ambiguous matches, fit outliers, ...).
    disparity_measured_px: (N,) float64, px: ``xL - xR`` of the row's two
                        crossings (noisy at shallow crossings: ``sigma_x =
                        sigma_n / sin theta``).
    """

    points_cam: np.ndarray
    line_id: np.ndarray
    sigma_z_m: np.ndarray
    pixels_left: np.ndarray
    disparity_px: np.ndarray
    crossing_angle_rad: np.ndarray
    lines: tuple[CatenaryFit, ...]
    stats: dict = field(default_factory=dict)
    disparity_measured_px: np.ndarray | None = None


# --------------------------------------------------------------------------
# the backend
# --------------------------------------------------------------------------


class EpipolarLineReconstructor:
    """Rectified-row matching of conductor centrelines (module docstring).

    Options are the fields of :class:`EpipolarParams`.
    """

    def __init__(self, **options):
        names = {f.name for f in fields(EpipolarParams)}
        unknown = sorted(set(options) - names)
        if unknown:
            raise PluginError(f"epipolar line reconstructor: unknown options {unknown}; "
                              f"valid: {sorted(names)}")
        self.params = EpipolarParams(**options)
        p = self.params
        if not (0 < p.min_depth_m < p.max_depth_m):
            raise PluginError("epipolar line reconstructor: need 0 < min_depth_m < max_depth_m")
        if not (0 <= p.min_crossing_angle_deg < 90):
            raise PluginError("epipolar line reconstructor: min_crossing_angle_deg in [0, 90)")
        if not (p.direction_prior_deg >= 0 and 0 < p.direction_gate_deg < 90):
            raise PluginError("epipolar line reconstructor: need direction_prior_deg >= 0 and "
                              "direction_gate_deg in (0, 90)")

    # the LineReconstructor protocol
    def reconstruct(self, centreline_left: np.ndarray, centreline_right: np.ndarray,
                    calibration, prob_left: np.ndarray | None = None,
                    prob_right: np.ndarray | None = None,
                    up_cam: np.ndarray | None = None, along_cam: np.ndarray | None = None) -> np.ndarray:
        """Conductor points only: ``reconstruct_lines(...).points_cam``.

        :returns: (N, 3) float64, m, rectified left camera frame.
        """
        return self.reconstruct_lines(centreline_left, centreline_right, calibration,
                                      prob_left, prob_right, up_cam, along_cam).points_cam

    def reconstruct_lines(self, centreline_left: np.ndarray, centreline_right: np.ndarray,
                          calibration, prob_left: np.ndarray | None = None,
                          prob_right: np.ndarray | None = None,
                          up_cam: np.ndarray | None = None,
                          along_cam: np.ndarray | None = None) -> LineReconstruction:
        """Match, triangulate, separate and fit the conductors of one pair.

        :param centreline_left: (H, W) bool, left rectified centrelines.
        :param centreline_right: (H, W) bool, right rectified centrelines.
        :param calibration: StereoCalibration (focal_px, cx_px, cy_px,
            baseline_m) of the rectified pair.
        :param prob_left: (H, W) float32 in [0, 1] or None, left conductor
            probability (the cross-profile for the sub-pixel centre).
        :param prob_right: (H, W) float32 in [0, 1] or None, right.
        :param up_cam: (3,) float64 or None, world up as a unit vector in the
            rectified left camera frame (from rig + pose); None fits each
            conductor in its plane of best fit.
        :param along_cam: (K, 3) float64 or None, the plan directions of the
            design conductors in view (the span chords), same frame; with
            ``up_cam`` each disparity model's plane is drawn towards the
            nearest (``EpipolarParams.direction_prior_deg``).
        :returns: LineReconstruction (points never NaN; unmatched rows are
            left out).
        """
        p = self.params
        left = _mask(centreline_left, "centreline_left")
        right = _mask(centreline_right, "centreline_right")
        if left.shape != right.shape:
            raise ShapeError(f"centreline_right: shape {right.shape} differs from "
                             f"centreline_left {left.shape}")
        pl = _prob(prob_left, left, "prob_left")
        pr = _prob(prob_right, right, "prob_right")
        f, cx, cy, b = (float(calibration.focal_px), float(calibration.cx_px),
                        float(calibration.cy_px), float(calibration.baseline_m))
        if not (f > 0 and b > 0 and math.isfinite(cx) and math.isfinite(cy)):
            raise PluginError(f"epipolar line reconstructor: bad calibration f={f} B={b}")
        up = None
        if up_cam is not None:
            up = check_shape(up_cam, [3], "up_cam")
            nrm = float(np.linalg.norm(up))
            if not (nrm > 0 and math.isfinite(nrm)):
                raise PluginError("epipolar line reconstructor: up_cam must be a finite non-zero vector")
            up = up / nrm
        prior = None
        if along_cam is not None and up is not None and p.direction_prior_deg > 0:
            prior = _direction_prior(check_shape(along_cam, ["K", 3], "along_cam"), up, p)

        min_len = p.min_length_frac * left.shape[1]
        curves_l = _curves(left, pl, min_len, p)
        curves_r = _curves(right, pr, min_len, p)
        xl = _crossings(curves_l, p, left.shape)
        xr = _crossings(curves_r, p, left.shape)
        stats = {"curves_left": len(curves_l), "curves_right": len(curves_r),
                 "crossings_left": len(xl["row"]), "crossings_right": len(xr["row"])}
        matches, mstats = _match(xl, xr, f * b, p, (f, cx, cy, up, prior))
        stats.update(mstats)
        return _triangulate_and_fit(matches, xl, f, cx, cy, b, up, p, stats, prior)


# --------------------------------------------------------------------------
# inputs
# --------------------------------------------------------------------------


def _mask(m, name) -> np.ndarray:
    a = np.asarray(m)
    if a.ndim != 2:
        raise ShapeError(f"{name}: expected shape (H, W), got {a.shape}")
    return a if a.dtype == bool else a.astype(bool)      # read only: no copy needed


def _prob(prob, mask, name) -> np.ndarray:
    if prob is None:
        # A blurred centreline: the parabola then centres on the pixel chain.
        return cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.0)
    a = np.asarray(prob, dtype=np.float32)
    if a.shape != mask.shape:
        raise ShapeError(f"{name}: shape {a.shape} differs from the centreline {mask.shape}")
    if not math.isfinite(float(a.sum())):          # cheap check; repair only when needed
        a = np.nan_to_num(a, nan=0.0, posinf=1.0, neginf=0.0)
    return a


# --------------------------------------------------------------------------
# 1-2. curves and their sub-pixel centres
# --------------------------------------------------------------------------

# 8-ring in circular order (dy, dx): N, NE, E, SE, S, SW, W, NW
_RING = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


def _unstair(pad: np.ndarray, ys: np.ndarray, xs: np.ndarray):
    """Drop the staircase corners a thinning leaves (a pixel whose two
    adjacent 4-neighbours are set while the opposite side is empty): the
    curve stays 8-connected and an interior pixel then has 2 neighbours.
    Works on the set pixels only (a centreline mask is sparse): ``pad`` is
    the mask padded by 1 (updated in place), ``ys, xs`` its set pixels;
    returns the remaining ones."""
    # (4-neighbour a, 4-neighbour b, the three opposite pixels that must be empty), (dy, dx)
    cases = (((0, -1), (1, 0), ((-1, 0), (0, 1), (-1, 1))),
             ((0, 1), (1, 0), ((-1, 0), (0, -1), (-1, -1))),
             ((0, -1), (-1, 0), ((1, 0), (0, 1), (1, 1))),
             ((0, 1), (-1, 0), ((1, 0), (0, -1), (1, -1))))
    for na, nb, empty in cases:
        hit = pad[ys, xs] & pad[ys + na[0], xs + na[1]] & pad[ys + nb[0], xs + nb[1]]
        for e in empty:
            hit &= ~pad[ys + e[0], xs + e[1]]
        pad[ys[hit], xs[hit]] = False
    keep = pad[ys, xs]
    return ys[keep], xs[keep]


def _junctions(pad: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """(N,) bool: which set pixels of an unstaired skeleton have 3+ neighbours."""
    count = np.zeros(len(ys), np.int32)
    for dy, dx in _RING:
        count += pad[ys + dy, xs + dx]
    return count >= 3


@dataclass
class _Curve:
    pts: np.ndarray      # (n, 2) float64 integer pixel (x, y), ordered along the curve
    sub: np.ndarray      # (n, 2) float64 sub-pixel centres
    supported: np.ndarray | None = None   # (n,) bool: the profile has weight at the centre


def _order(pts: np.ndarray) -> np.ndarray:
    c = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    t = c @ vecs[:, -1]
    return pts[np.argsort(t, kind="stable")]


def _set_pixels(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(ys, xs) int64 of a bool mask's set pixels in row-major order (as
    np.nonzero; cv2.findNonZero is several times faster on sparse masks)."""
    pts = cv2.findNonZero(np.ascontiguousarray(mask).view(np.uint8))
    if pts is None:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pts = pts.reshape(-1, 2).astype(np.int64)
    return pts[:, 1], pts[:, 0]


def _curves(mask: np.ndarray, prob: np.ndarray, min_len: float, p: EpipolarParams) -> list[_Curve]:
    ys, xs = _set_pixels(mask)
    if ys.size == 0:
        return []
    # work in the set pixels' bounding box (a centreline mask is sparse):
    # pixel (y, x) of the mask is (y - y0 + 1, x - x0 + 1) of ``pad``
    y0, x0 = int(ys.min()), int(xs.min())
    pad = np.zeros((int(ys.max()) - y0 + 3, int(xs.max()) - x0 + 3), bool)
    ys, xs = ys - y0 + 1, xs - x0 + 1
    pad[ys, xs] = True
    ys, xs = _unstair(pad, ys, xs)
    # cut junctions with their ring, so no branch stays attached diagonally
    junc = _junctions(pad, ys, xs)
    if junc.any():
        jimg = np.zeros_like(pad)
        jimg[ys[junc], xs[junc]] = True
        near = np.zeros(len(ys), bool)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                near |= jimg[ys + dy, xs + dx]
        ys, xs = ys[~near], xs[~near]
    cut = np.zeros(pad.shape, np.uint8)
    cut[ys, xs] = 1
    n, labels = cv2.connectedComponents(cut, connectivity=8)
    if n <= 1:
        return []
    lab = labels[ys, xs]
    # pieces numbered by their first pixel in row-major order (independent
    # of OpenCV's labelling order and of the crop)
    first = np.unique(lab, return_index=True)[1]
    rank = np.empty(n, np.int64)
    rank[lab[np.sort(first)]] = np.arange(1, n)
    lab = rank[lab]
    ys, xs = ys + (y0 - 1), xs + (x0 - 1)
    order = np.argsort(lab, kind="stable")
    bounds = np.searchsorted(lab[order], np.arange(1, n + 1))
    pieces = []
    for i in range(n - 1):
        idx = order[bounds[i]:bounds[i + 1]]
        # stubs between junctions have no direction to link by
        if len(idx) >= 2 * p.tangent_half_window + 3:
            pieces.append(_order(np.column_stack([xs[idx], ys[idx]]).astype(np.float64)))
    pieces = _link(pieces, p)
    out = []
    for pts in pieces:
        if len(pts) < min_len:
            continue
        sub, sup = _subpixel(pts, prob, p.tangent_half_window)
        out.append(_Curve(pts, sub, sup))
    return out


def _link(pieces: list[np.ndarray], p: EpipolarParams) -> list[np.ndarray]:
    """Join pieces whose ends continue each other (union-find, best first)."""
    if len(pieces) < 2:
        return pieces
    k = 8
    ends = []                                   # (piece, position, outward direction)
    for i, pts in enumerate(pieces):
        j = min(k, len(pts) - 1)
        for pos, inner in ((pts[0], pts[j]), (pts[-1], pts[-1 - j])):
            d = pos - inner
            nd = np.linalg.norm(d)
            ends.append((i, pos, d / nd if nd > 0 else d))
    cos_max = math.cos(math.radians(p.link_angle_deg))
    cands = []
    for a in range(len(ends)):
        ia, pa, da = ends[a]
        for bb in range(a + 1, len(ends)):
            ib, pb, db = ends[bb]
            if ia == ib:
                continue
            gap = pb - pa
            dist = float(np.linalg.norm(gap))
            if dist > p.link_gap_px:
                continue
            if float(da @ -db) < cos_max:
                continue
            if dist > 2.5 and (float(da @ gap) < cos_max * dist or float(db @ -gap) < cos_max * dist):
                continue
            cands.append((dist - 2.0 * float(da @ -db), a, bb))
    parent = list(range(len(pieces)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    used = set()
    for _, a, bb in sorted(cands):
        if a in used or bb in used:
            continue
        ra, rb = root(ends[a][0]), root(ends[bb][0])
        if ra == rb:
            continue
        parent[rb] = ra
        used.update((a, bb))
    groups: dict[int, list[np.ndarray]] = {}
    for i, pts in enumerate(pieces):
        groups.setdefault(root(i), []).append(pts)
    return [_order(np.concatenate(g)) if len(g) > 1 else g[0] for g in groups.values()]


def _tangents(pts: np.ndarray, k: int) -> np.ndarray:
    n = len(pts)
    i = np.arange(n)
    t = pts[np.minimum(i + k, n - 1)] - pts[np.maximum(i - k, 0)]
    nt = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.where(nt > 0, nt, 1.0)


_REMAP_ROWS = 32000       # cv2.remap maps must stay under 32767 rows


def _sample(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at (x, y), 0 outside, any number of them."""
    mx = x.astype(np.float32).reshape(-1, 1)
    my = y.astype(np.float32).reshape(-1, 1)
    out = [cv2.remap(img, mx[i:i + _REMAP_ROWS], my[i:i + _REMAP_ROWS], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0).ravel()
           for i in range(0, max(len(mx), 1), _REMAP_ROWS)]
    return np.concatenate(out).reshape(x.shape).astype(np.float64)


def _across(prob: np.ndarray, pts: np.ndarray, nrm: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """(n, len(offs)) samples of ``prob`` at ``pts + offs * nrm`` (across each point's line)."""
    return _sample(prob, (pts[:, 0:1] + offs * nrm[:, 0:1]).ravel(),
                   (pts[:, 1:2] + offs * nrm[:, 1:2]).ravel()).reshape(len(pts), len(offs))


def _vertex(a, c, e):
    """Offset of the parabola's peak through three samples at -1, 0, 1."""
    den = a - 2 * c + e
    okp = (den < -1e-9) & (c > 0)
    d = np.where(okp, 0.5 * (a - e) / np.where(okp, den, -1.0), 0.0)
    return d, okp


def _subpixel(pts: np.ndarray, prob: np.ndarray, k: int, half_px: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Centres from the profile across the line, and (n,) bool: whether the
    profile had any weight there (else the centre stays on the pixel chain).

    Where the five samples across the chain have a peak, the parabola
    through it, refined twice by the parabola through samples 0.5 px
    apart about the estimate: the peak of the profile, which background
    texture a few pixels off the line does not move. Measured with
    benchmarks/line_errors.py on the rendered survey flights farmland s1 /
    s13 / s14, village s7, riverhill s12: the mean per-line disparity
    error of the lower pair's conductors fell from 0.034-0.065 px to
    0.026-0.052 px, the line height error 0.058-0.111 m -> 0.045-0.089 m,
    against the centroid over +-3 px used before. Where there is no peak (a flat-topped profile: a
    resampled mask, a thick line's probability band) twice the centroid
    of the profile over ``+-half_px`` around the estimate, above the
    profile's lowest sample, which is unbiased for any symmetric shape."""
    t = _tangents(pts, k)
    nrm = np.column_stack([-t[:, 1], t[:, 0]])
    offs = np.arange(-2, 3, dtype=np.float64)
    v = _across(prob, pts, nrm, offs)
    m = 1 + np.argmax(v[:, 1:4], axis=1)                 # peak among -1..1
    r = np.arange(len(pts))
    d, peaked = _vertex(v[r, m - 1], v[r, m], v[r, m + 1])
    delta = np.clip(np.where(peaked, offs[m] + d, 0.0), -1.5, 1.5)
    support = peaked.copy()
    flat = ~peaked
    if flat.any():
        o = np.arange(-half_px, half_px + 1e-9, 0.5)
        pf, nf, df = pts[flat], nrm[flat], delta[flat]
        for _ in range(2):
            vs = _across(prob, pf + df[:, None] * nf, nf, o)
            wgt = np.maximum(vs - vs.min(axis=1, keepdims=True), 0.0)
            sw = wgt.sum(axis=1)
            step = np.where(sw > 1e-9, (wgt * o).sum(axis=1) / np.where(sw > 1e-9, sw, 1.0), 0.0)
            df = np.clip(df + np.clip(step, -0.75, 0.75), -2.0, 2.0)
        delta[flat] = df
        support[flat] = sw > 1e-9
    if peaked.any():
        o = np.array([-0.5, 0.0, 0.5])
        pp, npk, dp = pts[peaked], nrm[peaked], delta[peaked]
        for _ in range(2):
            vs = _across(prob, pp + dp[:, None] * npk, npk, o)
            step, ok = _vertex(vs[:, 0], vs[:, 1], vs[:, 2])
            dp = np.clip(dp + np.where(ok, 0.5 * np.clip(step, -1.0, 1.0), 0.0), -2.0, 2.0)
        delta[peaked] = dp
    return pts + delta[:, None] * nrm, support


# --------------------------------------------------------------------------
# 3. row crossings
# --------------------------------------------------------------------------


def _crossings(curves: list[_Curve], p: EpipolarParams, shape) -> dict[str, np.ndarray]:
    """Every (curve, row) crossing: sub-pixel column, angle to the row, sigma.

    The column comes from a quadratic fitted to the sub-pixel centres over
    ``fit_half_window_px`` along the curve (in the curve's principal frame),
    intersected with the row: at a shallow crossing a centre error ``s_n``
    becomes ``s_n / sin(theta)`` along the row, so the centres of a long
    stretch are averaged rather than the few pixels of the row's run."""
    cols = {k: [] for k in ("curve", "row", "x", "theta", "sigma_x", "t")}
    hw = max(int(p.fit_half_window_px), p.tangent_half_window)
    for ci, cv in enumerate(curves):
        rows = cv.pts[:, 1].astype(np.int64)
        n = len(rows)
        brk = np.flatnonzero(np.diff(rows) != 0) + 1
        starts = np.concatenate([[0], brk])
        stops = np.concatenate([brk, [n]])
        mid = (starts + stops - 1) // 2
        # the curve's principal frame: the curve is a graph q(t) over T
        cen = cv.sub.mean(axis=0)
        c0 = cv.sub - cen
        _, vecs = np.linalg.eigh(c0.T @ c0)
        T = vecs[:, -1]
        N = np.array([-T[1], T[0]])
        tt, nn = c0 @ T, c0 @ N
        # window of indices around each crossing (sub-pixel centres are ~1 px apart)
        off = np.arange(-hw, hw + 1)
        idx = mid[:, None] + off[None, :]
        valid = (idx >= 0) & (idx < n)
        idc = np.clip(idx, 0, n - 1)
        t0 = tt[mid]
        ts = np.where(valid, tt[idc] - t0[:, None], 0.0)
        ns = np.where(valid, nn[idc], 0.0)
        wv = valid.astype(np.float64)
        cnt = wv.sum(1)
        sc = np.maximum(np.abs(ts).max(1), 1.0)[:, None]
        u = ts / sc
        uw = u * wv
        u2 = u * uw
        mom = [wv.sum(1), uw.sum(1), u2.sum(1), (u * u2).sum(1), (u2 * u2).sum(1)]
        G = np.empty((len(mid), 3, 3))
        for i in range(3):
            for j in range(3):
                G[:, i, j] = mom[i + j]
        G += np.eye(3)[None] * 1e-9
        rhs = np.stack([(ns * wv).sum(1), (ns * uw).sum(1), (ns * u2).sum(1)], axis=1)
        coef = np.linalg.solve(G, rhs[..., None])[..., 0]            # n = c0 + c1 u + c2 u^2
        res = np.where(valid, ns - (coef[:, 0:1] + coef[:, 1:2] * u + coef[:, 2:3] * u * u), 0.0)
        rms2 = (res ** 2).sum(1) / np.maximum(cnt - 3, 1.0)
        # Newton on the row: y(t) = cen_y + (t0 + tau) T_y + q(tau) N_y = row
        y = rows[mid].astype(np.float64)
        tau = np.zeros(len(mid))
        s1 = sc[:, 0]
        for _ in range(4):
            uu = tau / s1
            q = coef[:, 0] + coef[:, 1] * uu + coef[:, 2] * uu * uu
            dq = (coef[:, 1] + 2 * coef[:, 2] * uu) / s1
            fy = cen[1] + (t0 + tau) * T[1] + q * N[1] - y
            dfy = T[1] + dq * N[1]
            step = fy / np.where(np.abs(dfy) > 1e-9, dfy, 1e-9)
            tau = np.clip(tau - step, -hw, hw)
        uu = tau / s1
        q = coef[:, 0] + coef[:, 1] * uu + coef[:, 2] * uu * uu
        dq = (coef[:, 1] + 2 * coef[:, 2] * uu) / s1
        x = cen[0] + (t0 + tau) * T[0] + q * N[0]
        yy = cen[1] + (t0 + tau) * T[1] + q * N[1]
        tan = T[None, :] + dq[:, None] * N[None, :]
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        theta = np.arctan2(np.abs(tan[:, 1]), np.abs(tan[:, 0]))
        good = ((cnt >= 2 * p.tangent_half_window + 1) & (np.abs(yy - y) < 1e-3)
                & (np.abs(tau) < 0.5 * hw + 2))
        good &= ((x >= p.border_px) & (x <= shape[1] - 1 - p.border_px)
                 & (y >= p.border_px) & (y <= shape[0] - 1 - p.border_px))
        # the centre of a quadratic over cnt points: ~ 1.5 sigma / sqrt(cnt);
        # the floor by the share of centres the cross-profile located
        sup = cv.supported if cv.supported is not None else np.ones(n, bool)
        frac = np.where(valid, sup[idc], False).sum(1) / np.maximum(cnt, 1.0)
        floor2 = frac * p.sigma_normal_px ** 2 + (1.0 - frac) * p.unsupported_sigma_normal_px ** 2
        sigma_n = np.sqrt(floor2 + 2.25 * rms2 / cnt)
        good &= np.sqrt(rms2) <= p.max_sigma_normal_px
        sigma_x = sigma_n / np.maximum(np.sin(theta), 1e-6)
        cols["curve"].append(np.full(int(good.sum()), ci))
        cols["row"].append(rows[mid][good])
        cols["x"].append(x[good])
        cols["theta"].append(theta[good])
        cols["sigma_x"].append(sigma_x[good])
        # along-curve coordinate of the crossing: its index (monotone along the curve)
        cols["t"].append(mid[good].astype(np.float64))
    dtypes = {"curve": np.int64, "row": np.int64}
    return {c: (np.concatenate(v).astype(dtypes.get(c, np.float64)) if v
                else np.zeros(0, dtypes.get(c, np.float64))) for c, v in cols.items()}


# --------------------------------------------------------------------------
# 4. matching
# --------------------------------------------------------------------------


@dataclass
class _Cand:
    li: int
    rj: int
    il: np.ndarray        # left crossing ids of the inlier matches
    ir: np.ndarray        # right crossing ids
    d: np.ndarray         # measured disparity, px
    d_model: np.ndarray   # model disparity, px
    sigma_d: np.ndarray   # px, one measured disparity
    sigma_m: np.ndarray   # px, the model disparity

    @property
    def weight(self) -> int:
        return len(self.il)


def _pairs_same_row(rows_l: np.ndarray, idx_l: np.ndarray, rows_r: np.ndarray, idx_r: np.ndarray):
    """All (left id, right id) with equal rows."""
    o = np.argsort(rows_r, kind="stable")
    rs, ids = rows_r[o], idx_r[o]
    lo = np.searchsorted(rs, rows_l, "left")
    hi = np.searchsorted(rs, rows_l, "right")
    cnt = hi - lo
    li = np.repeat(idx_l, cnt)
    start = np.repeat(lo, cnt)
    within = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return li, ids[start + within]


def _model_basis(x, y, geom):
    """(N, 3) design of the disparity model at left pixels (x, y).

    Without ``up``: ``d = a x + b y + c`` (a conductor in any plane). With it
    the conductor's plane is vertical, ``n . X = rho`` with ``n`` normal to
    up, so ``d = f B (n . r) / rho`` with the ray ``r = ((x - cx) / f,
    (y - cy) / f, 1)``: linear in two weights on ``e1 . r`` and ``e2 . r``
    (``e1, e2`` spanning the horizontal). The third column is zero then, and
    the model has the two degrees of freedom the geometry allows, which also
    removes the affine model's freedom along a straight line's image."""
    f, cx, cy, up = geom[:4]
    if up is None:
        return np.column_stack([(x - cx) / f, (y - cy) / f, np.ones(len(x))])
    r = np.column_stack([(x - cx) / f, (y - cy) / f, np.ones(len(x))])
    e1, e2 = _horizontal_basis(up)
    return np.column_stack([r @ e1, r @ e2, np.zeros(len(x))])


def _horizontal_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane normal to ``up`` (the model's weights)."""
    e1 = np.array([0.0, 0.0, 1.0]) - up[2] * up
    if np.linalg.norm(e1) < 1e-6:                     # looking straight down
        e1 = np.array([1.0, 0.0, 0.0]) - up[0] * up
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def _direction_prior(along_cam: np.ndarray, up: np.ndarray, p: EpipolarParams):
    """(T, sigma_rad, sin_gate) for :func:`_solve`: row k of T (K, 3) holds
    the horizontal span direction t_k in the model's weights (``e1 . t``,
    ``e2 . t``, 0). The model's plane normal is ``w1 e1 + w2 e2``, so the
    plane contains t_k exactly when ``T_k . w = 0``, and ``T_k . w / |w|``
    is the sine of its turn away from t_k. None when no direction is
    usable (vertical, or not finite)."""
    e1, e2 = _horizontal_basis(up)
    t = np.asarray(along_cam, dtype=np.float64)
    t = t - np.outer(t @ up, up)
    nrm = np.linalg.norm(t, axis=1)
    ok = np.isfinite(nrm) & (nrm > 1e-6)
    if not ok.any():
        return None
    t = t[ok] / nrm[ok, None]
    T = np.column_stack([t @ e1, t @ e2, np.zeros(len(t))])
    return T, math.radians(p.direction_prior_deg), math.sin(math.radians(p.direction_gate_deg))


def _solve(Aw: np.ndarray, dw: np.ndarray, prior):
    """Weighted least squares of the disparity model (rows already scaled by
    1 / sigma), then, with a ``prior`` whose nearest direction is within its
    gate, again with that direction as one more observation: the plane's
    turn away from it is 0 +- sigma. Returns the model's weights."""
    coef, *_ = np.linalg.lstsq(Aw, dw, rcond=1e-10)
    if prior is None:
        return coef
    T, sigma, sin_gate = prior
    n = math.hypot(coef[0], coef[1])
    if not n > 0:
        return coef
    dev = np.abs(T @ coef) / n
    k = int(np.argmin(dev))
    if dev[k] > sin_gate:
        return coef
    row = T[k] / (n * sigma)
    coef, *_ = np.linalg.lstsq(np.vstack([Aw, row]), np.append(dw, 0.0), rcond=1e-10)
    return coef


def _fit_pair(xl, xr, il, ir, fb, p: EpipolarParams, rng, geom, max_models: int = 8) -> list[_Cand]:
    """Disparity models of one (left curve, right curve) pairing.

    Sequential: a model is fitted with the tight gate, its matches removed,
    and the rest tried again. Models that interleave along the curve are one
    conductor whose centres wander more than their sigma (a real detector's,
    a resampled mask's): the same two curves cannot match at two depths on
    alternate rows. They are refitted as one over their stretch with the
    gate widened to the residuals' robust scale. Models on separate
    stretches stay apart: a curve that is two conductors at different
    depths in one view (collinear there, apart in the other) yields one
    model each."""
    d = xl["x"][il] - xr["x"][ir]
    prior = geom[4] if len(geom) > 4 else None
    dmin, dmax = fb / p.max_depth_m, fb / p.min_depth_m
    keep = (d >= dmin) & (d <= dmax)
    il, ir, d = il[keep], ir[keep], d[keep]
    theta = 0.5 * (xl["theta"][il] + xr["theta"][ir])
    sd = np.sqrt(xl["sigma_x"][il] ** 2 + xr["sigma_x"][ir] ** 2
                 + (p.row_misalignment_px / np.maximum(np.tan(theta), 1e-6)) ** 2)
    tol = np.maximum(p.match_tol_px, p.match_nsigma * sd)
    A = _model_basis(xl["x"][il], xl["row"][il].astype(np.float64), geom)
    t = xl["t"][il]
    avail = np.ones(len(d), bool)
    models = []
    for _ in range(max_models):
        idx = np.flatnonzero(avail)
        if len(np.unique(xl["row"][il[idx]])) < p.min_match_rows:
            break
        found = _one_model(d, t, tol, sd, A, idx, p, rng, theta, widen=False, prior=prior)
        if found is None or len(found[0]) < p.min_match_rows:
            break
        models.append(found[0])
        avail &= ~np.isin(il, il[found[0]]) & ~np.isin(ir, ir[found[0]])
    # group the models that interleave along the curve (largest first); one
    # interleaving with several separate groups is leftovers of both: dropped
    groups: list[list[int]] = []
    for a in sorted(range(len(models)), key=lambda i: -len(models[i])):
        ta = t[models[a]]
        la, ha = np.percentile(ta, 2), np.percentile(ta, 98)
        hits = []
        for gi, g in enumerate(groups):
            tg = t[np.concatenate([models[i] for i in g])]
            lo, hi = np.percentile(tg, 2), np.percentile(tg, 98)
            if np.mean((ta > lo) & (ta < hi)) > 0.2 or np.mean((tg > la) & (tg < ha)) > 0.2:
                hits.append(gi)
        if not hits:
            groups.append([a])
        elif len(hits) == 1:
            groups[hits[0]].append(a)
    out = []
    for g in groups:
        members = np.concatenate([models[i] for i in g])
        lo, hi = t[members].min(), t[members].max()
        span = np.flatnonzero((t >= lo) & (t <= hi))
        n_rows = len(np.unique(xl["row"][il[span]]))
        found = _one_model(d, t, tol, sd, A, span, p, rng, theta, widen=True,
                           start=np.isin(span, members), prior=prior)
        if found is None:
            continue
        sel, model, res, sig_m = found
        # one match per crossing: the smallest residual wins
        o = np.argsort(res, kind="stable")
        sel, model, sig_m = sel[o], model[o], sig_m[o]
        _, first = np.unique(il[sel], return_index=True)
        sel, model, sig_m = sel[first], model[first], sig_m[first]
        _, first = np.unique(ir[sel], return_index=True)
        sel, model, sig_m = sel[first], model[first], sig_m[first]
        o = np.argsort(sel)
        sel, model, sig_m = sel[o], model[o], sig_m[o]
        if len(sel) < p.min_match_rows or len(sel) < p.min_inlier_frac * n_rows:
            continue
        out.append(_Cand(int(xl["curve"][il[0]]), int(xr["curve"][ir[0]]), il[sel], ir[sel],
                         d[sel], model, sd[sel], sig_m))
    return out


def _one_model(d, t, tol, sd, A, idx, p: EpipolarParams, rng, theta, widen: bool,
               start: np.ndarray | None = None, prior=None):
    """The planar model (:func:`_model_basis`) by reweighted least squares
    over ``idx``, started from ``start`` (bool over idx) or else from a
    2-point RANSAC on d(t) (smooth along the curve).

    ``widen``: the inlier gate widens to 3 robust sigmas of the residuals
    (at most ``max_model_scale_px``): centres that wander smoothly across
    the line by a fraction of a pixel, an error the local fit cannot see and
    the crossing angle multiplies, but that the model over the whole curve
    averages. ``prior``: the span directions (:func:`_solve`). Returns
    (selected indices, model disparities, |residuals|, model sigmas) or None."""
    m = len(idx)
    dd, tt, tl = d[idx], t[idx], tol[idx]
    if start is None:
        s1 = rng.integers(0, m, p.ransac_iters)
        s2 = rng.integers(0, m, p.ransac_iters)
        dt = tt[s2] - tt[s1]
        slope = np.where(dt != 0, (dd[s2] - dd[s1]) / np.where(dt != 0, dt, 1.0), 0.0)
        pred = dd[s1][:, None] + slope[:, None] * (tt[None, :] - tt[s1][:, None])
        score = (np.abs(dd[None, :] - pred) < tl[None, :]).sum(axis=1)
        best = int(np.argmax(score))
        inl = np.abs(dd - pred[best]) < tl
    else:
        inl = start.copy()
    Ai, sdi = A[idx], sd[idx]
    r = np.zeros(m)
    for _ in range(8):
        if inl.sum() < 3:
            return None
        w = 1.0 / sdi[inl]
        coef = _solve(Ai[inl] * w[:, None], dd[inl] * w, prior)
        model = Ai @ coef
        r = dd - model
        gate = tl
        if widen:
            scale = min(1.4826 * float(np.median(np.abs(r[inl]))), p.max_model_scale_px / 3.0)
            gate = np.maximum(tl, 3.0 * scale)
        new = np.abs(r) < gate
        if np.array_equal(new, inl):
            break
        inl = new
    if inl.sum() < 3:
        return None
    sel = np.flatnonzero(inl)
    # the model's own uncertainty: least-squares covariance, scaled by the
    # residuals (chi^2 / dof, at least 1) and by the rows one crossing's
    # fit window spans (neighbouring crossings share their centres); a
    # residual row misalignment is a bias the fit cannot average
    w = 1.0 / sdi[inl]
    Aw = Ai[inl] * w[:, None]
    chi2 = float(((r[inl] * w) ** 2).sum()) / max(int(inl.sum()) - 3, 1)
    # (from the data alone, also with a direction prior: the pipeline
    # judges a line's quality by it, max_line_sigma_m, and a prior would
    # vouch for a wrong pairing's depth)
    n_corr = max(1.0, 2.0 * p.fit_half_window_px * float(np.median(np.sin(theta[idx][inl]))))
    cov = np.linalg.pinv(Aw.T @ Aw, rcond=1e-10) * max(chi2, 1.0) * n_corr
    var = np.maximum(np.einsum("ni,ij,nj->n", Ai[sel], cov, Ai[sel]), 0.0)
    var += (p.row_misalignment_px / np.maximum(np.tan(theta[idx][sel]), 1e-6)) ** 2
    return idx[sel], model[sel], np.abs(r)[sel], np.sqrt(var)


def _order_conflict(a: _Cand, b: _Cand, xl, xr, frac: float) -> tuple[bool, np.ndarray, np.ndarray]:
    """Do a and b swap left-right order on their shared rows? Also the
    swapped matches (index into a's and b's arrays)."""
    ra, rb = xl["row"][a.il], xl["row"][b.il]
    common, ia, ib = np.intersect1d(ra, rb, assume_unique=False, return_indices=True)
    if len(common) == 0:
        return False, np.zeros(0, np.int64), np.zeros(0, np.int64)
    sl = np.sign(xl["x"][a.il[ia]] - xl["x"][b.il[ib]])
    sr = np.sign(xr["x"][a.ir[ia]] - xr["x"][b.ir[ib]])
    bad = sl != sr
    return bool(bad.mean() > frac), ia[bad], ib[bad]


def _best_set(weights: list[int], conflict: np.ndarray, max_nodes: int = 50000) -> list[int]:
    """Maximum-weight conflict-free subset (branch and bound, greedy fallback)."""
    n = len(weights)
    order = sorted(range(n), key=lambda i: -weights[i])
    w = np.array([weights[i] for i in order], dtype=np.int64)
    conf = conflict[np.ix_(order, order)]
    suffix = np.concatenate([np.cumsum(w[::-1])[::-1], [0]])
    best = [0, []]
    nodes = [0]

    def rec(i, chosen, blocked, total):
        nodes[0] += 1
        if total > best[0]:
            best[0], best[1] = total, list(chosen)
        if i == n or total + suffix[i] <= best[0] or nodes[0] > max_nodes:
            return
        if not blocked[i]:
            chosen.append(i)
            rec(i + 1, chosen, blocked | conf[i], total + int(w[i]))
            chosen.pop()
        rec(i + 1, chosen, blocked, total)

    rec(0, [], np.zeros(n, bool), 0)
    return sorted(order[i] for i in best[1])


def _match(xl, xr, fb, p: EpipolarParams, geom):
    stats = {"dropped_angle": 0, "candidates": 0, "pairings": 0, "ambiguous": 0,
             "order_swaps": 0, "ambiguous_alternative": 0}
    min_th = math.radians(p.min_crossing_angle_deg)
    okl = np.flatnonzero(xl["theta"] >= min_th)
    okr = np.flatnonzero(xr["theta"] >= min_th)
    stats["dropped_angle"] = int(len(xl["row"]) - len(okl))
    rng = np.random.default_rng(p.seed)
    cands: list[_Cand] = []
    for li in np.unique(xl["curve"][okl]):
        sl = okl[xl["curve"][okl] == li]
        for rj in np.unique(xr["curve"][okr]):
            sr = okr[xr["curve"][okr] == rj]
            a, b = _pairs_same_row(xl["row"][sl], sl, xr["row"][sr], sr)
            if len(a) < p.min_match_rows:
                continue
            cands.extend(_fit_pair(xl, xr, a, b, fb, p, rng, geom))
    stats["candidates"] = len(cands)
    if not cands:
        return [], stats
    n = len(cands)
    conflict = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(i + 1, n):
            a, b = cands[i], cands[j]
            clash = (np.intersect1d(a.il, b.il).size > 0 or np.intersect1d(a.ir, b.ir).size > 0)
            if not clash:
                clash = _order_conflict(a, b, xl, xr, p.ordering_violation_frac)[0]
            conflict[i, j] = conflict[j, i] = clash
    chosen_idx = _best_set([c.weight for c in cands], conflict)
    chosen = [cands[i] for i in chosen_idx]
    stats["pairings"] = len(chosen)
    keep = [np.ones(c.weight, bool) for c in chosen]
    # Uniqueness at curve level: a rejected candidate that only one chosen
    # candidate excludes is an equally consistent alternative for the rows
    # both explain (a line seen in one view beside its neighbour, a ghost):
    # those rows have no unique depth. One excluded also by others (the
    # shifted pairings of an array) was ruled out by the assignment.
    n_alt = 0
    for j in set(range(n)) - set(chosen_idx):
        by = [k for k, i in enumerate(chosen_idx) if conflict[i, j]]
        if len(by) == 1:
            k = by[0]
            shared = np.isin(xl["row"][chosen[k].il], xl["row"][cands[j].il])
            n_alt += int((shared & keep[k]).sum())
            keep[k] &= ~shared
    stats["ambiguous_alternative"] = n_alt
    # rows where two chosen pairings swap order are ambiguous
    for i in range(len(chosen)):
        for j in range(i + 1, len(chosen)):
            _, ia, ib = _order_conflict(chosen[i], chosen[j], xl, xr, 1.0)
            keep[i][ia] = False
            keep[j][ib] = False
    stats["order_swaps"] = int(sum((~k).sum() for k in keep))
    # left-right check: no other crossing where the model says the match is
    for c, k in zip(chosen, keep):
        rows = xl["row"][c.il]
        tol = np.maximum(p.match_tol_px, p.match_nsigma * c.sigma_d)
        pred_r = xl["x"][c.il] - c.d_model
        pred_l = xr["x"][c.ir] + c.d_model
        amb = _other_near(xr, rows, pred_r, c.ir, tol) | _other_near(xl, rows, pred_l, c.il, tol)
        stats["ambiguous"] += int((amb & k).sum())
        k &= ~amb
    out = []
    for c, k in zip(chosen, keep):
        if k.sum() >= p.min_match_rows:
            out.append(_Cand(c.li, c.rj, c.il[k], c.ir[k], c.d[k], c.d_model[k], c.sigma_d[k],
                             c.sigma_m[k]))
    return out, stats


def _other_near(xs, rows, pred, own, tol) -> np.ndarray:
    """(M,) bool: another crossing of the same row within tol of pred."""
    a, b = _pairs_same_row(rows, np.arange(len(rows)), xs["row"], np.arange(len(xs["row"])))
    hit = (b != own[a]) & (np.abs(xs["x"][b] - pred[a]) < tol[a])
    out = np.zeros(len(rows), bool)
    out[a[hit]] = True
    return out


# --------------------------------------------------------------------------
# 5-7. triangulation, conductors, catenaries
# --------------------------------------------------------------------------


def _cat_h(s, c, m, k):
    if abs(k) < 1e-9:
        return c + m * s + 0.5 * k * math.sqrt(1 + m * m) * s * s
    return c + (np.cosh(np.clip(k * s + math.asinh(m), -700, 700)) - math.sqrt(1 + m * m)) / k


def _frame(pts, w, up, sig):
    """Plane axes (origin, along, up, known) of a fragment."""
    c = (pts * w[:, None]).sum(0) / w.sum()
    q = pts - c
    if up is not None:
        qh = q - np.outer(q @ up, up)
        _, vecs = np.linalg.eigh((qh * w[:, None]).T @ qh)
        u = vecs[:, -1]
        u = u - (u @ up) * up
        u /= np.linalg.norm(u)
        v, known = up, True
    else:
        _, vecs = np.linalg.eigh((q * w[:, None]).T @ q)
        u = vecs[:, 2]
        v, known = _sag_direction(q, u, c, sig), False
    if u[0] < 0:
        u = -u
    return c, u, v, known


def _sag_direction(q, u, centroid, sig):
    """In-plane vertical without a known up: the direction of the sag.

    The depth noise lies along the viewing ray, so an unweighted plane of best
    fit would contain the ray. Instead, across the line, ``e1`` (perpendicular
    to the ray: the image's across-line direction, precise) and ``e2`` (along
    the ray, noisy) get a weighted quadratic each; the sag direction is their
    significant curvature, else ``e1``."""
    ray = centroid / np.linalg.norm(centroid)
    e1 = np.cross(ray, u)
    if np.linalg.norm(e1) < 1e-9:
        e1 = np.cross([1.0, 0.0, 0.0], u)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    s = q @ u
    ss = max(float(np.ptp(s)), 1e-6)
    A = np.column_stack([np.ones_like(s), s / ss, (s / ss) ** 2])
    curv = []
    for e, sd in ((e1, np.ones(len(s))), (e2, sig)):
        wt = 1.0 / np.maximum(sd, 1e-6)
        y = q @ e
        coef, *_ = np.linalg.lstsq(A * wt[:, None], y * wt, rcond=None)
        res = (y - A @ coef) * wt
        dof = max(len(s) - 3, 1)
        cov = np.linalg.pinv((A * wt[:, None]).T @ (A * wt[:, None])) * max(float(res @ res) / dof, 1.0)
        se = math.sqrt(max(cov[2, 2], 0.0))
        curv.append(coef[2] if abs(coef[2]) > 3 * se else 0.0)
    if curv == [0.0, 0.0]:
        return e1 if e1[1] <= 0 else -e1      # straight: image across-line, up-ish
    v = curv[0] * e1 + curv[1] * e2            # a hanging conductor curves upwards
    return v / np.linalg.norm(v)


def _curve_distance(p, origin, u, v, params):
    c, m, k = params
    q = p - origin
    s, h = q @ u, q @ v
    e = q - np.outer(s, u) - np.outer(h, v)
    dh = h - _cat_h(s, c, m, k)
    slope = _cat_slope(s, m, k)
    return np.sqrt((e ** 2).sum(1) + (dh / np.sqrt(1 + slope ** 2)) ** 2)


def _cat_slope(s, m, k):
    return np.sinh(np.clip(k * s + math.asinh(m), -700, 700))


def _fit_catenary(s, h, w):
    """Weighted Gauss-Newton for (c, m, k); start from a parabola."""
    ss = max(float(np.ptp(s)), 1e-6)
    A = np.column_stack([np.ones_like(s), s / ss, (s / ss) ** 2])
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(A * sw[:, None], h * sw, rcond=None)
    c, m, q = coef[0], coef[1] / ss, coef[2] / ss ** 2
    x = np.array([c, m, 2 * q / math.sqrt(1 + m * m)])
    for _ in range(8):
        r = h - _cat_h(s, *x)
        J = np.empty((len(s), 3))
        for j, step in enumerate((1e-4, 1e-6, 1e-7)):
            xp = x.copy()
            xp[j] += step
            J[:, j] = (_cat_h(s, *xp) - _cat_h(s, *x)) / step
        dx, *_ = np.linalg.lstsq(J * sw[:, None], r * sw, rcond=None)
        x = x + dx
        if np.all(np.abs(dx) < np.array([1e-6, 1e-8, 1e-9])):
            break
    return tuple(float(v) for v in x)


def _fit_fragment(pts, sig, up, p: EpipolarParams):
    """Robust catenary of one conductor's points. Returns (fit tuple, inliers)."""
    w = 1.0 / np.maximum(sig, 1e-3) ** 2
    inl = np.ones(len(pts), bool)
    fit = None
    for _ in range(5):
        if inl.sum() < 5:
            return None, inl
        origin, u, v, known = _frame(pts[inl], w[inl], up, sig[inl])
        q = pts[inl] - origin
        params = _fit_catenary(q @ u, q @ v, w[inl])
        r = _curve_distance(pts, origin, u, v, params)
        scale = max(p.fit_floor_m, 1.4826 * float(np.median(r[inl])))
        # far points are noisier: their own sigma widens the gate, up to 4x
        rel = np.clip(sig / float(np.median(sig[inl])), 1.0, 4.0)
        new = r < p.fit_nsigma * scale * rel
        fit = (origin, u, v, known, params)
        if np.array_equal(new, inl):
            break
        inl = new
    return fit, inl


def _triangulate_and_fit(matches, xl, f, cx, cy, b, up, p: EpipolarParams, stats, prior=None):
    frags = []
    for c in matches:
        x = xl["x"][c.il]
        y = xl["row"][c.il].astype(np.float64)
        z = f * b / c.d_model      # the planar model: per-row disparities are noisy at shallow crossings
        pts = np.column_stack([(x - cx) * z / f, (y - cy) * z / f, z])
        sig = z ** 2 * c.sigma_m / (f * b)
        frags.append({"pts": pts, "sig": sig, "px": np.column_stack([x, y]), "d": c.d_model,
                      "dm": c.d, "sd": c.sigma_d, "th": xl["theta"][c.il]})
    # fit; a fragment's outliers that are a conductor of their own (two
    # conductors joined in the image and matched with one model) are split off
    queue = [(fr, 0) for fr in frags]
    frags, fits = [], []
    n_split = 0
    while queue:
        fr, depth = queue.pop(0)
        fit, inl = _fit_fragment(fr["pts"], fr["sig"], up, p)
        if fit is None:
            continue
        out = ~inl
        if (depth < 3 and out.sum() >= max(p.min_conductor_points, 0.2 * len(inl))
                and not _overlap({"pts": fr["pts"][inl]}, {"pts": fr["pts"][out]}, fit)):
            queue.append(({k: v[~inl] for k, v in fr.items()}, depth + 1))
            n_split += 1
            fr = {k: v[inl] for k, v in fr.items()}
            inl = np.ones(len(fr["pts"]), bool)
        frags.append(fr)
        fits.append((fit, inl))
    stats["split"] = n_split
    # merge fragments lying on each other's catenary (a conductor broken in the image)
    merged = True
    while merged and len(frags) > 1:
        merged = False
        for i in range(len(frags)):
            for j in range(i + 1, len(frags)):
                if fits[i][0] is None or fits[j][0] is None:
                    continue
                # the longer fragment's curve extrapolates better (the shorter's plane
                # and curvature are less certain)
                long_fit = fits[i][0] if len(frags[i]["pts"]) >= len(frags[j]["pts"]) else fits[j][0]
                short = frags[j] if long_fit is fits[i][0] else frags[i]
                if (_on_curve(short, long_fit, p)
                        and not _overlap(frags[i], frags[j], fits[i][0])):
                    frags[i] = _replane({k: np.concatenate([frags[i][k], frags[j][k]])
                                         for k in frags[i]}, f, cx, cy, b, up, p, prior)
                    del frags[j], fits[j]
                    fits[i] = _fit_fragment(frags[i]["pts"], frags[i]["sig"], up, p)
                    merged = True
                    break
            if merged:
                break
    stats["fragments"] = len(frags)
    keep = []
    n_out = 0
    for fr, (fit, inl) in zip(frags, fits):
        if fit is None:
            continue
        origin, u, v, known, params = fit
        s = (fr["pts"][inl] - origin) @ u
        if inl.sum() < p.min_conductor_points or np.ptp(s) < p.min_conductor_length_m:
            continue
        n_out += int((~inl).sum())
        keep.append((fr, inl, origin, u, v, known, params, s))
    stats["fit_outliers"] = n_out
    keep.sort(key=lambda k: (float(np.median(k[0]["px"][k[1], 1])), float(np.median(k[0]["px"][k[1], 0]))))
    lines, cols = [], {k: [] for k in ("pts", "sig", "px", "d", "dm", "th", "id")}
    for lid, (fr, inl, origin, u, v, known, params, s) in enumerate(keep):
        c_, m_, k_ = params
        s0, s1 = float(s.min()), float(s.max())
        grid = np.linspace(s0, s1, 201)
        hg = _cat_h(grid, c_, m_, k_)
        chord = hg[0] + (hg[-1] - hg[0]) * (grid - s0) / max(s1 - s0, 1e-12)
        r = _curve_distance(fr["pts"][inl], origin, u, v, params)
        lines.append(CatenaryFit(lid, origin, u, v, c_, m_, k_, s0, s1,
                                 float(np.max(chord - hg)), float(np.sqrt(np.mean(r ** 2))),
                                 int(inl.sum()), known))
        for key in ("pts", "sig", "px", "d", "dm", "th"):
            cols[key].append(fr[key][inl])
        cols["id"].append(np.full(int(inl.sum()), lid, np.int64))
    if not lines:
        z3 = np.zeros((0, 3))
        return LineReconstruction(z3, np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2)),
                                  np.zeros(0), np.zeros(0), (), stats, np.zeros(0))
    cat = {k: np.concatenate(v) for k, v in cols.items()}
    return LineReconstruction(cat["pts"], cat["id"], cat["sig"], cat["px"], cat["d"], cat["th"],
                              tuple(lines), stats, cat["dm"])


def _replane(fr, f, cx, cy, b, up, p: EpipolarParams, prior=None):
    """One disparity model for merged fragments (pieces of one conductor,
    each with its own model): refitted over all their measured disparities,
    and the points re-triangulated with it."""
    x, y = fr["px"][:, 0], fr["px"][:, 1]
    A = _model_basis(x, y, (f, cx, cy, up))
    tol = np.maximum(p.match_tol_px, p.match_nsigma * fr["sd"])
    idx = np.arange(len(x))
    found = _one_model(fr["dm"], idx.astype(np.float64), tol, fr["sd"], A, idx, p, None,
                       fr["th"], widen=True, start=np.ones(len(x), bool), prior=prior)
    if found is None or len(found[0]) < 0.8 * len(x):
        return fr
    w = 1.0 / fr["sd"][found[0]]
    coef = _solve(A[found[0]] * w[:, None], fr["dm"][found[0]] * w, prior)
    d = A @ coef
    if not np.all(d > 0):
        return fr
    out = dict(fr)
    z = f * b / d
    out["pts"] = np.column_stack([(x - cx) * z / f, (y - cy) * z / f, z])
    out["d"] = d
    sig_m = np.full(len(x), float(np.median(found[3])))
    sig_m[found[0]] = found[3]
    out["sig"] = z ** 2 * sig_m / (f * b)
    return out


def _overlap(fa, fb, fit) -> bool:
    """Do two fragments cover the same stretch of span (then they are two
    conductors side by side, not one broken in the image)?"""
    origin, u = fit[0], fit[1]
    sa, sb = (fa["pts"] - origin) @ u, (fb["pts"] - origin) @ u
    lo = max(np.percentile(sa, 5), np.percentile(sb, 5))
    hi = min(np.percentile(sa, 95), np.percentile(sb, 95))
    shorter = min(np.ptp(sa), np.ptp(sb))
    return bool(hi - lo > 0.2 * shorter)


def _on_curve(fr, fit, p: EpipolarParams) -> bool:
    origin, u, v, known, params = fit
    r = _curve_distance(fr["pts"], origin, u, v, params)
    tol = np.maximum(p.merge_tol_m, 3.0 * fr["sig"])
    return bool(np.mean(r < tol) >= 0.8)


def up_vector_cam(R_ned_cam: np.ndarray) -> np.ndarray:
    """World up in a camera frame, for ``up_cam``.

    :param R_ned_cam: (3, 3) float64 rotation taking rectified-camera vectors
        into NED (pose R_ned_body @ rig R_body_rect).
    :returns: (3,) float64 unit vector, camera frame (NED up is -z)."""
    R = check_shape(R_ned_cam, [3, 3], "R_ned_cam")
    return R.T @ np.array([0.0, 0.0, -1.0])


@hookimpl
def clearance_register_line_reconstructors() -> list[BackendSpec]:
    return [BackendSpec(LINE_RECONSTRUCTOR, "epipolar", EpipolarLineReconstructor,
                        "rectified-row matching of centrelines with ordering, disparity "
                        "continuity, left-right check and crossing-angle gate; catenary fits")]
