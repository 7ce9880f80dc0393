"""Learned perception backends: the published power line network and ground
segmentation network (:mod:`clearance_engine.plugins.learned.nets`), registered on
the same hooks as the classical backends under the name ``learned``.

Weights are plain tensors loaded with ``torch.load(..., weights_only=True)``
from ``plugins/data/line_net.pt`` / ``seg_net.pt`` (written by
``clearance train``, :mod:`clearance_engine.plugins.learned.train`; what each was
trained on is in its ``meta`` entry and the ``.json`` sidecar). Nothing is
downloaded at run time.

The hooks register only when torch imports; they rank below the classical
backends (``PRIORITY``) until a learned model measures better on held-out
data (see the report of issue 5): ``--backend learned`` selects them.
"""
from __future__ import annotations

import importlib.util
import json
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from clearance_engine.backends import GROUND_SEGMENTER, LINE_DETECTOR, BackendSpec
from clearance_engine.errors import PluginError, ShapeError
from clearance_engine.hookspecs import hookimpl

DATA = Path(__file__).resolve().parents[1] / "data"
LINE_WEIGHTS = DATA / "line_net.pt"
SEG_WEIGHTS = DATA / "seg_net.pt"
LINE_FORMAT = "clearance-line-net/1"
SEG_FORMAT = "clearance-seg-net/1"
PRIORITY = -1.0          # below the classical defaults (0): see the module docstring
LINE_WORK_LONG_SIDE = 640  # upper frames above this are processed downscaled (as the classical detector)


def torch_available() -> bool:
    """Whether torch is installed, without importing it: registering the
    learned backends must not cost a run torch's import (1.5-2.5 s on the
    2-core VM) when they are not chosen; creating one imports it."""
    return importlib.util.find_spec("torch") is not None


def _check_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ShapeError(f"image must be (H, W, 3) uint8 BGR, got {img.shape} {img.dtype}")
    return img


def load_weights(path: Path, expected_format: str):
    """``(model in eval mode, document)`` of a weights file; PluginError naming the file."""
    import torch

    from . import nets

    path = Path(path)
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise PluginError(f"{path}: weights file not found") from None
    except Exception as exc:   # torch raises several types for a corrupt or foreign file
        raise PluginError(f"{path}: not a loadable weights file: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != expected_format:
        raise PluginError(f"{path}: not a {expected_format} weights file")
    try:
        kw = {"refine_channels": int(doc.get("refine_channels", 0)) or None,
              "head_stride": int(doc.get("head_stride", 2))} if doc["arch"] == "line_net" else {}
        model = nets.ARCHS[doc["arch"]](float(doc["width"]), **kw)
        model.load_state_dict(doc["state_dict"])
    except (KeyError, RuntimeError, TypeError) as exc:
        raise PluginError(f"{path}: weights do not fit the {doc.get('arch')!r} network: {exc}") from None
    model.eval()
    return model, doc


def weights_meta(path: Path) -> dict:
    """The training metadata stored with a weights file."""
    import torch

    doc = torch.load(Path(path), map_location="cpu", weights_only=True)
    return json.loads(doc.get("meta", "{}"))


def _working(img: np.ndarray, long_side: int | None) -> np.ndarray:
    h, w = img.shape[:2]
    if long_side is None or max(h, w) <= long_side:
        return img
    f = long_side / max(h, w)
    return cv2.resize(img, (max(1, round(w * f)), max(1, round(h * f))), interpolation=cv2.INTER_AREA)


def _thin(mask: np.ndarray) -> np.ndarray:
    """1-px centrelines of a bool mask (cv2.ximgproc.thinning, Zhang-Suen).
    Padded: OpenCV's thinning leaves the outermost rows and columns as they are."""
    return cv2.ximgproc.thinning(np.pad(mask.astype(np.uint8) * 255, 1))[1:-1, 1:-1] > 0


class _TorchBackend:
    def __init__(self, weights, fmt: str, threads: int | None, channels_last: bool):
        import torch

        if threads is not None:
            torch.set_num_threads(int(threads))
        self.torch = torch
        self.model, self.doc = load_weights(weights if weights is not None else self.DEFAULT, fmt)
        self.channels_last = bool(channels_last)
        if self.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)

    def _forward(self, img: np.ndarray):
        from .nets import normalise

        torch = self.torch
        with torch.inference_mode():
            x = normalise(torch.from_numpy(np.ascontiguousarray(img))[None])
            if self.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            return self.model(x)


class LearnedLineDetector(_TorchBackend):
    """Edge-assisted power line network (ResNet-18 encoder, coordinate
    attention, dual refinement); the edge path is not run at inference.

    Options: ``weights`` (path, default the shipped line_net.pt),
    ``work_long_side`` (px; larger images are processed downscaled),
    ``threads`` (torch CPU threads; None leaves torch's setting),
    ``threshold`` (probability of the centreline mask), ``channels_last``.
    """

    DEFAULT = LINE_WEIGHTS

    def __init__(self, weights: str | Path | None = None, work_long_side: int | None = LINE_WORK_LONG_SIDE,
                 threads: int | None = None, threshold: float = 0.5, channels_last: bool = True):
        super().__init__(weights, LINE_FORMAT, threads, channels_last)
        self.work_long_side = work_long_side
        self.threshold = float(threshold)

    def _work_probability(self, img: np.ndarray) -> np.ndarray:
        logits = self._forward(_working(img, self.work_long_side))
        return np.clip(self.torch.sigmoid(logits)[0, 0].numpy().astype(np.float32), 0.0, 1.0)

    def probability(self, image: np.ndarray) -> np.ndarray:
        """(H, W) float32 in [0, 1] conductor probability at the input size."""
        img = _check_image(image)
        h, w = img.shape[:2]
        prob = self._work_probability(img)
        if prob.shape != (h, w):
            prob = np.clip(cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR), 0.0, 1.0)
        return prob

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        img = _check_image(image)
        h, w = img.shape[:2]
        work = self._work_probability(img)
        centre = _thin(work > self.threshold)
        if work.shape != (h, w):
            # thinned at the working size (OpenCV's thinning sweeps the whole
            # image once per peeled layer: a wide band at full size costs
            # ~0.7 s on 1280x960), then scaled up and thinned again (one or
            # two layers)
            prob = np.clip(cv2.resize(work, (w, h), interpolation=cv2.INTER_LINEAR), 0.0, 1.0)
            up = cv2.resize(centre.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            centre = _thin(up & (prob > self.threshold))
            return prob, centre
        return work, centre


class LearnedGroundSegmenter(_TorchBackend):
    """Light-weight ground segmentation network (ResNet-18, global-local
    attention, three-stage decoder); class map at the input size.

    Options: ``weights``, ``work_long_side`` (px; default the one the
    weights were trained at), ``threads``, ``channels_last``.
    """

    DEFAULT = SEG_WEIGHTS

    def __init__(self, weights: str | Path | None = None, work_long_side: int | None = None,
                 threads: int | None = None, channels_last: bool = True):
        super().__init__(weights, SEG_FORMAT, threads, channels_last)
        self.work_long_side = int(work_long_side or self.doc.get("work_long_side", 512))

    def segment(self, image: np.ndarray) -> np.ndarray:
        img = _check_image(image)
        h, w = img.shape[:2]
        f = self.work_long_side / max(h, w)
        work = cv2.resize(img, (max(1, round(w * f)), max(1, round(h * f))),
                          interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR) if abs(f - 1) > 1e-6 else img
        logits = self._forward(work)
        if logits.shape[-2:] != (h, w):
            logits = self.torch.nn.functional.interpolate(logits, size=(h, w), mode="bilinear", align_corners=False)
        return logits[0].argmax(0).numpy().astype(np.uint8)


# --------------------------------------------------------------------------
# evaluation helpers (side by side with the classical backends)
# --------------------------------------------------------------------------

@lru_cache(maxsize=4)
def _detector(weights: str | None) -> LearnedLineDetector:
    return LearnedLineDetector(weights)


def learned_map(weights: str | Path | None = None):
    """Map function for :mod:`clearance_engine.plugins.evaluation.detection`: image BGR
    -> (H, W) float32 probability in [0, 1] (the metric thins it)."""
    det = _detector(None if weights is None else str(weights))
    return det.probability


def evaluate_detection(root: Path, weights: str | Path | None = None, methods=("ours", "canny", "lsd"),
                       limit: int | None = None, subsets=None, nthresh: int = 99):
    """``line_eval.evaluate``'s result with a ``learned`` row added per data set."""
    from ..evaluation import detection as line_eval

    fn = learned_map(weights)
    out = {}
    for name, folder in line_eval.dataset_folders(root).items():
        if subsets is not None and name not in subsets:
            continue
        pairs = line_eval.load_pairs(folder)[:limit]
        masks = [m for _, _, m in pairs]
        fns = line_eval.method_maps()
        rows = {m: line_eval.score_maps([fns[m](img) for _, img, _ in pairs], masks, nthresh) for m in methods}
        rows["learned"] = line_eval.score_maps([fn(img) for _, img, _ in pairs], masks, nthresh)
        out[name] = rows
    return out


@hookimpl
def clearance_register_line_detectors() -> list[BackendSpec]:
    if not torch_available():
        return []
    return [BackendSpec(LINE_DETECTOR, "learned", LearnedLineDetector,
                        "edge-assisted power line network (torch, shipped compact weights)", priority=PRIORITY)]


@hookimpl
def clearance_register_ground_segmenters() -> list[BackendSpec]:
    if not torch_available():
        return []
    return [BackendSpec(GROUND_SEGMENTER, "learned", LearnedGroundSegmenter,
                        "light-weight ground segmentation network (torch, shipped compact weights)",
                        priority=PRIORITY)]


# --------------------------------------------------------------------------
# measurement (python -m clearance_engine.plugins.learned ...)
# --------------------------------------------------------------------------

def evaluate_segmentation(weights: str | Path | None = None, aerial: Path | None = None,
                          cache: Path | None = None, limit: int | None = None) -> dict:
    """``{data set: {backend: SegmentationScores}}`` on the hold-outs of
    :mod:`clearance_engine.plugins.learned.seg_train` (synthetic world seeds
    ``TEST_SEEDS`` at 1280x960; aerial-seg tile4), learned beside classical."""
    from ..evaluation import segmentation as seg_eval
    from ..ground_segmentation import ClassicalGroundSegmenter
    from . import seg_train

    backends = {"classical": ClassicalGroundSegmenter(), "learned": LearnedGroundSegmenter(weights)}
    synth = seg_train.heldout_synthetic(cache)[:limit]
    aer = list(seg_eval.iter_aerial(aerial or seg_train.SHARED_AERIAL, list(seg_train.AERIAL_TEST_TILES)))[:limit]
    return {"synthetic": {k: seg_eval.evaluate(b, synth) for k, b in backends.items()},
            "aerial-" + "+".join(seg_train.AERIAL_TEST_TILES): {k: seg_eval.evaluate(b, aer)
                                                                for k, b in backends.items()}}


def latency(repeats: int = 5) -> dict:
    """Median seconds per call of the learned and classical backends on a
    1280x960 upper image and a 512x512 lower image (random content; the
    networks' cost does not depend on it)."""
    import time

    from ..ground_segmentation import ClassicalGroundSegmenter
    from ..line_detection import ClassicalLineDetector

    rng = np.random.default_rng(0)
    upper = rng.integers(0, 255, (960, 1280, 3), dtype=np.uint8)
    lower = rng.integers(0, 255, (512, 512, 3), dtype=np.uint8)
    cases = {"line learned 1280x960": (LearnedLineDetector().detect, upper),
             "line classical 1280x960": (ClassicalLineDetector().detect, upper),
             "seg learned 512x512": (LearnedGroundSegmenter().segment, lower),
             "seg classical 512x512": (ClassicalGroundSegmenter().segment, lower)}
    out = {}
    for name, (fn, img) in cases.items():
        fn(img)                                   # warm-up
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn(img)
            ts.append(time.perf_counter() - t)
        out[name] = float(np.median(ts))
    return out


def main(argv=None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m clearance_engine.plugins.learned")
    sub = ap.add_subparsers(dest="what", required=True)
    d = sub.add_parser("detection", help="PLD-UAV scores, learned beside classical / Canny / LSD")
    d.add_argument("root", type=Path)
    d.add_argument("--weights", type=Path, default=None)
    d.add_argument("--subsets", default=None, help="e.g. PLDM (the subset the weights did not see)")
    d.add_argument("--limit", type=int, default=None)
    d.add_argument("--nthresh", type=int, default=99)
    d.add_argument("--methods", default="ours,canny,lsd", help="classical methods scored beside it")
    s = sub.add_parser("segmentation", help="hold-out mIoU, learned beside classical")
    s.add_argument("--weights", type=Path, default=None)
    s.add_argument("--cache", type=Path, default=None)
    s.add_argument("--limit", type=int, default=None)
    t = sub.add_parser("latency", help="CPU seconds per image")
    t.add_argument("--threads", type=int, default=None)
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    import torch

    cv2.setNumThreads(1)
    if args.what == "detection":
        torch.set_num_threads(1)
        from ..evaluation.detection import format_table
        subsets = args.subsets.split(",") if args.subsets else None
        print(f"weights {args.weights or LINE_WEIGHTS}")
        print(format_table(evaluate_detection(args.root, args.weights, tuple(m for m in args.methods.split(",") if m),
                                            limit=args.limit, subsets=subsets, nthresh=args.nthresh)))
    elif args.what == "segmentation":
        torch.set_num_threads(1)
        from clearance_engine.evaluation.metrics_segmentation import format_table
        for ds, rows in evaluate_segmentation(args.weights, cache=args.cache, limit=args.limit).items():
            print(f"== {ds} (weights {args.weights or SEG_WEIGHTS})")
            print(format_table(rows))
    else:
        if args.threads:
            torch.set_num_threads(args.threads)
        print(f"torch threads {torch.get_num_threads()}")
        for k, v in latency().items():
            print(f"{k:<26} {v:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
