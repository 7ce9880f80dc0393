"""The classical ground segmenter per appearance family (issue 21), on held-out seeds only.

Per development family (fixtures/families.py; the held-back ones are never
rendered here): the lower-left camera (cam2) of every scene in both flight
profiles, world seeds ``seg_train.TEST_SEEDS`` (training uses others), one
key frame each, rendered at half size (the segmenter works at 320 px
anyway), without and with camera effects (fixtures/effects.py, drawn per
view). Side passes (fixtures/side_scene.py, the lower pair at -35 deg, a
tiled building or a tall tree beside the far circuit): seeds
``seg_train.SIDE_TEST_SEEDS`` (benchmarks/side_pass.py flies 0-5; training
6-9), two key frames, for a few families.

Per row: mIoU and per-class IoU (pixels pooled over the row's views; "-"
where the class is absent), and the confusions that reach the findings:
roof pixels (building pixels on the top surface, not walls) read as road
and as tree, share of roof pixels.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/segmentation_families.py \\
        [--weights A.npz [B.npz ...]] [--cache /tmp/segfam] [--latency]

With several weights files, one table each (same views). ``--latency``:
median time of ``segment()`` on 1280x960 renders, the weights interleaved in
one run, and the ratio to the first.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from clearance_engine.errors import ClearanceError
from clearance_engine.evaluation.metrics_segmentation import confusion_matrix, mean_iou, per_class_iou
from clearance_engine.plugins import ground_segmentation as gs
from clearance_engine.plugins.learned import seg_train

SIDE_FAMILIES = ("default", "plain-roofs", "low-sun")
SCENES = ("farmland", "village", "riverhill")
PROFILES = ("survey", "published")


def view_sets(cache: Path | None) -> dict[str, list[seg_train.View]]:
    """Row name -> its held-out views (both effect modes rendered)."""
    modes = seg_train.EFFECT_MODES
    rows = {}
    for fam in seg_train.DEV_FAMILIES:
        views = []
        for scene in SCENES:
            for seed in seg_train.TEST_SEEDS:
                for prof in PROFILES:
                    views += seg_train.cached_views(cache, f"{fam}-{scene}-s{seed}-{prof}", partial(
                        seg_train.lower_views, scene, seed, prof, 1, 4.0, 0.5, family=fam, effects=modes))
        rows[fam] = views
    for fam in SIDE_FAMILIES:
        views = []
        for seed in seg_train.SIDE_TEST_SEEDS:
            for obj in seg_train.SIDE_OBJECTS:
                views += seg_train.cached_views(cache, f"side-{fam}-{obj}-s{seed}", partial(
                    seg_train.side_views, seed, obj, 2, 4.0, 0.5, family=fam, effects=modes))
        rows[f"side pass: {fam}"] = views
    return rows


def score_rows(seg, rows: dict[str, list[seg_train.View]]) -> list[dict]:
    """One result per (row, effects mode): confusion, IoU, roof confusions."""
    out = []
    for name, views in rows.items():
        for mode in seg_train.EFFECT_MODES:
            cm = np.zeros((gs.NUM_CLASSES, gs.NUM_CLASSES), np.int64)
            roof = np.zeros(gs.NUM_CLASSES, np.int64)
            for v in views:
                pred = seg.segment(v.images[mode])
                cm += confusion_matrix(v.classes, pred)
                roof += np.bincount(pred[v.roof], minlength=gs.NUM_CLASSES)
            out.append({"row": name, "effects": mode, "cm": cm, "iou": per_class_iou(cm), "miou": mean_iou(cm),
                        "roof_px": int(roof.sum()), "roof_road": roof[3] / max(1, roof.sum()),
                        "roof_tree": roof[1] / max(1, roof.sum())})
    return out


def pooled(results: list[dict], mode: str, side: bool) -> dict:
    sel = [r for r in results if r["effects"] == mode and r["row"].startswith("side pass") == side]
    cm = sum(r["cm"] for r in sel)
    n = sum(r["roof_px"] for r in sel)
    return {"row": f"pooled {'side passes' if side else 'families'}", "effects": mode, "iou": per_class_iou(cm),
            "miou": mean_iou(cm), "roof_px": n, "roof_road": sum(r["roof_road"] * r["roof_px"] for r in sel) / max(1, n),
            "roof_tree": sum(r["roof_tree"] * r["roof_px"] for r in sel) / max(1, n)}


def table(results: list[dict]) -> str:
    def c(v):
        return "-" if not np.isfinite(v) else f"{v:.3f}"

    lines = ["| row | effects | mIoU | other | tree | building | road | river | roof->road | roof->tree |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    extra = [pooled(results, m, s) for s in (False, True) for m in seg_train.EFFECT_MODES]
    for r in [*results, *extra]:
        lines.append(f"| {r['row']} | {r['effects']} | **{c(r['miou'])}** | " + " | ".join(c(v) for v in r["iou"])
                     + (f" | {r['roof_road']:.3f} | {r['roof_tree']:.3f} |" if r["roof_px"] else " | - | - |"))
    return "\n".join(lines)


def latency(segs: list, rows: dict[str, list[seg_train.View]], runs: int = 5) -> list[tuple[float, float]]:
    """(wall, CPU) median seconds of ``segment()`` per 1280x960 frame for each
    segmenter, interleaved (CPU time: the process's, steadier on a loaded machine)."""
    imgs = [cv2.resize(v.images["none"], (1280, 960), interpolation=cv2.INTER_LINEAR)
            for views in rows.values() for v in views[:1]]
    times = [[] for _ in segs]
    cpu = [[] for _ in segs]
    for s in segs:
        s.segment(imgs[0])                                  # warm-up
    for _ in range(runs):
        for img in imgs:
            for k, s in enumerate(segs):
                t, c = time.perf_counter(), time.process_time()
                s.segment(img)
                times[k].append(time.perf_counter() - t)
                cpu[k].append(time.process_time() - c)
    return [(statistics.median(t), statistics.median(c)) for t, c in zip(times, cpu)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, nargs="+", default=[gs.DEFAULT_WEIGHTS])
    ap.add_argument("--cache", type=Path, default=None, help="Folder to cache the renders in.")
    ap.add_argument("--latency", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    try:
        segs = [gs.ClassicalGroundSegmenter(w) for w in args.weights]
    except ClearanceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    t0 = time.perf_counter()
    rows = view_sets(args.cache)
    print(f"# views rendered or read in {time.perf_counter() - t0:.0f} s: "
          + ", ".join(f"{k} {len(v)}" for k, v in rows.items()))
    for w, seg in zip(args.weights, segs):
        print(f"\n## weights {w}\n")
        print(table(score_rows(seg, rows)))
    if args.latency:
        lat = latency(segs, rows)
        print(f"\n## latency, segment() per 1280x960 frame, median (load average {os.getloadavg()[0]:.2f})\n")
        for w, (t, c) in zip(args.weights, lat):
            print(f"- {w}: wall {t * 1e3:.1f} ms ({t / lat[0][0]:.2f}x the first), "
                  f"CPU {c * 1e3:.1f} ms ({c / lat[0][1]:.2f}x)")
    print(f"\n# {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
