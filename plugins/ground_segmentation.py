"""Default ground segmentation backend ``classical``: per-pixel colour and
texture features, a tiny trained MLP, soft spatial voting. CPU only.

Pipeline for one (H, W, 3) uint8 BGR image:

1. resize to a working size whose long side is ``work_long_side`` px (stored
   with the weights), so the texture scales below mean the same at every
   camera resolution;
2. per-pixel features (:func:`features`, ``FEATURE_NAMES``): CIE Lab colour,
   normalised chromaticity, saturation, excess green; box means of L, a, b
   at three scales; local standard deviation of L (three scales) and of a, b;
   smoothed Sobel gradient energy (three scales) and |Laplacian| (fine
   texture); Lab relative to the image's median colour; since issue 21 also
   the context beyond the object (box means of L, a, b and the std of L at
   three times the largest scale), structure-tensor coherence at two scales
   (tile courses and crop rows are stripes, a crown is not) and gradient
   energy and L std relative to the image's median (blur and noise change
   every texture of an image alike). Weights of the first ``BASE_FEATURES``
   still load. The image position
   is deliberately not a feature: it would not transfer between camera views;
3. a 2-layer MLP (standardised features -> ``hidden`` ReLU units -> 5 class
   scores), trained by :mod:`clearance_engine.plugins.learned.seg_train`, on a grid
   ``mlp_stride`` times coarser than the working image (features averaged
   over each block: the vote below smooths over several blocks anyway);
4. softmax, then a box filter of ``smooth_px`` over each class probability
   (soft majority vote), bilinear resize to twice the working size (8-bit
   votes), argmax, nearest-neighbour resize to (H, W).

Trained on synthetic lower-camera renders (the development appearance
families, with and without camera effects, and side passes) and aerial-seg
tiles 1-3; the measured mIoU (held-out seeds, held-out tile 4, per family:
benchmarks/segmentation_families.py) is in docs/results/README.md#ground-segmentation.

Parameters ship in ``data/ground_seg_classical.npz`` (a few KB), plain
arrays read with ``allow_pickle=False``. Classes: 0 other, 1 tree,
2 building, 3 road, 4 river (``records.GROUND_CLASSES``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from clearance_engine.arrays import check_shape
from clearance_engine.backends import GROUND_SEGMENTER, BackendSpec
from clearance_engine.errors import PluginError
from clearance_engine.hookspecs import hookimpl
from clearance_engine.records import GROUND_CLASSES

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "data" / "ground_seg_classical.npz"
FORMAT = "ground_seg_classical/1"
FEATURE_NAMES = (
    "L", "a", "b", "chrom_r", "chrom_g", "saturation", "excess_green",
    "L_mean_s1", "a_mean_s1", "b_mean_s1", "L_mean_s2", "a_mean_s2", "b_mean_s2",
    "L_mean_s3", "a_mean_s3", "b_mean_s3",
    "L_std_s1", "L_std_s2", "a_std_s2", "b_std_s2", "L_std_s3",
    "grad_s1", "grad_s2", "grad_s3", "laplace_s1",
    "L_rel", "a_rel", "b_rel",
    # issue 21: context beyond the object (a roof among walls and shadows, a road between fields)
    # and oriented texture (tile courses and crop rows are stripes, a crown is not)
    "L_mean_s4", "a_mean_s4", "b_mean_s4", "L_std_s4", "coherence_s2", "coherence_s3",
    "grad_s2_rel", "L_std_s2_rel",
)
# weights of the first 28 features (before issue 21) still load: the segmenter computes what they name
BASE_FEATURES = 28
CONTEXT_FACTOR = 3          # the context box is this many times the largest texture scale
NUM_CLASSES = len(GROUND_CLASSES)


def working_size(shape: tuple[int, ...], work_long_side: int) -> tuple[int, int]:
    """(width, height) of the working image: long side ``work_long_side`` px,
    aspect ratio kept."""
    h, w = int(shape[0]), int(shape[1])
    f = work_long_side / max(h, w)
    return max(1, round(w * f)), max(1, round(h * f))


def _check_image(image) -> np.ndarray:
    img = check_shape(image, ["H", "W", 3], "image", dtype=None)
    if img.dtype != np.uint8:
        raise PluginError(f"image: expected uint8 BGR, got dtype {img.dtype}")
    if img.shape[0] < 2 or img.shape[1] < 2:
        raise PluginError(f"image: too small, shape {img.shape}")
    return img


def feature_planes(image: np.ndarray, work_long_side: int = 320,
                   scales_px: tuple[int, int, int] = (5, 15, 41), n_features: int = len(FEATURE_NAMES)
                   ) -> np.ndarray:
    """Per-pixel features of a BGR image at its working size, one plane each.

    :param image: (H, W, 3) uint8 BGR.
    :param work_long_side: int, px, long side of the working image.
    :param scales_px: (s1, s2, s3) box sizes, px at the working size.
    :param n_features: the first ``n_features`` of FEATURE_NAMES
        (BASE_FEATURES or all).
    :returns: (F, h, w) float32, F = n_features, in FEATURE_NAMES' order; (h, w)
        = :func:`working_size` reversed. Planar, so every filter and the MLP
        run over contiguous memory.
    """
    img = _check_image(image)
    if n_features not in (BASE_FEATURES, len(FEATURE_NAMES)):
        raise PluginError(f"n_features must be {BASE_FEATURES} or {len(FEATURE_NAMES)}, got {n_features}")
    w, h = working_size(img.shape, work_long_side)
    small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if (w, h) != img.shape[1::-1] else img
    out = np.empty((n_features, h, w), np.float32)
    # 8-bit Lab (L 0..255 for 0..100, a/b offset 128): no float table set-up, quantised
    # well below the sensor noise; scaled back to L/100, a/100, b/100
    Lu, au, bu = cv2.split(cv2.cvtColor(small, cv2.COLOR_BGR2Lab))
    L, a, b = out[0], out[1], out[2]
    L[:] = Lu * np.float32(1.0 / 255.0)
    a[:] = (au.astype(np.float32) - 128.0) * 0.01
    b[:] = (bu.astype(np.float32) - 128.0) * 0.01
    bch, gch, rch = (c.astype(np.float32) * np.float32(1.0 / 255.0) for c in cv2.split(small))
    s = bch + gch + rch + 1e-3
    mx = np.maximum(np.maximum(bch, gch), rch)
    mn = np.minimum(np.minimum(bch, gch), rch)
    np.divide(rch, s, out=out[3])
    np.divide(gch, s, out=out[4])
    np.divide(mx - mn, mx + 1e-3, out=out[5])
    np.divide(2 * gch - rch - bch, s, out=out[6])
    s1, s2, s3 = scales_px

    def box(x, k, dst=None):
        return cv2.blur(x, (k, k), dst=dst, borderType=cv2.BORDER_REFLECT)

    for j, k in enumerate((s1, s2, s3)):          # box means of L, a, b: planes 7..15
        for c in range(3):
            box(out[c], k, out[7 + 3 * j + c])

    def std(x, k, mean, dst):
        np.sqrt(np.maximum(box(x * x, k) - mean * mean, 0.0), out=dst)

    std(L, s1, out[7], out[16])
    std(L, s2, out[10], out[17])
    std(a, s2, out[11], out[18])
    std(b, s2, out[12], out[19])
    std(L, s3, out[13], out[20])
    gx = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(L, cv2.CV_32F, 0, 1, ksize=3)
    grad = cv2.magnitude(gx, gy)
    for j, k in enumerate((s1, s2, s3)):
        box(grad, k, out[21 + j])
    box(np.abs(cv2.Laplacian(L, cv2.CV_32F, ksize=1)), s1, out[24])
    # colour relative to the image's median: the same ground under another sun or
    # sensor balance keeps its place among the image's colours
    for c in range(3):
        np.subtract(out[c], np.median(out[c, ::2, ::2]), out=out[25 + c])
    if n_features == BASE_FEATURES:
        return out
    s4 = CONTEXT_FACTOR * s3
    for c in range(3):
        box(out[c], s4, out[28 + c])
    std(L, s4, out[28], out[31])
    # structure-tensor coherence: 1 for stripes of one direction, 0 for isotropic texture
    dxx, dxy = cv2.subtract(gx * gx, gy * gy), 2.0 * gx * gy       # (Jxx - Jyy, 2 Jxy) before the box
    energy = cv2.magnitude(gx, gy, magnitude=gx)
    cv2.multiply(energy, energy, dst=energy)                           # Jxx + Jyy
    for j, k in enumerate((s2, s3)):
        cv2.magnitude(box(dxx, k), box(dxy, k), magnitude=out[32 + j])
        cv2.divide(out[32 + j], box(energy, k) + np.float32(1e-4), dst=out[32 + j])
    # texture relative to the image's median (log ratio): blur or noise changes every texture
    # of the image alike, a crown stays rougher than the grass around it
    for j, src in enumerate((22, 17)):
        ref = float(np.median(out[src, ::2, ::2])) + 1e-3
        cv2.log(out[src] * np.float32(1.0 / ref) + np.float32(1e-3 / ref), dst=out[34 + j])
    return out


def features(image: np.ndarray, work_long_side: int = 320, scales_px: tuple[int, int, int] = (5, 15, 41),
             n_features: int = len(FEATURE_NAMES)) -> np.ndarray:
    """:func:`feature_planes` as (h, w, F) (a view, channels last)."""
    return np.moveaxis(feature_planes(image, work_long_side, scales_px, n_features), 0, -1)


@dataclass(frozen=True)
class ClassicalParams:
    """Trained parameters (all float32 arrays; F features, Hd hidden units, K classes).

    mean, std: (F,) feature standardisation; w1: (F, Hd), b1: (Hd,);
    w2: (Hd, K), b2: (K,); work_long_side: px; scales_px: (3,) px;
    smooth_px: box size of the probability vote, px of the MLP grid;
    mlp_stride: the MLP scores blocks of ``mlp_stride`` x ``mlp_stride``
    working pixels (features averaged; the vote smooths over several blocks
    anyway; 2 halves the run time at no measured loss, docs/results/README.md#ground-segmentation).
    """

    mean: np.ndarray
    std: np.ndarray
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    work_long_side: int = 320
    scales_px: tuple[int, int, int] = (5, 15, 41)
    smooth_px: int = 3
    mlp_stride: int = 2

    def save(self, path: str | Path, **meta: str) -> None:
        """Write an .npz (no pickles); ``meta``: extra strings (e.g. training notes)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path, format=np.array(FORMAT), feature_names=np.array(FEATURE_NAMES[:self.n_features]),
            class_names=np.array(GROUND_CLASSES),
            mean=self.mean.astype(np.float32), std=self.std.astype(np.float32),
            w1=self.w1.astype(np.float32), b1=self.b1.astype(np.float32),
            w2=self.w2.astype(np.float32), b2=self.b2.astype(np.float32),
            work_long_side=np.int32(self.work_long_side), scales_px=np.array(self.scales_px, np.int32),
            smooth_px=np.int32(self.smooth_px), mlp_stride=np.int32(self.mlp_stride),
            **{f"meta_{k}": np.array(str(v)) for k, v in meta.items()})

    @classmethod
    def load(cls, path: str | Path) -> "ClassicalParams":
        path = Path(path)
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise PluginError(f"{path}: cannot read classical segmentation weights: {exc}") from None
        with z:
            if "format" not in z or str(z["format"]) != FORMAT:
                raise PluginError(f"{path}: not a {FORMAT} weights file")
            names = tuple(str(n) for n in z["feature_names"])
            if names not in (FEATURE_NAMES, FEATURE_NAMES[:BASE_FEATURES]):
                raise PluginError(f"{path}: weights were trained on other features")
            p = cls(*(z[k].astype(np.float32) for k in ("mean", "std", "w1", "b1", "w2", "b2")),
                    work_long_side=int(z["work_long_side"]),
                    scales_px=tuple(int(v) for v in z["scales_px"]), smooth_px=int(z["smooth_px"]),
                    mlp_stride=int(z["mlp_stride"]) if "mlp_stride" in z else 1)
        F = len(names)
        if p.mean.shape != (F,) or p.std.shape != (F,) or p.w1.shape[0] != F \
                or p.w2.shape != (p.w1.shape[1], NUM_CLASSES) or p.b1.shape != (p.w1.shape[1],) \
                or p.b2.shape != (NUM_CLASSES,):
            raise PluginError(f"{path}: inconsistent weight shapes")
        if min(p.work_long_side, p.smooth_px, p.mlp_stride, *p.scales_px) < 1 or len(p.scales_px) != 3:
            raise PluginError(f"{path}: bad work_long_side / scales_px / smooth_px / mlp_stride")
        return p

    @property
    def n_features(self) -> int:
        """How many of FEATURE_NAMES the weights read (the first ones)."""
        return int(self.w1.shape[0])

    @property
    def n_weights(self) -> int:
        return int(self.w1.size + self.b1.size + self.w2.size + self.b2.size)


def _pool(planes: np.ndarray, k: int) -> np.ndarray:
    """(F, round(h / k), round(w / k)) block means of each plane (area resize).
    A block's centre is where the bilinear resize of the grid back to the
    input size puts it, so the vote stays aligned with the image (plain
    subsampling would shift it by half a block)."""
    F, h, w = planes.shape
    size = (max(1, round(w / k)), max(1, round(h / k)))
    out = np.empty((F, size[1], size[0]), np.float32)
    for i in range(F):
        cv2.resize(planes[i], size, dst=out[i], interpolation=cv2.INTER_AREA)
    return out


def _folded(p: ClassicalParams) -> tuple[np.ndarray, np.ndarray]:
    """First layer with the standardisation folded in: (Hd, F) weights, (Hd, 1) bias."""
    w1 = (p.w1 / p.std[:, None]).T.astype(np.float32)
    b1 = (p.b1 - (p.mean / p.std) @ p.w1).astype(np.float32)[:, None]
    return np.ascontiguousarray(w1), b1


def mlp_scores_planar(x: np.ndarray, p: ClassicalParams, folded=None) -> np.ndarray:
    """(K, N) float32 class scores (logits) of (F, N) float32 raw features
    (ReLU hidden units)."""
    w1, b1 = folded if folded is not None else _folded(p)
    h = w1 @ x
    h += b1
    np.maximum(h, 0.0, out=h)
    s = p.w2.T @ h
    s += p.b2[:, None]
    return s


def mlp_scores(x: np.ndarray, p: ClassicalParams) -> np.ndarray:
    """(N, K) float32 class scores (logits) of (N, F) float32 raw features."""
    return mlp_scores_planar(np.ascontiguousarray(np.asarray(x, np.float32).T), p).T


def upscale_argmax(prob: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8 argmax of (K, h, w) class probabilities resized to ``size_hw``.

    Each class's vote is resized bilinearly as 8 bit, then a running argmax:
    smooth boundaries at the input size for a fraction of the cost of a float
    (H, W, K) argmax. Ties keep the lower class index, as np.argmax does.
    """
    H, W = size_hw
    q = (prob * 255.0 + 0.5).astype(np.uint8)
    best = cv2.resize(q[0], (W, H), interpolation=cv2.INTER_LINEAR)
    out = np.zeros((H, W), np.uint8)
    for k in range(1, q.shape[0]):
        pk = cv2.resize(q[k], (W, H), interpolation=cv2.INTER_LINEAR)
        out[pk > best] = k
        np.maximum(best, pk, out=best)
    return out


class ClassicalGroundSegmenter:
    """The ``classical`` ground segmenter (see the module docstring).

    weights:   path of a .npz written by :meth:`ClassicalParams.save`
               (default: the shipped ``data/ground_seg_classical.npz``), or
               a :class:`ClassicalParams` (training, tests).
    smooth_px: override the stored vote box size (px of the MLP grid;
               1 = no smoothing).
    """

    def __init__(self, weights: str | Path | None = None, smooth_px: int | None = None):
        self.params = weights if isinstance(weights, ClassicalParams) else \
            ClassicalParams.load(DEFAULT_WEIGHTS if weights is None else weights)
        if smooth_px is not None and (int(smooth_px) != smooth_px or smooth_px < 1):
            raise PluginError(f"classical segmenter: smooth_px must be an integer >= 1, got {smooth_px!r}")
        self.smooth_px = int(self.params.smooth_px if smooth_px is None else smooth_px)
        self._folded = None

    def probabilities(self, image: np.ndarray) -> np.ndarray:
        """(h', w', K) float32 smoothed class probabilities on the MLP grid.

        :param image: (H, W, 3) uint8 BGR.
        """
        return np.moveaxis(self.probability_planes(image), 0, -1)

    def probability_planes(self, image: np.ndarray) -> np.ndarray:
        """(K, h', w') float32 smoothed class probabilities on the MLP grid
        (blocks of ``mlp_stride`` x ``mlp_stride`` working pixels)."""
        p = self.params
        feat = feature_planes(image, p.work_long_side, p.scales_px, p.n_features)
        if p.mlp_stride > 1:
            feat = _pool(feat, p.mlp_stride)
        F, h, w = feat.shape
        if self._folded is None:
            self._folded = _folded(p)
        e = mlp_scores_planar(feat.reshape(F, -1), p, self._folded)
        e -= np.maximum.reduce(e, axis=0)
        np.exp(e, out=e)
        e /= np.add.reduce(e, axis=0)
        prob = e.reshape(-1, h, w)
        if self.smooth_px > 1:
            for k in range(prob.shape[0]):
                cv2.blur(prob[k], (self.smooth_px, self.smooth_px), dst=prob[k], borderType=cv2.BORDER_REFLECT)
        return prob

    def segment(self, image: np.ndarray) -> np.ndarray:
        """See :class:`clearance_engine.backends.GroundSegmenter`.

        :param image: (H, W, 3) uint8 BGR, rectified.
        :returns: (H, W) uint8 class indices (0 other, 1 tree, 2 building,
            3 road, 4 river).
        """
        img = _check_image(image)
        return self.classes_at(self.probability_planes(img), img.shape[:2])

    def classes_at(self, prob: np.ndarray, size_hw: tuple[int, int]) -> np.ndarray:
        """(H, W) uint8 class map at ``size_hw`` of (K, h', w') grid probabilities."""
        H, W = size_hw
        if prob.shape[1:] == (H, W):
            return np.argmax(prob, axis=0).astype(np.uint8)
        w2, h2 = working_size((H, W), 2 * self.params.work_long_side)
        if h2 * w2 >= H * W:
            return upscale_argmax(prob, (H, W))
        # the vote has no detail finer than the working image: decide at twice its size,
        # then replicate (same IoU to 3 decimals, docs/results/README.md#ground-segmentation; a sixth less time)
        return cv2.resize(upscale_argmax(prob, (h2, w2)), (W, H), interpolation=cv2.INTER_NEAREST)


@hookimpl
def clearance_register_ground_segmenters() -> list[BackendSpec]:
    return [BackendSpec(GROUND_SEGMENTER, "classical", ClassicalGroundSegmenter,
                        "colour/texture features + tiny trained MLP + soft vote (CPU, shipped weights)")]
