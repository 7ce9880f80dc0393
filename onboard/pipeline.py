"""Perception chain for one frame set: images -> conductor and ground points in world.

Per frame set (the published Table 6 stages, timed): rectify each pair,
detect power lines and reconstruct them in 3D on every line pair (both by
default: nothing assumes the published mounting), segment the ground of the
ground pair, match it densely only around the conductors' projected plumb
lines, bring every point camera -> body -> NED -> WGS 84 -> world, and work
out which part of each conductor's column the ground rays observed. The
engine (clearance_engine.judging.engine) then judges, tracks and stores.

Backends are resolved once from the plugin registry, then called directly.
"""
from __future__ import annotations

import logging
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np
import shapely

from clearance_engine import backends as bk
from clearance_engine.arrays import check_shape
from clearance_engine.errors import ClearanceError
from clearance_engine.geo import geometry as geom
from clearance_engine.judging.observability import ColumnParams, observe_columns
from clearance_engine.judging.partial import GroundView
from clearance_engine.pluginmanager import build_registry
from clearance_engine.records import GROUND_CLASSES, LINE_NOT_MEASURED_REASONS, FrameEvidence

from .fusion import ConductorFusion, FusionParams
from .rectify import Rectifier, rectifiers
from .sync import FrameSet

log = logging.getLogger(__name__)

STAGES = ("rectify", "line_detection", "line_3d", "segmentation", "ground_3d", "observability",
          "judge")


# cross_profile's default sigmas (px; PipelineConfig.profile_centre_px /
# profile_surround_px). Background texture beside a wire pulls its peak,
# differently in the left and the right image (the ground behind moves ~1 px
# between them), so less blur means less disparity bias: 1 / 4 px -> 0.7 / 3
# px took the per-line height error from 0.053 to 0.044 m mean over 19
# rendered survey flights. 0.5 / 3 px (0.037 m) split the published
# flights' near bundles into two ridges: 80 % of farmland published s1's
# measurements on a conductor (RESULTS, session 8).
PROFILE_CENTRE_PX = 0.7
PROFILE_SURROUND_PX = 3.0


@dataclass(frozen=True)
class PipelineConfig:
    """line_pairs: pair indices (0 upper, 1 lower) searched for conductors;
    ground_pair: the pair that reconstructs the ground; backend names (None:
    the registry's highest priority); roi_half_width_px / roi_drop_m: the
    bands around projected plumb lines that ground matching is limited to;
    conductor_match_m: largest distance to a design conductor for a point to
    take its id; min_line_points: reconstructed lines with fewer points are
    dropped; max_line_sigma_m: a line whose median depth uncertainty (1
    sigma) exceeds this steers the guidance but is not measured from (its
    column would stand beside the object below it: on the published
    riverhill flight such lines, 0.52-1.35 m, lay 1.3-2.7 m from the true
    conductor; kept ones 0.08-0.39 m); line_direction_allowance_deg: how
    far a line's plan direction may turn from its design conductor's, before
    the fragment's own direction uncertainty (Pipeline.plausible_lines; a
    3 m blowout on a 200 m span turns it by 3.4 deg; measured lines of the
    9 rendered flights lay 0.0-9.6 deg off, under gates of 15-39 deg; the
    one across, 2.6 m off the truth, 49 deg); conductor_step_m: spacing of the judged points along each fitted
    conductor; ground_scale: image scale of the ground matching (cost falls
    with its square; the column is still sampled by hundreds of pixels);
    ground_cell_m / ground_cell_min_points / ground_cell_trim: matched ground
    points are reduced to one point per plan cell holding enough of them
    (reduce_cells: the median point at the interquartile mean height; the
    judge takes the highest point near a plumb line, and the highest of
    thousands of noisy stereo points is mostly noise); 6 points: on five rendered
    survey flights (benchmarks/cell_reliability.py) a cell's median lay more
    than 0.5 m off the true surface in 24-54 % of cells of 1-2 points,
    5.9-37 % of 3, 3.2-27 % of 4-5, 1.5-16 % of 6-7 and 0.7-7.7 % of 8-11
    (riverhill's slopes the worst); 3 -> 6 cut MAE@r by up to 0.054 m end
    to end, 8 and 10 by up to 0.019 / 0.028 m more, but each cost more of
    the violating measurements (farmland s1: 45 / 34 / 29 / 24; RESULTS); a
    sparser cell's median is seen but measures nothing, so it goes to the
    judge as unmeasured (the 6 was measured with the median height, before
    session 8); ground_cell_trim: the share of a cell's points cut from
    either end of its height order before averaging, 0.25 (the
    interquartile mean: MAE@r village s18 0.164 -> 0.137 m, riverhill s8
    0.144 -> 0.122 m; RESULTS, session 8); ground_edge_reach_m: a cell
    measures only where the vertical through it is in the ground camera's
    view from this far below it to this far above (else it goes to the
    judge as unmeasured): a ray lands where its noisy depth puts it, so a
    cell collects rays from both sides of its vertical, and by the view's
    edge one side is missing and the cell leans (riverhill s33, feet at the
    image's bottom edge: the rays under its conductors read +0.14..+0.35 m
    by where they landed, 0.07-0.22 m more than by where they truly hit);
    1.0 m is about the 95th percentile of a ray end's height error on the
    rendered flights (0.71-0.89 m on five of eight; RESULTS, session 10);
    ground_edge_sigma_m / ground_edge_imbalance: the same inside the view,
    where a crown hides the ground behind it or no ray measured: a cell
    measures only where the measuring rays along its vertical's image
    (``ground_edge_reach_m`` either way, weighted by a Gaussian of this
    sigma, about a ray end's robust height error) cover the two sides
    within this share of each other (rays_on_both_sides; riverhill s12
    MAE@r 0.178 -> 0.136 m, RESULTS, session 10);
    profile_centre_px /
    profile_surround_px: the sigmas of cross_profile's difference of
    Gaussians; line_mask_margin_px: detected
    conductor pixels of the ground pair, widened by this, are not matched as
    ground (the conductor itself would become the surface below it);
    ground_options: constructor options of the ground reconstructor, by
    default the sgbm backend's (another backend needs its own): depths from
    10 m (the UAV keeps 20 m from the conductors, so no ground it judges is
    nearer, and a shorter disparity range is both faster and less
    ambiguous); ``refine``: Lucas-Kanade sub-pixel refinement of the SGM map
    (at half scale on the rendered survey flights it cuts the disparity
    error MAD from 0.10-0.21 px to 0.04-0.05 px, i.e. the ground height
    noise 3-5x); ``stride_px`` 3: every third pixel in x and y is
    triangulated (a 0.25 m cell still holds about ten points, and the
    refined neighbours are correlated over the refinement window anyway);
    right_rows_margin_px: a right image is searched only in the rows where
    its left image has conductor centrelines, widened by this (rectified:
    a conductor point is on the same row in both; the margin covers the
    detector's row tolerance), when the detector takes ``rows``; a right
    image whose left has no centreline is not searched at all;
    column: what observability counts as the column below a conductor
    point: its radius is the judge's 0.5 m support plus the conductor's
    plan error (0.11-0.19 m mean, p95 0.20-0.32 m on the rendered flights),
    so free space proved beside the measured point also clears the true
    point's support (at 0.5 m, on village survey s7 three columns beside a
    roof edge 4.1 m down came out safe);
    conductor_fusion: the conductor heights are averaged with what the
    recent frame sets measured at the same place of the same design
    conductor (onboard.fusion; radius_m 0 disables);
    line_search_rows_m / line_search_rows_px / full_search_every: with a
    detector that takes ``rows``, a left image is searched only in the rows
    where a design conductor (moved up and down by line_search_rows_m: sag
    and pose errors) or the previous frame set's centrelines lie, widened by
    line_search_rows_px; a pair with neither is not searched (the survey
    profile's upper pair sees sky). The first frame set and then every
    full_search_every-th (half a period after the side band's) each pair is
    searched whole, so a line off the design (a wrong corridor: the run's
    corridor check) is still seen; 0: always whole images;
    line_search_tracked_m: after a frame set that measured conductors, the
    design is moved by their median height off it and searched only this
    far up and down: the measured offset already holds the sag error, and
    line_search_rows_m around every design conductor also brings the
    conductors stacked above and below into view (farmland survey s1: 782
    of 960 rows of the lower image, its conductors in 31-274; the upper
    image, which sees none, 550-630); 0: always line_search_rows_m;
    side_band_m / side_band_every: every side_band_every-th frame set (the
    first included; 0: never) the rest of the ground image is matched too and
    reduced to cells like the bands, and the cells out to side_band_m beyond
    each span's outermost conductor become the side evidence that wind swing
    and fall-in are judged on (records.FrameEvidence.side_points_world): the
    bands alone stop a few metres from the plumb lines, while a swung edge
    conductor reaches 5-8 m out and the table adds 4-5 m (GB 50545, 220 kV);
    16 m covers both with a margin. Not judged vertically (the plumb-line
    cells are), so it cannot make a column safe;
    water_bank_m: a ray ending on water (segmented river) is trusted no
    lower than the banks within this reach, and dropped where no bank is
    seen (water_from_banks: a reflection would read deep); 0: water as any
    ground;
    blas_threads / opencv_threads: the most threads one BLAS (numpy's
    OpenBLAS) / OpenCV call may use while a run lasts (process-wide;
    library_threads() restores the defaults after); 0: the library's
    default. The chain's own threads (reader, perception, pair, segment)
    already keep two cores busy and BLAS's idle workers spin beside them:
    one BLAS thread took village published s2 from 0.34 to 0.27 s per
    frame set, farmland survey s1 0.35 either way. OpenCV's own workers
    still shorten the perception thread's path: one OpenCV thread cut CPU
    by 5-7 % but added 3-4 % of wall time, so it is left at its default
    (in-process A/B, 3 alternating runs, session 17)."""

    line_pairs: tuple[int, ...] = (0, 1)
    ground_pair: int = 1
    line_detector: str | None = None
    line_reconstructor: str | None = None
    ground_segmenter: str | None = None
    ground_reconstructor: str | None = None
    roi_half_width_px: int = 24
    roi_drop_m: float = 40.0
    conductor_match_m: float = 1.5
    min_line_points: int = 8
    conductor_step_m: float = 0.5
    ground_scale: float = 0.5
    ground_cell_m: float = 0.25
    ground_cell_min_points: int = 6
    ground_cell_trim: float = 0.25
    ground_edge_reach_m: float = 1.0
    ground_edge_sigma_m: float = 0.35
    ground_edge_imbalance: float = 0.3
    profile_centre_px: float = PROFILE_CENTRE_PX
    profile_surround_px: float = PROFILE_SURROUND_PX
    line_mask_margin_px: int = 6
    line_plan_gate_m: float = 3.0
    pair_threads: int = 2
    right_rows_margin_px: int = 24
    line_vertical_gate_m: float = 15.0
    max_line_sigma_m: float = 0.5
    line_direction_allowance_deg: float = 5.0
    ground_options: dict = field(default_factory=lambda: {"min_depth_m": 10.0, "refine": True,
                                                          "stride_px": 3, "measure_jump_px": 0.2})
    column: ColumnParams = field(default_factory=lambda: ColumnParams(radius_m=0.75))
    conductor_fusion: FusionParams = field(default_factory=FusionParams)
    line_search_rows_m: float = 4.0
    line_search_tracked_m: float = 1.5
    line_search_rows_px: int = 48
    full_search_every: int = 5
    side_band_m: float = 16.0
    side_band_every: int = 5
    water_bank_m: float = 4.0
    blas_threads: int = 1
    opencv_threads: int = 0


# What perceive() returns: the one evidence record of a frame set
# (records.FrameEvidence, documented there); the name stays for plugins.
Perceived = FrameEvidence


class StereoPairError(ClearanceError):
    """A frame set's stereo pair cannot be matched (a blank image, left and
    right swapped): the frame set is degraded, never judged as empty."""


# An image whose grey levels span at most this is blank (black, or a stuck
# sensor): any camera looking at anything shows more than 2 levels of noise.
BLANK_RANGE_LEVELS = 2
# Swap check: the pair is compared shifted by up to SWAP_MAX_SHIFT_PX at a
# width of SWAP_WIDTH_PX. A rectified pair sees everything at a disparity
# >= 0; a clear best match at a negative one (its cost under
# SWAP_COST_RATIO of the mirrored shift's and of no shift) means the left
# and right images are swapped, or the pair is misaligned. A textureless
# view (sky) has no clear minimum and passes.
SWAP_WIDTH_PX = 320
SWAP_MAX_SHIFT_PX = 16
SWAP_COST_RATIO = 0.8


def pair_problem(left_rect: np.ndarray, right_rect: np.ndarray) -> str | None:
    """Why a rectified pair (H, W[, 3]) uint8 cannot be matched, or None."""
    for name, img in (("left", left_rect), ("right", right_rect)):
        lo, hi, _, _ = cv2.minMaxLoc(img.reshape(img.shape[0], -1))      # every channel, one pass
        if int(hi - lo) <= BLANK_RANGE_LEVELS:
            return f"{name} image blank (constant grey level {int(lo)})"
    gl, gr = (cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) if i.ndim == 3 else i for i in (left_rect, right_rect))
    h, w = gl.shape
    if w > SWAP_WIDTH_PX:
        size = (SWAP_WIDTH_PX, max(1, round(h * SWAP_WIDTH_PX / w)))
        gl = cv2.resize(gl, size, interpolation=cv2.INTER_AREA)
        gr = cv2.resize(gr, size, interpolation=cv2.INTER_AREA)
    gl, gr = gl.astype(np.float32)[::2], gr.astype(np.float32)[::2]
    d_max = min(SWAP_MAX_SHIFT_PX, gl.shape[1] // 4)
    if d_max < 1:
        return None
    a = np.ascontiguousarray(gl[:, d_max:gl.shape[1] - d_max])
    # cost[d]: the left pixel x against the right one at x - d (disparity d),
    # mean absolute difference (cv2's L1 norm sums in float64, in one pass)
    cost = np.array([cv2.norm(a, np.ascontiguousarray(gr[:, d_max - d:gr.shape[1] - d_max - d]), cv2.NORM_L1)
                     for d in range(-d_max, d_max + 1)]) / a.size
    best = int(np.argmin(cost)) - d_max
    c = cost[best + d_max]
    if best < 0 and c < SWAP_COST_RATIO * cost[d_max - best] and c < SWAP_COST_RATIO * cost[d_max]:
        return f"swapped or misaligned (negative disparity: best match at {best} px)"
    return None


class BudgetWatch:
    """Each stage's frame sets in a row over its budget (backends.STAGE_BUDGETS_S);
    the K-th in a row (backends.BUDGET_FRAME_SETS) is logged with the frame
    set's time stamp. ``over_s`` counts every frame set over, per stage."""

    def __init__(self, budgets_s: dict[str, float] | None = None, k: int = bk.BUDGET_FRAME_SETS):
        self.budgets_s = dict(bk.STAGE_BUDGETS_S if budgets_s is None else budgets_s)
        self.k = int(k)
        self.in_a_row = {st: 0 for st in self.budgets_s}
        self.over = {st: 0 for st in self.budgets_s}
        self.reported: list[tuple[int, str, float]] = []      # (frame_ts, stage, s), bounded

    def update(self, frame_ts: int, timings_s: dict[str, float]) -> list[str]:
        """The stages that reach K frame sets in a row over budget at this one."""
        hit = []
        for st, budget in self.budgets_s.items():
            if st not in timings_s:
                continue
            if timings_s[st] > budget:
                self.over[st] += 1
                self.in_a_row[st] += 1
                if self.in_a_row[st] == self.k:
                    hit.append(st)
                    log.warning("stage %s over its %.0f ms budget for %d frame sets in a row "
                                "(frame set %d: %.0f ms)", st, 1000 * budget, self.k, frame_ts,
                                1000 * timings_s[st])
                    if len(self.reported) < 1000:
                        self.reported.append((int(frame_ts), st, float(timings_s[st])))
            else:
                self.in_a_row[st] = 0
        return hit


def _design_samples(corridor, step_m: float = 2.0) -> np.ndarray:
    """(S, 3) world points every ``step_m`` along every design conductor
    (empty without a corridor model or conductors)."""
    if corridor is None:
        return np.empty((0, 3))
    out = []
    for c in getattr(corridor, "conductors", ()):
        s = np.arange(0.0, c.span_length_m + step_m / 2, step_m)
        pts = c.points_world(np.clip(s, 0.0, c.span_length_m))
        out.append(pts[np.isfinite(pts).all(axis=1)])
    return np.vstack(out) if out else np.empty((0, 3))


@contextmanager
def library_threads(blas: int, opencv: int = 0):
    """At most ``blas`` threads inside each BLAS call (numpy's OpenBLAS) and
    ``opencv`` inside each OpenCV call while the block runs, the previous
    limits after; 0: that library unchanged (PipelineConfig.blas_threads says why)."""
    from threadpoolctl import threadpool_limits
    before = cv2.getNumThreads()
    if opencv > 0:
        cv2.setNumThreads(opencv)
    try:
        # BLAS only: its limit is global; OpenMP's holds for the calling thread alone
        with threadpool_limits(limits=blas if blas > 0 else None, user_api="blas"):
            yield
    finally:
        cv2.setNumThreads(before)


AFFINE_STEP_M = 50.0     # probe distance of the per-frame-set affine rect <-> world map
EARTH_RADIUS_M = 6371000.0


class Pipeline:
    """Resolves the backends once; ``perceive(frame_set)`` per frame set."""

    def __init__(self, rig, corridor, config: PipelineConfig = PipelineConfig(), registry=None):
        _check_trim(config.ground_cell_trim)          # before the run, not on every frame set
        self.config = config
        self.corridor = corridor
        self.rect: tuple[Rectifier, ...] = rectifiers(rig)
        reg = registry or build_registry()
        self.detector = reg.create(bk.LINE_DETECTOR, config.line_detector)
        self._detect_rows = "rows" in bk.abilities_of(bk.LINE_DETECTOR, self.detector)
        self.line3d = reg.create(bk.LINE_RECONSTRUCTOR, config.line_reconstructor)
        line_abilities = bk.abilities_of(bk.LINE_RECONSTRUCTOR, self.line3d)
        self._line_fits, self._line_along = "lines" in line_abilities, "along" in line_abilities
        self._design_dirs = design_directions(corridor)
        self._design_lines = np.array([sp.line for sp in self._design_dirs[0]], dtype=object)
        chords = [c.points_world(np.array([0.0, c.span_length_m]))[:, :2] for c in corridor.conductors]
        chords = [ch for ch in chords if np.isfinite(ch).all()]
        self._conductor_chords = (shapely.multilinestrings([shapely.linestrings(ch) for ch in chords])
                                  if chords else None)
        self.segmenter = reg.create(bk.GROUND_SEGMENTER, config.ground_segmenter)
        self.ground3d = reg.create(bk.GROUND_RECONSTRUCTOR, config.ground_reconstructor,
                                   **config.ground_options)
        ground_abilities = bk.abilities_of(bk.GROUND_RECONSTRUCTOR, self.ground3d)
        self._ground_roi, self._ground_flags = "roi" in ground_abilities, "flags" in ground_abilities
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="pair") if config.pair_threads > 1 else None
        self._seg_pool = ThreadPoolExecutor(1, thread_name_prefix="segment") if config.pair_threads > 1 else None
        self.fusion = ConductorFusion(config.conductor_fusion)
        self.budgets = BudgetWatch()
        self._design_samples = _design_samples(corridor)
        self._since_full: dict[int, int] = {}                 # pair -> frame sets since a whole search
        self._prev_rows: dict[int, np.ndarray] = {}           # pair -> (H,) bool, last centreline rows
        self._design_dz_m: float | None = None                # last frame set's conductors: median height off design
        self._since_side: int | None = None                   # frame sets since the side band was matched
        self._outer_offset_m = _outer_offsets(corridor)
        self._affines: dict = {}                              # (pair, id(pose)) -> (pose, affine)
        for k in (*config.line_pairs, config.ground_pair):
            if k not in (0, 1):
                raise ClearanceError(f"pair index {k}: pairs are 0 (upper, cam0/cam1) and 1 (lower, cam2/cam3)")

    def _both(self, fn, args_left, args_right):
        """fn on the left and the right image, on two threads when configured
        (OpenCV and numpy release the GIL: 1.4x on two cores)."""
        if self._pool is None:
            return fn(*args_left), fn(*args_right)
        right = self._pool.submit(fn, *args_right)
        return fn(*args_left), right.result()

    def _map2(self, fn, arg_lists):
        """fn on each argument tuple, two at a time (see _both)."""
        out = []
        for i in range(0, len(arg_lists), 2):
            if i + 1 < len(arg_lists):
                out.extend(self._both(fn, arg_lists[i], arg_lists[i + 1]))
            else:
                out.append(fn(*arg_lists[i]))
        return out

    def _search_rows(self, fs: FrameSet, k: int, shape) -> np.ndarray | None:
        """(H,) bool rows of pair k's left image to search, or None (all of it)."""
        cfg = self.config
        if cfg.full_search_every <= 0 or not self._detect_rows:
            return None
        since = self._since_full.get(k)
        if since is None or since + 1 >= cfg.full_search_every:
            # after the first frame set's, the whole searches fall half a
            # period after the side band's (_side_due): the two heaviest
            # steps of a frame set do not meet again (p95 latency)
            self._since_full[k] = cfg.full_search_every // 2 if since is None else 0
            return None
        self._since_full[k] = since + 1
        h, w = shape
        rows = np.zeros(h, bool)
        pts, reach_m = self._design_samples, cfg.line_search_rows_m
        if self._design_dz_m is not None and cfg.line_search_tracked_m > 0:
            pts = pts + np.array([0.0, 0.0, self._design_dz_m])
            reach_m = cfg.line_search_tracked_m
        if len(pts):
            up = np.array([0.0, 0.0, reach_m])
            pose, r = self._pose(fs, k), self.rect[k]
            rect = self.world_to_rect(k, pose, np.vstack([pts - up, pts + up]))
            lo, hi = rect[:len(pts)], rect[len(pts):]
            with np.errstate(divide="ignore", invalid="ignore"):
                ok = (lo[:, 2] > 0.5) & (hi[:, 2] > 0.5)
                x = r.focal_px * lo[:, 0] / lo[:, 2] + r.cx_px
                v0 = r.focal_px * lo[:, 1] / lo[:, 2] + r.cy_px
                v1 = r.focal_px * hi[:, 1] / hi[:, 2] + r.cy_px
            ok &= (x > -0.5 * w) & (x < 1.5 * w)
            # each sample covers rows [i0, i1): a difference array marks them all at once
            i0 = np.clip(np.floor(np.minimum(v0, v1)[ok]), 0, h).astype(np.int64)
            i1 = np.clip(np.ceil(np.maximum(v0, v1)[ok]) + 1, 0, h).astype(np.int64)
            keep = i0 < i1
            diff = np.zeros(h + 1, np.int64)
            np.add.at(diff, i0[keep], 1)
            np.add.at(diff, i1[keep], -1)
            rows |= np.cumsum(diff[:h]) > 0
        prev = self._prev_rows.get(k)
        if prev is not None and len(prev) == h:
            rows |= prev
        return _widen_rows(rows, cfg.line_search_rows_px)

    def _detect_lines(self, pairs: dict, search: dict | None = None) -> dict:
        """``{k: ((prob_l, cl_l), (prob_r, cl_r))}`` of the rectified pairs
        ``{k: (left, right)}``. All left images first, then each right one
        only where it can match: a pair whose left image has no centreline
        gives no conductor point, so its right image is skipped (the survey
        flight's upper pair sees sky); otherwise, with a detector that takes
        ``rows``, only the left centreline's rows (plus a margin) are
        searched (a conductor is on the same rectified row in both)."""
        ks = list(pairs)
        search = search or {}
        lefts = dict(zip(ks, self._map2(self._detect_left, [(pairs[k][0], search.get(k)) for k in ks])))
        todo, out = [], {}
        m = self.config.right_rows_margin_px
        for k in ks:
            cl_l = lefts[k][1]
            rows = np.asarray(cl_l).any(axis=1)
            if not rows.any():
                h, w = cl_l.shape
                out[k] = (lefts[k], (np.zeros((h, w), np.float32), np.zeros((h, w), bool)))
            elif self._detect_rows:
                todo.append((k, (pairs[k][1], _widen_rows(rows, m))))
            else:
                todo.append((k, (pairs[k][1],)))
        for (k, _), right in zip(todo, self._map2(self.detector.detect, [a for _, a in todo])):
            out[k] = (lefts[k], right)
        return {k: out[k] for k in ks}

    def _detect_left(self, image, rows):
        """The detector on a left image: whole (rows None), in ``rows``, or not
        at all where no row can hold a conductor."""
        if rows is None:
            return self.detector.detect(image)
        if not rows.any():
            h, w = image.shape[:2]
            return np.zeros((h, w), np.float32), np.zeros((h, w), bool)
        return self.detector.detect(image, rows)

    def warm_up(self) -> None:
        """Each stage once on blank images of the rig's size, before the first
        frame set (the runner calls it while its reader decodes that one):
        first calls pay for OpenCV's and numpy's one-off set-up, which made
        the first frame set 2-3x slower than the rest and set the p95
        latency of a short flight. Measures nothing; a backend that refuses
        blank images is simply not warmed."""
        k = self.config.ground_pair
        w, h = self.rect[k].size
        blank = np.zeros((h, w, 3), np.uint8)
        try:
            left, right = self.rect[k].rectify(blank, blank)
            classes = self._segment(left)
            self._both(self.detector.detect, (left,), (right,))
            self._ground(k, left, right, classes.result()[0], np.ones((h, w), bool))
        except ClearanceError as exc:
            log.debug("warm-up stopped: %s", exc)

    def state(self) -> dict:
        """What this pipeline remembers across frame sets (the conductor
        fusion), as plain data (clearance_engine.judging.engine.encode_state)."""
        return {"fusion": self.fusion.state(), "side_band": {"since": self._since_side},
                "design_dz_m": self._design_dz_m,
                "line_search": {str(k): {"since_full": self._since_full.get(k, 0),
                                         "rows": np.flatnonzero(self._prev_rows[k]).tolist()
                                         if k in self._prev_rows else None,
                                         "height": int(len(self._prev_rows[k])) if k in self._prev_rows else 0}
                                for k in sorted(set(self._since_full) | set(self._prev_rows))}}

    def restore_state(self, state: dict) -> None:
        self.fusion.restore(state["fusion"])
        self._since_side = state.get("side_band", {}).get("since")
        self._since_full, self._prev_rows = {}, {}
        dz = state.get("design_dz_m")
        self._design_dz_m = None if dz is None else float(dz)
        for key, v in state.get("line_search", {}).items():
            k = int(key)
            self._since_full[k] = int(v["since_full"])
            if v["rows"] is not None:
                rows = np.zeros(int(v["height"]), bool)
                rows[np.asarray(v["rows"], dtype=np.int64)] = True
                self._prev_rows[k] = rows

    def close(self) -> None:
        for pool in (self._pool, self._seg_pool):
            if pool is not None:
                pool.shutdown(wait=True)
        self._pool = self._seg_pool = None

    def _segment(self, image):
        """A future of ``(classes, seconds)``: the segmenter on ``image``, on
        the segmentation thread when configured (else done now)."""
        def run():
            t0 = time.perf_counter()
            out = self.segmenter.segment(image)
            return out, time.perf_counter() - t0
        if self._seg_pool is not None:
            return self._seg_pool.submit(run)
        done = Future()
        try:
            done.set_result(run())
        except Exception as exc:             # raised again where the result is taken
            done.set_exception(exc)
        return done

    # -- frames --------------------------------------------------------------
    def _pose(self, fs: FrameSet, k: int):
        return fs.upper_pose if k == 0 else fs.lower_pose

    def exact_rect_to_world(self, k: int, pose, points_rect) -> np.ndarray:
        """(N, 3) rectified camera points of pair k -> world, through rig,
        pose, geodetic coordinates and the corridor's projection."""
        body = self.rect[k].rect_to_body(points_rect)
        ned = geom.body_to_ned(pose.q_body_to_ned, body)
        lat, lon, h = geom.ned_points_to_geodetic(pose.lat_deg, pose.lon_deg, pose.alt_m, ned)
        return self.corridor.to_world(lon, lat, h)

    def _affine(self, k: int, pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, t, A^-1) with world = A @ rect + t near pair k's camera at
        ``pose``: the exact chain's Jacobian by central differences over
        +-AFFINE_STEP_M, the camera centre mapped exactly. With the Earth's
        curvature put back in height (_curvature_m) it differs from the
        exact chain by under 3 mm within 200 m (the projection's second-order
        plan terms), and costs a matrix product instead of two pyproj
        transforms per call (20-40 ms per frame set). Kept for the current
        frame set's poses only."""
        key = (k, id(pose))
        hit = self._affines.get(key)
        if hit is not None and hit[0] is pose:
            return hit[1]
        e = np.eye(3) * AFFINE_STEP_M
        probe = self.exact_rect_to_world(k, pose, np.vstack([np.zeros(3), e, -e]))
        A = (probe[1:4] - probe[4:7]).T / (2 * AFFINE_STEP_M)
        fit = (A, probe[0], np.linalg.inv(A))          # the camera centre maps exactly
        if len(self._affines) > 8:
            self._affines.clear()
        self._affines[key] = (pose, fit)
        return fit

    def rect_to_world(self, k: int, pose, points_rect) -> np.ndarray:
        """(N, 3) rectified camera points of pair k -> world (see _affine)."""
        A, t, _ = self._affine(k, pose)
        world = check_shape(points_rect, ["N", 3], "points_rect") @ A.T + t
        world[:, 2] += _curvature_m(world, t)
        return world

    def world_to_rect(self, k: int, pose, points_world) -> np.ndarray:
        """(N, 3) world points -> pair k's rectified camera frame (see _affine)."""
        _, t, A_inv = self._affine(k, pose)
        flat = np.array(points_world, dtype=np.float64).reshape(-1, 3)
        flat[:, 2] -= _curvature_m(flat, t)
        return (flat - t) @ A_inv.T

    def ground_view(self, k: int, pose, shape, camera_world) -> GroundView:
        """Pair k's left rectified image (H, W) as a view pyramid in world."""
        r = self.rect[k]
        return GroundView.from_pinhole(camera_world, lambda p: self.rect_to_world(k, pose, p),
                                       r.focal_px, r.cx_px, r.cy_px, shape)

    def _along_rect(self, k: int, pose, reach_m: float = 500.0) -> np.ndarray | None:
        """(K, 3) the plan chords of the design conductors whose span passes
        within ``reach_m`` (plan) of pair k's camera, as directions in its
        rectified frame, for the line reconstructor's direction prior; None
        without design conductors or none near."""
        spans, dirs = self._design_dirs
        if not len(dirs):
            return None
        cam = self.rect_to_world(k, pose, np.zeros((1, 3)))[0]
        near = shapely.distance(self._design_lines, shapely.Point(cam[0], cam[1])) <= reach_m
        if not near.any():
            return None
        ends = np.vstack([cam, cam[None, :] + 10.0 * np.column_stack([dirs[near], np.zeros(int(near.sum()))])])
        rect = self.world_to_rect(k, pose, ends)
        along = rect[1:] - rect[0]
        return along / np.linalg.norm(along, axis=1, keepdims=True)

    def _up_rect(self, k: int, pose) -> np.ndarray:
        up_body = geom.ned_to_body(pose.q_body_to_ned, np.array([[0.0, 0.0, -1.0]]))
        R = geom.invert_transform(self.rect[k].T_imu_rect)[:3, :3]
        return R @ up_body[0]

    # -- the chain -------------------------------------------------------------
    def perceive(self, fs: FrameSet) -> Perceived:
        """Points for the engine. Raises ClearanceError for an unusable frame set."""
        if fs.degraded:
            raise ClearanceError(fs.degraded)
        if fs.images is None:
            raise ClearanceError("frame set has no images loaded")
        t = {s: 0.0 for s in STAGES}
        rectified = self._rectify_pairs(fs, t)
        # The ground segmentation needs only the rectified ground image: it
        # runs on its own thread while the conductors are found.
        segmented = self._segment(rectified[self.config.ground_pair][0])
        lines = self._conductors(fs, rectified, t)
        ground = self._ground_evidence(fs, rectified, lines, t, segmented)
        t0 = time.perf_counter()
        # Every matched ray proves free space up to its end.
        cond = lines["cond"]
        obs = observe_columns(cond, ground["camera"], ground["rays"], self.config.column) if len(cond) else None
        t["observability"] += time.perf_counter() - t0
        self.budgets.update(int(fs.frame_ts_ns), t)    # the judge's stage is timed by the runner
        rays, measures = ground["rays"], ground["measures"]
        return Perceived(
            frame_ts=int(fs.frame_ts_ns), conductor_points_world=cond,
            conductor_id=lines["cond_id"], ground_points_world=ground["cells"],
            ground_labels=ground["labels"],
            observed_depth_m=obs.depth_m if obs is not None else np.zeros(0),
            column_reaches_surface=obs.reaches_surface if obs is not None else np.zeros(0, bool),
            camera_world=ground["camera"], timings_s=t, lines_seen=lines["lines_seen"],
            lines_not_measured=lines["not_measured"],
            guidance_points_world=lines["guide"], ground_view=ground["view"],
            ray_ends_world=rays[measures], ray_labels=ground["end_labels"],
            unmeasured_points_world=np.vstack([rays[~measures], ground["sparse"]]),
            free_depth_m=obs.free_depth_m if obs is not None else np.zeros(0),
            leaning_points_world=ground["edge_cells"], leaning_labels=ground["edge_labels"],
            design_offset_m=float(lines["design_offset_m"]),
            side_points_world=None if ground["side"] is None else ground["side"][0],
            side_labels=None if ground["side"] is None else ground["side"][1])

    def _rectify_pairs(self, fs: FrameSet, t: dict) -> dict:
        """{pair: (left, right)} rectified, the pairs side by side (_map2);
        StereoPairError for a blank or swapped pair (the first in pair order)."""
        ks = sorted({*self.config.line_pairs, self.config.ground_pair})
        for k in ks:
            if fs.images[2 * k] is None or fs.images[2 * k + 1] is None or self._pose(fs, k) is None:
                raise ClearanceError(f"pair {k}: missing image or pose")

        def one(k):
            pair = self.rect[k].rectify(_bgr(fs.images[2 * k]), _bgr(fs.images[2 * k + 1]))
            return pair, pair_problem(*pair)

        t0 = time.perf_counter()
        done = self._map2(one, [(k,) for k in ks])
        t["rectify"] += time.perf_counter() - t0
        for k, (_, problem) in zip(ks, done):
            if problem is not None:
                raise StereoPairError(f"stereo pair: {problem} (pair {k}, cam{2 * k}/cam{2 * k + 1})")
        return {k: pair for k, (pair, _) in zip(ks, done)}

    def _conductors(self, fs: FrameSet, rectified: dict, t: dict) -> dict:
        """The conductor points (world) that measure, their design conductor
        ids, the coarse ones that only steer, lines seen, the detector's
        probability per pair and the design offset (fused across frame sets)."""
        cfg = self.config
        t0 = time.perf_counter()
        search = {k: self._search_rows(fs, k, rectified[k][0].shape[:2]) for k in cfg.line_pairs}
        detected = self._detect_lines({k: rectified[k] for k in cfg.line_pairs}, search)
        for k in cfg.line_pairs:
            self._prev_rows[k] = np.asarray(detected[k][0][1]).any(axis=1)
        t["line_detection"] += time.perf_counter() - t0
        cond_world, cond_ids, lines_seen, line_prob, guide_world, not_measured = [], [], 0, {}, [], []
        dz_m = []
        design_offset_m = math.nan
        for k in cfg.line_pairs:
            lr, rr = rectified[k]
            (prob_l, cl_l), (prob_r, cl_r) = detected[k]
            line_prob[k] = prob_l
            t0 = time.perf_counter()
            sig = (cfg.profile_centre_px, cfg.profile_surround_px)
            prof_l, prof_r = self._both(cross_profile, (lr, cl_l, *sig), (rr, cl_r, *sig))
            pose = self._pose(fs, k)
            pts, line_id, keep, coarse = reconstruct_lines(
                self.line3d, self.rect[k], self._up_rect(k, pose), (cl_l, cl_r),
                (prof_l, prof_r), (prob_l, prob_r), cfg.conductor_step_m, cfg.min_line_points,
                cfg.max_line_sigma_m, along_rect=self._along_rect(k, pose) if self._line_along else None,
                fits=self._line_fits)
            t["line_3d"] += time.perf_counter() - t0
            ok = fine = None
            if keep.any():
                world = self.rect_to_world(k, pose, pts[keep])
                match = self.match_design(world)
                design_offset_m = np.fmin(design_offset_m, self.design_offset_m(world, line_id[keep]))
                ok = self.plausible_lines(match, line_id[keep], world)
                fine = ok & ~coarse[keep]
                if ok.any():
                    # coarse lines (metres off in depth) steer the UAV; they do not measure
                    cond_world.append(world[fine])
                    cond_ids.append(match.conductor_id[fine])
                    dz_m.append(match.dz_m[fine])
                    guide_world.append(world[ok & coarse[keep]])
                    lines_seen += len(np.unique(line_id[keep][ok]))
            why = not_measured_reason(cl_l, cl_r, keep, ok, fine)
            if why is not None:
                not_measured.append(why)
        cond = np.vstack(cond_world) if cond_world else np.empty((0, 3))
        cond_id = np.concatenate(cond_ids) if cond_ids else np.empty(0, dtype=object)
        dz_m = np.concatenate(dz_m) if dz_m else np.empty(0)
        dz_m = dz_m[np.isfinite(dz_m)]
        self._design_dz_m = float(np.median(dz_m)) if len(dz_m) else None
        t0 = time.perf_counter()
        cond, _ = self.fusion.fuse(int(fs.frame_ts_ns), cond, cond_id)
        t["line_3d"] += time.perf_counter() - t0
        guide = np.vstack([cond, *guide_world]) if sum(len(g) for g in guide_world) else None
        return {"cond": cond, "cond_id": cond_id, "lines_seen": lines_seen, "line_prob": line_prob,
                "guide": guide, "design_offset_m": design_offset_m, "not_measured": tuple(not_measured)}

    def _ground_evidence(self, fs: FrameSet, rectified: dict, lines: dict, t: dict, segmented) -> dict:
        """The ground pair's evidence in the world frame: every matched ray
        (``rays``, ``measures`` where it measures a height), the judge's cells
        and their labels, cells too sparse to measure, the edge (leaning)
        cells, the camera centre and the view. ``segmented``: the future of
        the ground image's classes (_segment)."""
        cfg = self.config
        k = cfg.ground_pair
        pose = self._pose(fs, k)
        lr, rr = rectified[k]
        cond, line_prob = lines["cond"], lines["line_prob"]
        classes, t["segmentation"] = segmented.result()
        t0 = time.perf_counter()
        roi = self.plumb_line_roi(k, pose, cond, lr.shape[:2])
        lines_px = None
        if k in line_prob:
            m = cfg.line_mask_margin_px
            lines_px = cv2.dilate((np.asarray(line_prob[k]) > 0.25).astype(np.uint8),
                                  np.ones((2 * m + 1, 2 * m + 1), np.uint8)) > 0
            roi &= ~lines_px
        # The side band (every side_band_every-th frame set): the rest of the
        # image but the conductors, matched together with the bands (one
        # match of the whole image costs less than the two apart).
        side_roi = None
        if self._side_due():
            side_roi = ~roi if lines_px is None else ~(roi | lines_px)
        if roi.any() or (side_roi is not None and side_roi.any()):
            g_rect, g_cls, g_measures, in_side = self._ground(k, lr, rr, classes, roi, side_roi)
        else:
            g_rect, g_cls, g_measures = np.empty((0, 3)), np.empty(0, dtype=np.uint8), np.empty(0, bool)
            in_side = np.zeros(0, bool)
        side = None
        if side_roi is not None:
            side = self._side_band(k, pose, g_rect[in_side], g_cls[in_side], g_measures[in_side])
            g_rect, g_cls, g_measures = g_rect[~in_side], g_cls[~in_side], g_measures[~in_side]
        ok = np.isfinite(g_rect).all(axis=1) & (g_cls < 5)      # 255: sky / none
        rays = self.rect_to_world(k, pose, g_rect[ok]) if ok.any() else np.empty((0, 3))
        camera = self.rect_to_world(k, pose, np.zeros((1, 3)))[0]
        g_rect, g_cls, g_measures = g_rect[ok], g_cls[ok], g_measures[ok]
        if cfg.water_bank_m > 0 and np.any(g_cls == RIVER_CLASS):
            rays, kept, moved = water_from_banks(rays, g_cls, g_measures, camera, cfg.water_bank_m)
            g_rect = g_rect.copy()
            if moved.any():
                g_rect[moved] = self.world_to_rect(k, pose, rays[moved])
            rays, g_rect, g_cls, g_measures = rays[kept], g_rect[kept], g_cls[kept], g_measures[kept]
        # Every ray proves what it saw; only those off a depth edge measure a
        # height (the judge's cells, the seen-in-part evidence).
        measures = g_measures
        ends, end_labels = rays[measures], g_cls[measures].astype(np.int64)
        cells, labels, sparse = reduce_cells(ends, end_labels, cfg.ground_cell_m, cfg.ground_cell_min_points,
                                             trim=cfg.ground_cell_trim)
        view = self.ground_view(k, pose, lr.shape[:2], camera)
        # A cell collects the rays whose noisy depth puts them over it; by
        # the view's edge the rays from beyond are missing, so its height leans.
        inner = view.vertical_in_view(cells, cfg.ground_edge_reach_m)
        if inner.any():
            r = self.rect[k]
            stride = cfg.ground_options.get("stride_px", 1) / cfg.ground_scale
            inner[inner] = rays_on_both_sides(
                self.world_to_rect(k, pose, cells[inner]), self._up_rect(k, pose), g_rect[measures],
                (r.focal_px, r.cx_px, r.cy_px), lr.shape[:2], cfg.ground_edge_reach_m,
                cfg.ground_edge_sigma_m, cfg.ground_edge_imbalance, grid_px=max(1, math.ceil(stride)))
        t["ground_3d"] += time.perf_counter() - t0
        return {"rays": rays, "measures": measures, "end_labels": end_labels, "cells": cells[inner],
                "labels": labels[inner], "sparse": sparse, "edge_cells": cells[~inner],
                "edge_labels": labels[~inner], "camera": camera, "view": view, "side": side}

    def _side_due(self) -> bool:
        """Whether this frame set matches the side band (the first, then every side_band_every-th)."""
        every = self.config.side_band_every
        if every <= 0:
            return False
        since = self._since_side
        if since is None or since + 1 >= every:
            self._since_side = 0
            return True
        self._since_side = since + 1
        return False

    def _side_band(self, k, pose, g_rect, g_cls, g_measures) -> tuple[np.ndarray, np.ndarray]:
        """The side evidence ((S, 3) world cells, (S,) labels) from the points
        matched outside the plumb-line bands and the conductors (rectified
        frame, classes, measures-a-height flags): reduced to cells, kept out
        to side_band_m beyond each span's outermost conductor."""
        cfg = self.config
        ok = np.isfinite(g_rect).all(axis=1) & (g_cls < 5) & g_measures
        if not ok.any():
            return np.empty((0, 3)), np.empty(0, dtype=np.int64)
        ends = self.rect_to_world(k, pose, g_rect[ok])
        cells, labels, _ = reduce_cells(ends, g_cls[ok].astype(np.int64), cfg.ground_cell_m,
                                        cfg.ground_cell_min_points, trim=cfg.ground_cell_trim)
        if not len(cells):
            return cells, labels
        loc = self.corridor.locate(cells)
        reach = np.array([self._outer_offset_m.get(sp, -np.inf) for sp in loc.span_id]) + cfg.side_band_m
        keep = np.abs(np.asarray(loc.lateral_m, dtype=np.float64)) <= reach     # NaN lateral: off the line
        return cells[keep], labels[keep]

    def _ground(self, k, left, right, classes, roi, side_roi=None):
        """Ground points (rectified camera frame), classes, measures-a-height
        flags and whether each lies in ``side_roi`` (all False without one),
        matched at ground_scale in ``roi`` and ``side_roi`` together."""
        sc = self.config.ground_scale
        calib = self.rect[k]
        if side_roi is not None:
            roi = roi | side_roi
        if sc != 1.0:
            h, w = left.shape[:2]
            size = (max(1, round(w * sc)), max(1, round(h * sc)))
            left = cv2.resize(left, size, interpolation=cv2.INTER_AREA)
            right = cv2.resize(right, size, interpolation=cv2.INTER_AREA)
            classes = cv2.resize(classes, size, interpolation=cv2.INTER_NEAREST)
            roi, side_roi = (None if m is None else
                             cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
                             for m in (roi, side_roi))
            sx, sy = size[0] / w, size[1] / h
            # Pixel centres scale about -0.5 (cv2.resize's convention).
            calib = _Pinhole(calib.focal_px * sx, (calib.cx_px + 0.5) * sx - 0.5,
                             (calib.cy_px + 0.5) * sy - 0.5, calib.baseline_m)
        if self._ground_flags:
            pts, cls, measures = self.ground3d.reconstruct(left, right, classes, calib, roi=roi, flags=True)
        else:
            if self._ground_roi:
                pts, cls = self.ground3d.reconstruct(left, right, classes, calib, roi=roi)
            else:
                # the whole image: the plumb-line bands only narrow what is matched
                pts, cls = self.ground3d.reconstruct(left, right, classes, calib)
            measures = np.ones(len(pts), bool)
        return pts, cls, measures, _in_mask(pts, calib, side_roi)

    def plumb_line_roi(self, k: int, pose, cond_world: np.ndarray, shape) -> np.ndarray:
        """(H, W) bool: bands around the conductors' plumb lines in pair k's left image."""
        h, w = shape
        roi = np.zeros((h, w), dtype=bool)
        if len(cond_world) == 0:
            return roi
        step = max(1, len(cond_world) // 400)
        tops = cond_world[::step]
        drops = np.arange(0.0, self.config.roi_drop_m + 1e-9, 0.5)
        column = (tops[:, None, :] - drops[None, :, None] * np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
        rect = self.world_to_rect(k, pose, column).reshape(len(tops), len(drops), 3)
        r = self.rect[k]
        front = rect[..., 2] > 0.5
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([r.focal_px * rect[..., 0] / rect[..., 2] + r.cx_px,
                           r.focal_px * rect[..., 1] / rect[..., 2] + r.cy_px], axis=-1)
        # One polyline per plumb line, drawn roi_half_width_px wide: a 0.5 m
        # drop step projects tens of rows apart at survey range, so marking
        # the samples alone would leave the band mostly gaps.
        far = 4.0 * max(h, w)          # keeps cv2's integer coordinates in range
        polys = [np.round(np.clip(uv[i][front[i]], -far, far)).astype(np.int32)
                 for i in range(len(tops)) if front[i].sum() >= 2]
        mask = np.zeros((h, w), np.uint8)
        cv2.polylines(mask, polys, False, 1, thickness=2 * int(self.config.roi_half_width_px) + 1)
        return mask > 0

    def design_offset_m(self, points_world: np.ndarray, line_id: np.ndarray) -> float:
        """Plan distance (m) of the nearest reconstructed line from the design
        conductors: each line's median over its points of the distance to the
        nearest conductor's plan chord, on any span (NaN without conductors).
        The corridor check (onboard.run) reads a distance beyond the
        plausibility gate on every line as a corridor that does not match."""
        if self._conductor_chords is None or len(points_world) == 0:
            return math.nan
        d = shapely.distance(self._conductor_chords, shapely.points(points_world[:, :2]))
        return float(min(np.median(d[line_id == lid]) for lid in np.unique(line_id)))

    def match_design(self, points_world: np.ndarray) -> "DesignMatch":
        """Each point against the corridor's design conductors of its span (one
        locate): plan distance to each, vertical distance to the nearest in
        plan, height above the nearest in height of those near in plan, and
        the id of the nearest in 3D within ``conductor_match_m`` (else None)."""
        n = len(points_world)
        conductors = self.corridor.conductors
        match = DesignMatch(np.full((n, len(conductors)), np.inf), np.full(n, np.inf),
                            np.full(n, None, dtype=object), np.full(n, np.nan), np.full(n, np.nan))
        if n == 0 or not conductors:
            return match
        where = self.corridor.locate(points_world)
        match.chainage_m[:] = where.chainage_m
        best_plan, best_3d, best_dz = np.full(n, np.inf), np.full(n, np.inf), np.full(n, np.inf)
        for k, c in enumerate(conductors):
            idx = np.flatnonzero(where.span_id == c.span_id)
            if idx.size == 0:
                continue
            design = c.points_world(where.chainage_m[idx])
            delta = design - points_world[idx]
            plan = np.hypot(delta[:, 0], delta[:, 1])
            nearer = np.isfinite(plan) & (plan < best_plan[idx])
            best_plan[idx[nearer]] = plan[nearer]
            match.vertical_m[idx[nearer]] = np.abs(delta[nearer, 2])
            stacked = (plan <= self.config.line_plan_gate_m) & (np.abs(delta[:, 2]) < best_dz[idx])
            best_dz[idx[stacked]] = np.abs(delta[stacked, 2])
            match.dz_m[idx[stacked]] = -delta[stacked, 2]
            match.plan_by_conductor_m[idx, k] = np.where(np.isfinite(plan), plan, np.inf)
            d3 = np.linalg.norm(delta, axis=1)
            closer = np.isfinite(d3) & (d3 < best_3d[idx]) & (d3 <= self.config.conductor_match_m)
            best_3d[idx[closer]] = d3[closer]
            match.conductor_id[idx[closer]] = c.id
        return match

    def plausible_lines(self, match: "DesignMatch", line_id: np.ndarray,
                        points_world: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: points of the lines that lie where the corridor has conductors.

        A line whose median plan distance to every design conductor exceeds
        ``line_plan_gate_m`` (or that sits more than ``line_vertical_gate_m``
        off it vertically) is a wrong pairing (a curve found in one view only
        matched to another one), not a conductor: towers fix a conductor's
        plan position to wind swing, while its sag may differ from the design
        by metres. With ``points_world`` (N, 3) a line must also run along
        the design conductor nearest it in plan: towers fix the plan
        direction too, up to ``line_direction_allowance_deg``, plus 3 sigma
        of the fragment's own direction (depth sigma ``max_line_sigma_m``,
        the most a measured line has, at both ends of its plan length). A
        line across it has a depth error growing along it (a centre biased
        in one view on part of the curve). Without design conductors every
        line is kept."""
        keep = np.ones(len(line_id), dtype=bool)
        if not self.corridor.conductors:
            return keep
        cfg = self.config
        plan_m = match.plan_m
        for lid in np.unique(line_id):
            sel = line_id == lid
            if not (np.median(plan_m[sel]) <= cfg.line_plan_gate_m
                    and np.median(match.vertical_m[sel]) <= cfg.line_vertical_gate_m):
                keep[sel] = False
            elif points_world is not None and sel.sum() >= 2:
                angle_deg, length_m = design_angle(self.corridor, points_world[sel],
                                                 match.plan_by_conductor_m[sel],
                                                 match.chainage_m[sel])
                sigma_dir_deg = math.degrees(math.atan2(math.sqrt(2.0) * cfg.max_line_sigma_m,
                                                        max(length_m, 1e-6)))
                if angle_deg > cfg.line_direction_allowance_deg + 3.0 * sigma_dir_deg:
                    keep[sel] = False
        return keep


RIVER_CLASS = GROUND_CLASSES.index("river")
WATER_BIN_M = 1.0                     # plan bins of the bank level


def water_from_banks(rays_world: np.ndarray, classes: np.ndarray, measures: np.ndarray, camera_world: np.ndarray,
                     reach_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Water's surface from its banks: ``(rays, kept, moved)``.

    Stereo on water matches reflections and glints as often as the surface,
    and a reflection lies below it: its depth would read the clearance long
    and prove free space through the water. So no water ray end is trusted
    below the bank: the bank level at a water end is the lowest of the
    medians of the measuring non-water ends in the 1 m plan bins within
    ``reach_m`` (banks rise from the water's edge; the median, not the
    lowest end, so matching noise does not pull it down). A water end below
    it is moved up its ray to that level (the ray hits the surface there at
    the lowest; a higher surface only shortens the clearance); one above it
    stays. Water ends with no bank within reach are dropped (``kept``
    False): nothing proves where that surface is, so its columns stay
    unverified. ``moved``: the ends moved. Inputs (N, 3) world, (N,) class
    codes, (N,) bool, (3,) world."""
    n = len(rays_world)
    water = np.asarray(classes) == RIVER_CLASS
    kept, moved = np.ones(n, bool), np.zeros(n, bool)
    out = np.array(rays_world, dtype=np.float64, copy=True)
    if not water.any():
        return out, kept, moved
    bank = ~water & np.asarray(measures, bool) & np.isfinite(out).all(axis=1)
    level = np.full(int(water.sum()), np.inf)
    if bank.any():
        b_ij = np.floor(out[bank, :2] / WATER_BIN_M).astype(np.int64)
        keys, inv = np.unique(b_ij, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        z = out[bank, 2]
        order = np.lexsort((z, inv))
        starts = np.searchsorted(inv[order], np.arange(len(keys)))
        counts = np.bincount(inv, minlength=len(keys))
        med = z[order][starts + (counts - 1) // 2]                     # each bin's (lower) median
        w_ij = np.floor(out[water, :2] / WATER_BIN_M).astype(np.int64)
        r = int(math.ceil(reach_m / WATER_BIN_M))
        lo = np.minimum(keys.min(axis=0), w_ij.min(axis=0)) - r
        hi = np.maximum(keys.max(axis=0), w_ij.max(axis=0)) + r
        if np.prod(hi - lo + 1, dtype=np.float64) <= 4e6:              # a view's footprint: a few 100 m
            grid = np.full(tuple((hi - lo + 1).tolist()), np.inf, np.float32)
            grid[keys[:, 0] - lo[0], keys[:, 1] - lo[1]] = med
            disk = (np.hypot(*np.mgrid[-r:r + 1, -r:r + 1]) * WATER_BIN_M <= reach_m).astype(np.uint8)
            low_grid = cv2.erode(grid, disk, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
            level = low_grid[w_ij[:, 0] - lo[0], w_ij[:, 1] - lo[1]].astype(np.float64)
    idx = np.flatnonzero(water)
    known = np.isfinite(level)
    kept[idx[~known]] = False
    low = known & (out[idx, 2] < level)
    if low.any():
        i = idx[low]
        drop = camera_world[2] - out[i, 2]
        t = np.clip((camera_world[2] - level[low]) / np.where(drop > 0, drop, np.inf), 0.0, 1.0)
        out[i] = camera_world + t[:, None] * (out[i] - camera_world)
        moved[i] = True
    return out, kept, moved


def _in_mask(points_rect: np.ndarray, calib, mask: np.ndarray | None) -> np.ndarray:
    """(N,) bool: whether each rectified point's pixel (its projection,
    rounded: matched points are triangulated from pixel centres) is in
    ``mask`` (H, W); all False without a mask."""
    out = np.zeros(len(points_rect), bool)
    if mask is None or not len(points_rect):
        return out
    u, v, _ = _project(points_rect, calib.focal_px, calib.cx_px, calib.cy_px, mask.shape)
    u, v = np.rint(u), np.rint(v)
    h, w = mask.shape
    ok = (points_rect[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)      # NaN compares False
    out[ok] = mask[v[ok].astype(np.intp), u[ok].astype(np.intp)]
    return out


def _project(points_rect: np.ndarray, focal_px: float, cx_px: float, cy_px: float, shape):
    """``(u, v, inside)``: the pinhole pixel coordinates (float, NaN or inf
    where undefined) of rectified points (..., 3), and whether each lies in
    front of the camera and inside an image of ``shape`` (H, W[, ...])."""
    h, w = shape[:2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = focal_px * points_rect[..., 0] / points_rect[..., 2] + cx_px
        v = focal_px * points_rect[..., 1] / points_rect[..., 2] + cy_px
    inside = (points_rect[..., 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return u, v, inside


def _widen_rows(rows: np.ndarray, margin: int) -> np.ndarray:
    """(H,) bool ``rows`` widened by ``margin`` rows each way (a running count
    over a (2 margin + 1)-row window)."""
    if margin <= 0 or not rows.any():
        return rows
    c = np.concatenate([[0], np.cumsum(rows)])
    i = np.arange(rows.size)
    return c[np.minimum(i + margin + 1, rows.size)] - c[np.maximum(i - margin, 0)] > 0


def _curvature_m(points_world: np.ndarray, origin_world: np.ndarray) -> np.ndarray:
    """(N,) m: how far the ellipsoid falls below the tangent plane at
    ``origin_world`` at each point's plan distance (d^2 / 2R): the part of
    the exact rect -> world chain an affine map leaves out."""
    d2 = (points_world[:, 0] - origin_world[0]) ** 2 + (points_world[:, 1] - origin_world[1]) ** 2
    return d2 / (2.0 * EARTH_RADIUS_M)


def _outer_offsets(corridor) -> dict:
    """{span_id: m} the largest plan offset of a conductor from its span's axis."""
    out: dict = {}
    for c in corridor.conductors:
        off = max(abs(float(c.attach_from[0])), abs(float(c.attach_to[0])))
        out[c.span_id] = max(out.get(c.span_id, 0.0), off)
    return out


def design_directions(corridor) -> tuple[list, np.ndarray]:
    """(the span of each, (C, 2) unit plan chord of each design conductor),
    one row per distinct direction of a span (conductors of one span differ
    only by their attachment offsets: a few hundredths of a degree)."""
    spans, dirs = [], []
    by_span: dict[str, list[np.ndarray]] = {}
    for c in corridor.conductors:
        ends = c.points_world(np.array([0.0, c.span_length_m]))[:, :2]
        d = ends[1] - ends[0]
        n = float(np.linalg.norm(d))
        if not (n > 0 and np.isfinite(n)):
            continue
        d = d / n
        seen = by_span.setdefault(c.span_id, [])
        if any(float(abs(d @ e)) > math.cos(math.radians(0.1)) for e in seen):
            continue
        seen.append(d)
        spans.append(corridor.span(c.span_id))
        dirs.append(d)
    return spans, np.array(dirs, dtype=np.float64).reshape(-1, 2)


def design_angle(corridor, points_world: np.ndarray, plan_by_conductor_m: np.ndarray,
                 chainage_m: np.ndarray) -> tuple[float, float]:
    """Plan angle (deg) between one line's points (K, 3) and the design
    conductor nearest them in plan (median over the points; both from
    Pipeline.match_design), and the points' plan length (m)."""
    xy = points_world[:, :2] - points_world[:, :2].mean(axis=0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    u = vecs[:, -1]
    length_m = float(np.ptp(xy @ u))
    if plan_by_conductor_m.shape[1] == 0:
        return 0.0, length_m
    median_m = np.median(plan_by_conductor_m, axis=0)
    k = int(np.argmin(median_m))
    ch = chainage_m[np.isfinite(plan_by_conductor_m[:, k])]
    if not np.isfinite(median_m[k]) or ch.size < 2:
        return 0.0, length_m
    mid = 0.5 * (float(np.min(ch)) + float(np.max(ch)))
    # the design direction over at least 1 m of span
    half = max(0.5 * (float(np.max(ch)) - float(np.min(ch))), 0.5)
    ends = corridor.conductors[k].points_world(np.array([mid - half, mid + half]))
    v = ends[1, :2] - ends[0, :2]
    nv = float(np.linalg.norm(v))
    angle_deg = math.degrees(math.acos(min(1.0, abs(float(u @ v)) / nv))) if nv > 0 else 0.0
    return angle_deg, length_m


def cross_profile(image: np.ndarray, centreline: np.ndarray, centre_px: float = PROFILE_CENTRE_PX,
                  surround_px: float = PROFILE_SURROUND_PX, band_px: int = 3, tile_px: int = 64
                  ) -> np.ndarray:
    """(H, W) float32 in [0, 1]: the conductors' own cross-profile in the image,
    within ``band_px`` of the detected centrelines, for the sub-pixel centre.

    A detector's probability map is a drawn band whose centre is the
    detector's fitted curve; the image itself holds where the line is. A
    difference of Gaussians (sigma ``centre_px`` minus ``surround_px``)
    peaks on a line a few pixels wide; its sign is taken from the centreline pixels (dark against
    sky, dark or bright against ground). Measured on rendered survey and
    published frames, it brings the fitted conductors from 0.7-1.5 m to
    0.11-0.21 m (median) of the truth.

    Only the ``tile_px`` tiles the band touches are filtered (runs of
    adjacent tiles as one crop, with a margin of at least the wider blur's
    kernel radius, so the values are those of filtering the whole image: a
    few lines cover a fraction of the frame). The margin is a multiple of
    16 px, so a crop's rows start where the whole image's SIMD lanes do and
    the values are bit-identical (a 12 px margin differs by ~1e-7)."""
    c = np.ascontiguousarray(np.asarray(centreline, dtype=bool))
    h, w = c.shape
    pts = cv2.findNonZero(c.view(np.uint8))
    if pts is None:
        return np.zeros(c.shape, np.float32)
    pts = pts.reshape(-1, 2)
    xs, ys = pts[:, 0], pts[:, 1]
    t = max(int(tile_px), 2 * band_px + 1)
    act = np.zeros(((h + t - 1) // t, (w + t - 1) // t), bool)
    for d in (-band_px, band_px):           # a band pixel's tile is between these
        for e in (-band_px, band_px):
            act[np.clip(ys + d, 0, h - 1) // t, np.clip(xs + e, 0, w - 1) // t] = True
    margin = 16 * math.ceil(4 * surround_px / 16)     # cv2's float kernel: radius 4 sigma
    dog = np.zeros((h, w), np.float32)
    runs = []
    for ty in np.flatnonzero(act.any(axis=1)):
        row = np.concatenate([[False], act[ty], [False]])
        edges = np.flatnonzero(row[1:] != row[:-1])
        for a, b in zip(edges[::2], edges[1::2]):
            y0, y1, x0, x1 = ty * t, min((ty + 1) * t, h), a * t, min(b * t, w)
            cy0, cy1 = max(y0 - margin, 0), min(y1 + margin, h)
            cx0, cx1 = max(x0 - margin, 0), min(x1 + margin, w)
            crop = image[cy0:cy1, cx0:cx1]
            gray = crop if crop.ndim == 2 else cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)
            g = gray.astype(np.float32)
            d_ = cv2.GaussianBlur(g, (0, 0), surround_px) - cv2.GaussianBlur(g, (0, 0), centre_px)
            dog[y0:y1, x0:x1] = d_[y0 - cy0:y1 - cy0, x0 - cx0:x1 - cx0]
            runs.append((slice(y0, y1), slice(x0, x1)))
    sign = 1.0 if np.median(dog[ys, xs]) >= 0 else -1.0
    k = 2 * band_px + 1
    near = cv2.dilate(c.view(np.uint8), np.ones((k, k), np.uint8)) > 0
    out = np.zeros((h, w), np.float32)
    for sl in runs:
        out[sl] = np.where(near[sl], np.clip(sign * dog[sl], 0.0, None), 0.0)
    peak = max(float(out[sl].max()) for sl in runs)
    if peak > 0:
        for sl in runs:
            out[sl] /= peak
    return out


def _check_trim(trim: float) -> None:
    if not 0.0 <= trim <= 0.5:
        raise ClearanceError(f"PipelineConfig.ground_cell_trim must be in [0, 0.5], got {trim}")


def rays_on_both_sides(cells_rect: np.ndarray, up_rect: np.ndarray, rays_rect: np.ndarray,
                       pinhole: tuple[float, float, float], shape, reach_m: float, sigma_m: float,
                       max_imbalance: float, grid_px: int = 1, samples: int = 21) -> np.ndarray:
    """(K,) bool: whether the measuring rays reach each cell from both sides
    of its vertical about equally.

    A ray lands on the cell's vertical where its noisy depth puts it, so the
    rays a cell collects are those whose pixels image that vertical about
    the cell. The vertical is sampled from ``reach_m`` below the cell to as
    far above (``samples`` points, weighted by a Gaussian of ``sigma_m``),
    each sample is covered when a measuring ray lies in its ``grid_px``
    pixel cell (single gaps of the ray grid closed), and the cell passes
    when the weighted cover below and above differ by at most
    ``max_imbalance`` (outside the image counts as uncovered).

    cells_rect (K, 3) and rays_rect (R, 3): rectified camera frame, m;
    up_rect (3,): the world's up there; pinhole: (focal_px, cx_px, cy_px);
    shape: the image's (H, W)."""
    f, cx, cy = pinhole
    h, w = shape[:2]
    g = int(grid_px)
    cover = np.zeros((h // g + 1, w // g + 1), bool)

    def pixels(p):
        u, v, inside = _project(p, f, cx, cy, shape)
        return np.where(inside, u, 0).astype(np.int64) // g, np.where(inside, v, 0).astype(np.int64) // g, inside

    ru, rv, rin = pixels(rays_rect)
    cover[rv[rin], ru[rin]] = True
    # the rays form a grid of grid_px: close single gaps in it (not across the image's border)
    gap = np.zeros_like(cover)
    gap[1:-1, :] |= cover[:-2, :] & cover[2:, :]
    gap[:, 1:-1] |= cover[:, :-2] & cover[:, 2:]
    cover |= gap
    t = np.linspace(-reach_m, reach_m, int(samples))
    wt = np.exp(-0.5 * (t / sigma_m) ** 2)
    su, sv, sin = pixels(cells_rect[:, None, :] + t[None, :, None] * np.asarray(up_rect)[None, None, :])
    hit = sin & cover[sv, su]
    up, down = t > 0, t < 0
    above = (hit[:, up] * wt[up]).sum(axis=1) / wt[up].sum()
    below = (hit[:, down] * wt[down]).sum(axis=1) / wt[down].sum()
    return np.abs(above - below) <= max_imbalance


def reduce_cells(points_world: np.ndarray, labels: np.ndarray, cell_m: float, min_points: int,
                 trim: float = 0.25) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One point per plan cell of ``cell_m`` holding at least ``min_points``
    points: (K, 3) float64 and its label (K,) int64; then (S, 3) the median
    point of each sparser cell.

    A full cell's point is its median-height point (an actual measurement:
    its plan position and class stay its own) at the mean height of the
    points left when the share ``trim`` is cut from either end of the cell's
    height order (0.25: the interquartile mean; 0.5: the median's own
    height). The judge takes the highest cell near a plumb line, so every
    cell's noise reads high there; the interquartile mean of a handful of
    points scatters less than their median (RESULTS: MAE@r village s18
    0.164 -> 0.137 m, riverhill s8 0.144 -> 0.122 m). A sparse cell's median
    measures nothing, but it was seen: the caller hands it to the judge as
    unmeasured (a thin crown top seen by a few rays still hides what lies
    below it)."""
    pts = check_shape(points_world, ["N", 3], "points_world")
    _check_trim(trim)
    if len(pts) == 0:
        return np.empty((0, 3)), np.empty(0, dtype=np.int64), np.empty((0, 3))
    ij = np.floor(pts[:, :2] / cell_m).astype(np.int64)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    order = np.lexsort((pts[:, 2], key))
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[start, len(ks)])
    full = count >= min_points
    mid = order[start + count // 2]
    out = pts[mid[full]].copy()
    if trim < 0.5:
        z_sorted = pts[order, 2]
        z0 = float(z_sorted.min())                       # sums of small numbers
        csum = np.r_[0.0, np.cumsum(z_sorted - z0)]
        cut = np.floor(count * trim).astype(np.int64)
        lo, hi = (start + cut)[full], (start + count - cut)[full]
        out[:, 2] = z0 + (csum[hi] - csum[lo]) / (hi - lo)
    return out, np.asarray(labels)[mid[full]], pts[mid[~full]]


@dataclass(frozen=True)
class DesignMatch:
    """Reconstructed points against the design conductors (Pipeline.match_design).

    plan_by_conductor_m: (N, C) float64, m, plan distance to each of the
    corridor's C design conductors (inf where the point is off its span);
    plan_m / vertical_m: (N,) to the design conductor nearest in plan (inf
    off every span); dz_m: (N,) the point's height above the design
    conductor nearest in height of those within line_plan_gate_m in plan
    (conductors stacked on one tower share a plan line; NaN: none); conductor_id: (N,) object, the conductor nearest in 3D
    within conductor_match_m, else None; chainage_m: (N,) along the point's
    span (NaN off every span)."""

    plan_by_conductor_m: np.ndarray
    vertical_m: np.ndarray
    conductor_id: np.ndarray
    chainage_m: np.ndarray
    dz_m: np.ndarray

    @property
    def plan_m(self) -> np.ndarray:
        if self.plan_by_conductor_m.shape[1] == 0:
            return np.full(len(self.plan_by_conductor_m), np.inf)
        return self.plan_by_conductor_m.min(axis=1)


@dataclass(frozen=True)
class _Pinhole:
    """A rectified pair's pinhole model at another image scale."""

    focal_px: float
    cx_px: float
    cy_px: float
    baseline_m: float


def _bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    return image


def not_measured_reason(cl_left: np.ndarray, cl_right: np.ndarray, keep: np.ndarray,
                        ok: np.ndarray | None, fine: np.ndarray | None) -> str | None:
    """Why a pair whose left image shows a line measured nothing
    (records.LINE_NOT_MEASURED_REASONS), or None (no line seen, or measured).
    cl_left / cl_right: centreline masks; keep: the 3D points of lines long
    enough; ok / fine: of those, the plausible ones and the ones that measure."""
    if not np.any(cl_left) or (fine is not None and fine.any()):
        return None
    if not np.any(cl_right):
        return LINE_NOT_MEASURED_REASONS[0]
    if not np.any(keep):
        return LINE_NOT_MEASURED_REASONS[1]
    if ok is None or not ok.any():
        return LINE_NOT_MEASURED_REASONS[2]
    return LINE_NOT_MEASURED_REASONS[3]


def reconstruct_lines(line3d, calibration, up_rect, centrelines, profiles, bands, step_m: float,
                      min_points: int, max_sigma_m: float = math.inf, along_rect: np.ndarray | None = None,
                      fits: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Conductor points (rectified camera frame), line ids and the mask of
    lines with at least ``min_points`` points, from one pair's centrelines
    (left, right) with the cross-``profiles`` for sub-pixel centres, and
    which points are *coarse* (N,) bool: from the bands, or on a line whose
    depth uncertainty exceeds ``max_sigma_m``.

    When the profiles give no line the detector's ``bands`` are tried: a
    bundle seen end-on is two dark lines a few px apart, its DoG profile has
    two peaks and the sub-pixel centres scatter past the reconstructor's
    limit, while the band is one peak per bundle (measured on the published
    start frame: 76 -> 499 row crossings, 0 -> 2 lines). Band-centred lines
    are 0.7-1.5 m off (the reason for the profile, measured on rendered
    frames): good enough to steer by, with the design keep-out, not to
    measure a clearance from. ``along_rect``: the design conductors' plan
    directions for a reconstructor that takes ``along_cam`` (Pipeline._along_rect)."""
    cl_l, cl_r = centrelines
    pts, line_id, sigma = _reconstruct(line3d, cl_l, cl_r, calibration, *profiles, up_rect, step_m, along_rect, fits)
    keep = _big_lines(line_id, min_points)
    if not keep.any() and np.any(cl_l) and np.any(cl_r):
        pts, line_id, sigma = _reconstruct(line3d, cl_l, cl_r, calibration, *bands, up_rect, step_m, along_rect, fits)
        return pts, line_id, _big_lines(line_id, min_points), np.ones(len(pts), dtype=bool)
    return pts, line_id, keep, sigma > max_sigma_m


def _reconstruct(line3d, cl_l, cl_r, calibration, prob_l, prob_r, up_rect, step_m, along_rect=None,
                 fits=None):
    """Conductor points, line ids and each point's depth uncertainty (m,
    1 sigma: its line's median; NaN when the backend gives none) from the
    line reconstructor.

    With a rich result the points are sampled every ``step_m`` along each
    fitted catenary: triangulated rows scatter along the viewing ray, the
    fit averages that out."""
    if fits is None:        # a caller without the pipeline's once-only check
        fits = "lines" in bk.abilities_of(bk.LINE_RECONSTRUCTOR, line3d)
    if fits:
        extra = {} if along_rect is None else {"along_cam": along_rect}
        res = line3d.reconstruct_lines(cl_l, cl_r, calibration, prob_l, prob_r, up_rect, **extra)
        if res.lines:
            pts, ids, sig = [], [], []
            for ln in res.lines:
                n = max(2, int(np.floor(ln.length_m / step_m)) + 1)
                pts.append(ln.points_at(np.linspace(ln.s_min_m, ln.s_max_m, n)))
                ids.append(np.full(n, ln.line_id, dtype=np.int64))
                own = np.asarray(res.sigma_z_m)[np.asarray(res.line_id) == ln.line_id]
                sig.append(np.full(n, float(np.median(own)) if own.size else np.nan))
            return np.vstack(pts), np.concatenate(ids), np.concatenate(sig)
        return res.points_cam, res.line_id, np.asarray(res.sigma_z_m, dtype=np.float64)
    pts = check_shape(line3d.reconstruct(cl_l, cl_r, calibration), ["N", 3], "points_cam")
    return pts, np.zeros(len(pts), dtype=np.int64), np.full(len(pts), np.nan)


def _big_lines(line_id: np.ndarray, min_points: int) -> np.ndarray:
    if len(line_id) == 0:
        return np.zeros(0, dtype=bool)
    ids, counts = np.unique(line_id, return_counts=True)
    return np.isin(line_id, ids[counts >= min_points])


