r"""Power line detection metrics, pure numpy (no cv2: this is the core).

Boundary F-measure (BSDS500 protocol, Martin et al. 2004; Arbelaez et al.
2011), as the PLD-UAV authors score (Zhang et al., Remote Sensing 11(11):1342,
2019):

* ``nthresh`` thresholds ``t_k = k / (nthresh + 1)``, k = 1..nthresh (BSDS
  default 99); at each, the map ``pred >= t_k`` is thinned (:func:`thin`,
  MATLAB ``bwmorph(.., 'thin', inf)``) and matched one-to-one to the ground
  truth pixels within ``max_dist * diagonal`` px (BSDS default 0.0075);
* per image and threshold the counts ``cntP`` (matched prediction pixels),
  ``sumP`` (prediction pixels), ``cntR`` (matched ground-truth pixels),
  ``sumR`` (ground-truth pixels) are kept;
* **ODS**: the counts summed over the dataset, F at each threshold, best
  threshold; **OIS**: the best threshold of each image, its counts summed,
  F of the sums (``collect_eval_bdry.m``). BSDS additionally interpolates F
  between sampled thresholds; we take the max over the sampled ones.
* P = cntP / sumP (0 if sumP = 0), R = cntR / sumR, F = 2PR / (P + R)
  (0 if P + R = 0): an empty prediction has F = 0.

Matching (:func:`match_boundaries`). BSDS's ``correspondPixels`` solves a
min-cost assignment (CSA) whose outlier cost makes it, in effect, a maximum
cardinality matching that prefers short edges. We match **greedily by
distance**: candidate offsets within the tolerance are visited in increasing
length, and at each offset all pairs (p, p + o) with both ends still free are
matched at once (a translation is injective, so these pairs never conflict).
The result is a maximal matching (at least half the maximum in theory; on
PLD-UAV maps 98.5-99.8 % of the maximum). :func:`boundary_counts` then
completes it to a **maximum** matching with augmenting paths (Hopcroft-Karp,
``exact=True``, the default; validated against brute force in the tests),
so the counts are those of an exact maximum-cardinality assignment within
the tolerance, which BSDS's min-cost assignment approximates.

Salient-object metrics, as the published system reports them:

* **MaxF**: at 255 thresholds ``t = k/255``, k = 1..255, per-image precision and recall of
  ``pred >= t``, averaged over the images; ``F_beta = (1 + b2) P R / (b2 P +
  R)`` with ``b2 = beta^2 = 0.3``; the max over thresholds. With
  ``tolerance_px = 0`` it is the strict pixel definition; with a tolerance,
  a prediction pixel is correct when a ground-truth pixel lies within it and
  a ground-truth pixel is recalled when a prediction pixel does (no
  one-to-one constraint).
* **MAE**: mean |pred - gt| per image (gt in {0, 1}), averaged over images.
* **S-measure** (Fan et al., ICCV 2017, reference MATLAB
  ``StructureMeasure.m``): ``alpha S_o + (1 - alpha) S_r``, alpha = 0.5,
  clipped at 0; an all-background gt gives ``1 - mean(pred)``, an
  all-foreground gt ``mean(pred)``.

Arrays: ``pred`` (H, W) float in [0, 1] (a bool map counts as 0/1); ``gt``
(H, W) bool, True = power line pixel. Images of one dataset may differ in
size.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import ShapeError

BSDS_MAX_DIST = 0.0075     # of the image diagonal, BSDS500 default
BSDS_NTHRESH = 99
BETA2 = 0.3                # salient-object convention: precision weighted more
_EPS = float(np.finfo(np.float64).eps)


def _check_pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.ndim != 2 or gt.shape != pred.shape:
        raise ShapeError(f"pred {pred.shape} and gt {gt.shape} must be the same (H, W)")
    pred = pred.astype(np.float64)
    if pred.size and (np.nanmin(pred) < 0 or np.nanmax(pred) > 1 or np.isnan(pred).any()):
        raise ShapeError("pred must lie in [0, 1] without NaN")
    return pred, gt.astype(bool)


def max_dist_px(shape: tuple[int, int], max_dist: float = BSDS_MAX_DIST) -> float:
    """Matching tolerance in px: ``max_dist`` times the diagonal of (H, W)."""
    return float(max_dist * math.hypot(shape[0], shape[1]))


# -------------------------------------------------------------------------
# Thinning (MATLAB bwmorph 'thin': Lam, Lee & Suen 1992, two subiterations)
# -------------------------------------------------------------------------

def _thin_luts() -> tuple[np.ndarray, np.ndarray]:
    luts = (np.zeros(256, bool), np.zeros(256, bool))
    for code in range(256):
        # x1..x8 = E, NE, N, NW, W, SW, S, SE (bit i-1 of the code)
        x = [(code >> i) & 1 for i in range(8)] + [code & 1]     # x[8] = x1
        xh = sum(1 for k in range(4) if not x[2 * k] and (x[2 * k + 1] or x[2 * k + 2]))
        n1 = sum(1 for k in range(4) if x[2 * k] or x[2 * k + 1])
        n2 = sum(1 for k in range(4) if x[2 * k + 1] or x[2 * k + 2])
        if xh != 1 or not 2 <= min(n1, n2) <= 3:
            continue
        x1, x2, x3, x4, x5, x6, x7, x8 = x[:8]
        luts[0][code] = not ((x2 or x3 or not x8) and x1)
        luts[1][code] = not ((x6 or x7 or not x4) and x5)
    return luts


_THIN_LUTS = _thin_luts()
# (dy, dx) of x1..x8
_NEIGHBOURS = ((0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1), (1, 0), (1, 1))


def thin(mask: np.ndarray, max_iter: int = 1000, points=None) -> np.ndarray:
    """Thin a binary map to 1-px curves (MATLAB ``bwmorph(mask, 'thin', inf)``).

    Only the set pixels are visited (pixels are never added, so the list of
    candidates only shrinks): the cost grows with the drawn pixels, not with
    the image.

    :param mask: (H, W) bool.
    :param points: ``(ys, xs)`` of the set pixels of ``mask`` where the
        caller has them (the scan for them is most of the cost on a large,
        sparse map); None: found here.
    :returns: (H, W) bool, a subset of ``mask``.
    """
    mask = np.asarray(mask, bool)
    m = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), bool)
    m[1:-1, 1:-1] = mask
    if points is None:
        ys, xs = np.nonzero(m)
    else:
        ys, xs = (np.asarray(a, np.int64) + 1 for a in points)
    for _ in range(max_iter):
        changed = False
        for lut in _THIN_LUTS:
            if ys.size == 0:
                return m[1:-1, 1:-1].copy()
            code = np.zeros(ys.size, np.int32)
            for bit, (dy, dx) in enumerate(_NEIGHBOURS):
                code |= m[ys + dy, xs + dx].astype(np.int32) << bit
            delete = lut[code]
            if delete.any():
                m[ys[delete], xs[delete]] = False
                ys, xs = ys[~delete], xs[~delete]
                changed = True
        if not changed:
            break
    return m[1:-1, 1:-1].copy()


# -------------------------------------------------------------------------
# One-to-one matching within a tolerance
# -------------------------------------------------------------------------

def _offsets(radius: float) -> np.ndarray:
    r = int(math.floor(radius))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    d2 = dy * dy + dx * dx
    keep = d2 <= radius * radius
    order = np.argsort(d2[keep], kind="stable")
    return np.stack([dy[keep][order], dx[keep][order]], axis=1)


def match_boundaries(pred: np.ndarray, gt: np.ndarray, radius_px: float,
                     exact: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Match prediction pixels one-to-one to ground-truth pixels within a radius.

    :param pred: (H, W) bool, prediction pixels (already thinned).
    :param gt: (H, W) bool, ground-truth pixels.
    :param radius_px: float, px, the largest Euclidean distance of a match.
    :param exact: complete the greedy matching to a maximum one (slow in
        Python for large maps; for validation).
    :returns: ``(matched_pred, matched_gt)``, (H, W) bool each, with equal
        counts.
    """
    pred = np.asarray(pred, bool)
    gt = np.asarray(gt, bool)
    h, w = pred.shape
    py, px = np.nonzero(pred)
    gy, gx = np.nonzero(gt)
    gt_index = np.full((h, w), -1, np.int64)
    gt_index[gy, gx] = np.arange(gy.size)
    pred_to_gt = np.full(py.size, -1, np.int64)
    gt_used = np.zeros(gy.size, bool)
    offsets = _offsets(radius_px)
    if py.size and gy.size:
        for dy, dx in offsets:
            free = np.nonzero(pred_to_gt < 0)[0]
            if free.size == 0:
                break
            ty = py[free] + dy
            tx = px[free] + dx
            inside = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
            free, ty, tx = free[inside], ty[inside], tx[inside]
            j = gt_index[ty, tx]
            ok = j >= 0
            free, j = free[ok], j[ok]
            ok = ~gt_used[j]
            free, j = free[ok], j[ok]
            pred_to_gt[free] = j
            gt_used[j] = True
        if exact:
            pred_to_gt = _augment(py, px, gy, gx, gt_index, offsets, pred_to_gt)
            gt_used = np.zeros(gy.size, bool)
            gt_used[pred_to_gt[pred_to_gt >= 0]] = True
    matched_pred = np.zeros((h, w), bool)
    matched_pred[py[pred_to_gt >= 0], px[pred_to_gt >= 0]] = True
    matched_gt = np.zeros((h, w), bool)
    matched_gt[gy[gt_used], gx[gt_used]] = True
    return matched_pred, matched_gt


def _augment(py, px, gy, gx, gt_index, offsets, pred_to_gt):
    """Hopcroft-Karp from a given matching: a maximum cardinality matching."""
    h, w = gt_index.shape
    # candidate edges, vectorised per offset, then grouped by prediction pixel
    src, dst = [], []
    for dy, dx in offsets:
        ty, tx = py + dy, px + dx
        ok = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
        i = np.nonzero(ok)[0]
        j = gt_index[ty[ok], tx[ok]]
        keep = j >= 0
        src.append(i[keep])
        dst.append(j[keep])
    src = np.concatenate(src)
    dst = np.concatenate(dst)
    order = np.argsort(src, kind="stable")      # stable: nearest offsets first
    src, dst = src[order], dst[order]
    bounds = np.searchsorted(src, np.arange(py.size + 1)).tolist()
    flat = dst.tolist()
    adj = [flat[bounds[i]:bounds[i + 1]] for i in range(py.size)]
    match_p = pred_to_gt.tolist()
    match_g = [-1] * gy.size
    for i, j in enumerate(match_p):
        if j >= 0:
            match_g[j] = i
    inf = float("inf")
    while True:
        # BFS layers from the free prediction pixels
        dist = [inf] * len(adj)
        queue = [i for i in range(len(adj)) if match_p[i] < 0]
        for i in queue:
            dist[i] = 0
        found = False
        head = 0
        while head < len(queue):
            i = queue[head]
            head += 1
            for j in adj[i]:
                k = match_g[j]
                if k < 0:
                    found = True
                elif dist[k] == inf:
                    dist[k] = dist[i] + 1
                    queue.append(k)
        if not found:
            break

        # iterative DFS along the layers (augmenting paths can be long)
        ptr = [0] * len(adj)
        for root in range(len(adj)):
            if match_p[root] >= 0:
                continue
            stack = [root]
            while stack:
                i = stack[-1]
                if ptr[i] >= len(adj[i]):
                    dist[i] = inf          # dead end for this phase
                    stack.pop()
                    continue
                j = adj[i][ptr[i]]
                ptr[i] += 1
                k = match_g[j]
                if k < 0:
                    # flip the path: each stacked node takes the edge it tried last
                    for node in reversed(stack):
                        jj = adj[node][ptr[node] - 1]
                        match_p[node] = jj
                        match_g[jj] = node
                    stack = []
                elif dist[k] == dist[i] + 1:
                    stack.append(k)
    return np.asarray(match_p, np.int64)


# -------------------------------------------------------------------------
# BSDS boundary F-measure
# -------------------------------------------------------------------------

def bsds_thresholds(nthresh: int = BSDS_NTHRESH) -> np.ndarray:
    """(nthresh,) float64, ``k / (nthresh + 1)`` for k = 1..nthresh (BSDS)."""
    return np.arange(1, nthresh + 1, dtype=np.float64) / (nthresh + 1)


def boundary_counts(pred: np.ndarray, gt: np.ndarray, thresholds: np.ndarray | None = None,
                    max_dist: float = BSDS_MAX_DIST, thin_pred: bool = True,
                    exact: bool = True) -> np.ndarray:
    """BSDS counts of one image at each threshold.

    :param pred: (H, W) float in [0, 1] (or bool), boundary/line strength.
    :param gt: (H, W) bool, ground-truth line pixels.
    :param thresholds: (T,) float64; default :func:`bsds_thresholds`.
    :param max_dist: tolerance as a fraction of the image diagonal.
    :param thin_pred: thin ``pred >= t`` before matching, as BSDS does.
    :param exact: maximum matching (default); False = the greedy one only
        (faster, counts up to ~1.5 % lower on PLD-UAV maps).
    :returns: (T, 4) int64 columns ``cntP, sumP, cntR, sumR``.
    """
    pred, gt = _check_pair(pred, gt)
    if thresholds is None:
        thresholds = bsds_thresholds()
    radius = max_dist_px(pred.shape, max_dist)
    out = np.zeros((len(thresholds), 4), np.int64)
    sum_r = int(gt.sum())
    cache: dict[int, tuple[int, int, int]] = {}
    for k, t in enumerate(thresholds):
        above = pred >= t
        key = int(above.sum())       # nested level sets: same count = same map
        if key not in cache:
            if key == 0:
                cache[key] = (0, 0, 0)
            else:
                bmap = thin(above) if thin_pred else above
                mp, mg = match_boundaries(bmap, gt, radius, exact=exact)
                cache[key] = (int(mp.sum()), int(bmap.sum()), int(mg.sum()))
        cnt_p, sum_p, cnt_r = cache[key]
        out[k] = (cnt_p, sum_p, cnt_r, sum_r)
    return out


def _prf(cnt_p, sum_p, cnt_r, sum_r):
    cnt_p, sum_p, cnt_r, sum_r = (np.asarray(a, np.float64) for a in (cnt_p, sum_p, cnt_r, sum_r))
    p = np.where(sum_p > 0, cnt_p / np.maximum(sum_p, 1), 0.0)
    r = np.where(sum_r > 0, cnt_r / np.maximum(sum_r, 1), 0.0)
    f = np.where(p + r > 0, 2 * p * r / np.where(p + r > 0, p + r, 1), 0.0)
    return p, r, f


@dataclass(frozen=True)
class BoundaryScores:
    """ODS / OIS of a dataset. F, precision and recall are in [0, 1];
    ``ods_threshold`` is the threshold of the ODS point."""

    ods_f: float
    ods_p: float
    ods_r: float
    ods_threshold: float
    ois_f: float
    ois_p: float
    ois_r: float


def ods_ois(counts: Sequence[np.ndarray], thresholds: np.ndarray | None = None) -> BoundaryScores:
    """ODS and OIS from per-image counts (``collect_eval_bdry.m``).

    :param counts: per image, (T, 4) int64 from :func:`boundary_counts`.
    :param thresholds: (T,) float64 used for them (for ``ods_threshold``).
    """
    stack = np.stack([np.asarray(c, np.int64) for c in counts])      # (N, T, 4)
    if thresholds is None:
        thresholds = bsds_thresholds(stack.shape[1])
    tot = stack.sum(axis=0)
    p, r, f = _prf(*tot.T)
    k = int(np.argmax(f))
    best = np.empty((stack.shape[0], 4), np.int64)
    for i, c in enumerate(stack):
        fi = _prf(*c.T)[2]
        best[i] = c[int(np.argmax(fi))]
    op, orr, of = _prf(*best.sum(axis=0))
    return BoundaryScores(float(f[k]), float(p[k]), float(r[k]), float(thresholds[k]),
                          float(of), float(op), float(orr))


# -------------------------------------------------------------------------
# Salient-object metrics: MaxF, MAE, S-measure
# -------------------------------------------------------------------------

def _disk_dilate(mask: np.ndarray, radius_px: float) -> np.ndarray:
    if radius_px <= 0:
        return mask.copy()
    h, w = mask.shape
    out = np.zeros_like(mask)
    ys, xs = np.nonzero(mask)
    for dy, dx in _offsets(radius_px):
        ty, tx = ys + dy, xs + dx
        ok = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
        out[ty[ok], tx[ok]] = True
    return out


def precision_recall_curve(pred: np.ndarray, gt: np.ndarray, tolerance_px: float = 0.0,
                           nbins: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Per-image pixel precision and recall at thresholds ``k / (nbins - 1)``,
    k = 1..nbins-1 (``pred >= t``).

    :param pred: (H, W) float in [0, 1].
    :param gt: (H, W) bool.
    :param tolerance_px: px; 0 = strict pixel agreement.
    :returns: ``(precision, recall)``, (nbins - 1,) float64 each; precision is 0
        where nothing is predicted, recall 0 where gt is empty.
    """
    pred, gt = _check_pair(pred, gt)
    near_gt = _disk_dilate(gt, tolerance_px)
    level = np.clip(np.floor(pred * (nbins - 1) + 1e-9), 0, nbins - 1).astype(np.int64)
    # cumulative counts from the top: pixels with pred >= k / (nbins-1)
    n_pred = np.cumsum(np.bincount(level.ravel(), minlength=nbins)[::-1])[::-1]
    n_tp = np.cumsum(np.bincount(level[near_gt], minlength=nbins)[::-1])[::-1]
    precision = np.where(n_pred > 0, n_tp / np.maximum(n_pred, 1), 0.0)
    n_gt = int(gt.sum())
    if n_gt == 0:
        return precision[1:], np.zeros(nbins - 1)
    if tolerance_px <= 0:
        recall = np.cumsum(np.bincount(level[gt], minlength=nbins)[::-1])[::-1] / n_gt
    else:
        # a gt pixel is recalled at threshold t if the strongest prediction
        # within the tolerance reaches t
        h, w = gt.shape
        gy, gx = np.nonzero(gt)
        best = np.zeros(gy.size, np.int64)
        for dy, dx in _offsets(tolerance_px):
            ty, tx = gy + dy, gx + dx
            ok = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
            best[ok] = np.maximum(best[ok], level[ty[ok], tx[ok]])
        recall = np.cumsum(np.bincount(best, minlength=nbins)[::-1])[::-1] / n_gt
    return precision[1:], recall[1:]       # t = 0 would mark every pixel


def max_f_measure(preds: Sequence[np.ndarray], gts: Sequence[np.ndarray],
                  tolerance_px: float = 0.0, beta2: float = BETA2) -> float:
    """MaxF: max over thresholds of F_beta of the dataset-mean P and R.

    :param preds: per image, (H, W) float in [0, 1].
    :param gts: per image, (H, W) bool.
    :param tolerance_px: px, see :func:`precision_recall_curve`.
    :param beta2: beta squared (0.3, the salient-object convention).
    """
    curves = [precision_recall_curve(p, g, tolerance_px) for p, g in zip(preds, gts, strict=True)]
    if not curves:
        return math.nan
    p = np.mean([c[0] for c in curves], axis=0)
    r = np.mean([c[1] for c in curves], axis=0)
    den = beta2 * p + r
    f = np.where(den > 0, (1 + beta2) * p * r / np.where(den > 0, den, 1), 0.0)
    return float(f.max())


def mae(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean absolute error of one image: mean |pred - gt|, gt in {0, 1}."""
    pred, gt = _check_pair(pred, gt)
    return float(np.abs(pred - gt).mean())


def _object(x: np.ndarray) -> float:
    if x.size == 0:
        return 0.0
    mu = float(x.mean())
    sigma = float(x.std(ddof=1)) if x.size > 1 else 0.0     # MATLAB std
    return 2.0 * mu / (mu * mu + 1.0 + sigma + _EPS)


def _ssim(pred: np.ndarray, gt: np.ndarray) -> float:
    n = pred.size
    if n == 0:
        return 0.0
    g = gt.astype(np.float64)
    x, y = pred.mean(), g.mean()
    sx = ((pred - x) ** 2).sum() / (n - 1 + _EPS)
    sy = ((g - y) ** 2).sum() / (n - 1 + _EPS)
    sxy = ((pred - x) * (g - y)).sum() / (n - 1 + _EPS)
    a = 4 * x * y * sxy
    b = (x * x + y * y) * (sx + sy)
    if a != 0:
        return float(a / (b + _EPS))
    return 1.0 if b == 0 else 0.0


def s_measure(pred: np.ndarray, gt: np.ndarray, alpha: float = 0.5) -> float:
    """S-measure of one image (Fan et al. 2017), in [0, 1].

    :param pred: (H, W) float in [0, 1].
    :param gt: (H, W) bool.
    """
    pred, gt = _check_pair(pred, gt)
    y = gt.mean()
    if y == 0:
        return float(1.0 - pred.mean())
    if y == 1:
        return float(pred.mean())
    # object-aware
    s_o = y * _object(pred[gt]) + (1 - y) * _object(1.0 - pred[~gt])
    # region-aware: split at the gt centroid (MATLAB 1-based rounding)
    h, w = gt.shape
    total = gt.sum()
    cx = int(round(float((gt.sum(axis=0) * np.arange(1, w + 1)).sum() / total)))
    cy = int(round(float((gt.sum(axis=1) * np.arange(1, h + 1)).sum() / total)))
    area = h * w
    w1 = cx * cy / area
    w2 = (w - cx) * cy / area
    w3 = cx * (h - cy) / area
    w4 = 1.0 - w1 - w2 - w3
    s_r = (w1 * _ssim(pred[:cy, :cx], gt[:cy, :cx]) + w2 * _ssim(pred[:cy, cx:], gt[:cy, cx:])
           + w3 * _ssim(pred[cy:, :cx], gt[cy:, :cx]) + w4 * _ssim(pred[cy:, cx:], gt[cy:, cx:]))
    return float(max(alpha * s_o + (1 - alpha) * s_r, 0.0))
