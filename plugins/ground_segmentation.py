"""Default ground segmentation backend ``classical``: per-pixel colour and
texture features, a tiny trained MLP, soft spatial voting. CPU only.

Pipeline for one (H, W, 3) uint8 BGR image:

1. resize to a working size whose long side is ``work_long_side`` px (stored
   with the weights), so the texture scales below mean the same at every
   camera resolution;
2. per-pixel features (:func:`features`, ``FEATURE_NAMES``): CIE Lab colour,
   normalised chromaticity, saturation, excess green; box means of L, a, b
   at two scales; local standard deviation of L (two scales) and of a, b;
   smoothed Sobel gradient energy (two scales) and |Laplacian| (fine
   texture). The vertical image position is deliberately not a feature: it
   would not transfer between camera views;
3. a 2-layer MLP (standardised features -> ``hidden`` tanh units -> 5 class
   scores), trained by :mod:`clearance_engine.plugins.segmentation_train`;
4. softmax, then a box filter of ``smooth_px`` over each class probability
   (soft majority vote), bilinear resize back to (H, W), argmax.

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
    "L_std_s1", "L_std_s2", "a_std_s2", "b_std_s2",
    "grad_s1", "grad_s2", "laplace_s1",
)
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


def features(image: np.ndarray, work_long_side: int = 320, scales_px: tuple[int, int] = (5, 15)
             ) -> np.ndarray:
    """Per-pixel features of a BGR image at its working size.

    :param image: (H, W, 3) uint8 BGR.
    :param work_long_side: int, px, long side of the working image.
    :param scales_px: (s1, s2) box sizes, px at the working size.
    :returns: (h, w, F) float32, F = len(FEATURE_NAMES), in that order; (h, w)
        = :func:`working_size` reversed.
    """
    img = _check_image(image)
    w, h = working_size(img.shape, work_long_side)
    small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if (w, h) != img.shape[1::-1] else img
    f = small.astype(np.float32) * (1.0 / 255.0)
    lab = cv2.cvtColor(f, cv2.COLOR_BGR2Lab)  # L 0..100, a/b about -100..100
    L, a, b = lab[..., 0] / 100.0, lab[..., 1] / 100.0, lab[..., 2] / 100.0
    bch, gch, rch = f[..., 0], f[..., 1], f[..., 2]
    s = bch + gch + rch + 1e-3
    mx, mn = f.max(axis=2), f.min(axis=2)
    sat = (mx - mn) / (mx + 1e-3)
    exg = (2 * gch - rch - bch) / s
    s1, s2 = scales_px

    def box(x, k):
        return cv2.blur(x, (k, k), borderType=cv2.BORDER_REFLECT)

    def std(x, k):
        m = box(x, k)
        return np.sqrt(np.maximum(box(x * x, k) - m * m, 0.0))

    gx = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(L, cv2.CV_32F, 0, 1, ksize=3)
    grad = np.sqrt(gx * gx + gy * gy)
    lap = np.abs(cv2.Laplacian(L, cv2.CV_32F, ksize=1))
    chans = [L, a, b, rch / s, gch / s, sat, exg,
             box(L, s1), box(a, s1), box(b, s1), box(L, s2), box(a, s2), box(b, s2),
             std(L, s1), std(L, s2), std(a, s2), std(b, s2),
             box(grad, s1), box(grad, s2), box(lap, s1)]
    return np.stack(chans, axis=-1).astype(np.float32, copy=False)


@dataclass(frozen=True)
class ClassicalParams:
    """Trained parameters (all float32 arrays; F features, Hd hidden units, K classes).

    mean, std: (F,) feature standardisation; w1: (F, Hd), b1: (Hd,);
    w2: (Hd, K), b2: (K,); work_long_side: px; scales_px: (2,) px;
    smooth_px: box size of the probability vote, px at the working size.
    """

    mean: np.ndarray
    std: np.ndarray
    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    work_long_side: int = 320
    scales_px: tuple[int, int] = (5, 15)
    smooth_px: int = 7

    def save(self, path: str | Path, **meta: str) -> None:
        """Write an .npz (no pickles); ``meta``: extra strings (e.g. training notes)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path, format=np.array(FORMAT), feature_names=np.array(FEATURE_NAMES),
            class_names=np.array(GROUND_CLASSES),
            mean=self.mean.astype(np.float32), std=self.std.astype(np.float32),
            w1=self.w1.astype(np.float32), b1=self.b1.astype(np.float32),
            w2=self.w2.astype(np.float32), b2=self.b2.astype(np.float32),
            work_long_side=np.int32(self.work_long_side), scales_px=np.array(self.scales_px, np.int32),
            smooth_px=np.int32(self.smooth_px),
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
            if tuple(str(n) for n in z["feature_names"]) != FEATURE_NAMES:
                raise PluginError(f"{path}: weights were trained on other features")
            p = cls(*(z[k].astype(np.float32) for k in ("mean", "std", "w1", "b1", "w2", "b2")),
                    work_long_side=int(z["work_long_side"]),
                    scales_px=tuple(int(v) for v in z["scales_px"]), smooth_px=int(z["smooth_px"]))
        F = len(FEATURE_NAMES)
        if p.mean.shape != (F,) or p.std.shape != (F,) or p.w1.shape[0] != F \
                or p.w2.shape != (p.w1.shape[1], NUM_CLASSES) or p.b1.shape != (p.w1.shape[1],) \
                or p.b2.shape != (NUM_CLASSES,):
            raise PluginError(f"{path}: inconsistent weight shapes")
        return p

    @property
    def n_weights(self) -> int:
        return int(self.w1.size + self.b1.size + self.w2.size + self.b2.size)


def mlp_scores(x: np.ndarray, p: ClassicalParams) -> np.ndarray:
    """(N, K) float32 class scores (logits) of (N, F) float32 raw features."""
    z = (x - p.mean) / p.std
    return np.tanh(z @ p.w1 + p.b1) @ p.w2 + p.b2


class ClassicalGroundSegmenter:
    """The ``classical`` ground segmenter (see the module docstring).

    weights:   path of a .npz written by :meth:`ClassicalParams.save`
               (default: the shipped ``data/ground_seg_classical.npz``).
    smooth_px: override the stored vote box size (px at the working size;
               1 = no smoothing).
    """

    def __init__(self, weights: str | Path | None = None, smooth_px: int | None = None):
        self.params = ClassicalParams.load(DEFAULT_WEIGHTS if weights is None else weights)
        if smooth_px is not None and (int(smooth_px) != smooth_px or smooth_px < 1):
            raise PluginError(f"classical segmenter: smooth_px must be an integer >= 1, got {smooth_px!r}")
        self.smooth_px = int(self.params.smooth_px if smooth_px is None else smooth_px)

    def probabilities(self, image: np.ndarray) -> np.ndarray:
        """(h, w, K) float32 smoothed class probabilities at the working size.

        :param image: (H, W, 3) uint8 BGR.
        """
        p = self.params
        feat = features(image, p.work_long_side, p.scales_px)
        h, w, F = feat.shape
        s = mlp_scores(feat.reshape(-1, F), p)
        s -= s.max(axis=1, keepdims=True)
        e = np.exp(s)
        prob = (e / e.sum(axis=1, keepdims=True)).reshape(h, w, -1).astype(np.float32)
        if self.smooth_px > 1:
            prob = cv2.blur(prob, (self.smooth_px, self.smooth_px), borderType=cv2.BORDER_REFLECT)
        return prob

    def segment(self, image: np.ndarray) -> np.ndarray:
        """See :class:`clearance_engine.backends.GroundSegmenter`.

        :param image: (H, W, 3) uint8 BGR, rectified.
        :returns: (H, W) uint8 class indices (0 other, 1 tree, 2 building,
            3 road, 4 river).
        """
        img = _check_image(image)
        prob = self.probabilities(img)
        H, W = img.shape[:2]
        if prob.shape[:2] != (H, W):
            prob = cv2.resize(prob, (W, H), interpolation=cv2.INTER_LINEAR)
        return np.argmax(prob, axis=2).astype(np.uint8)


@hookimpl
def clearance_register_ground_segmenters() -> list[BackendSpec]:
    return [BackendSpec(GROUND_SEGMENTER, "classical", ClassicalGroundSegmenter,
                        "colour/texture features + tiny trained MLP + soft vote (CPU, shipped weights)")]
