"""Benchmark of the classical ground segmenter: time per 1280x960 frame.

Real overhead photos (../shared/data/aerial-seg, Humans in the Loop / MBRSC)
resized to 1280x960, the size of a flight's lower camera; without the data,
a synthetic textured image. The segmenter works at ``work_long_side`` px
(shipped: 320) and resizes its vote back to the input size.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_segmentation.py [--images 8] [--runs 3] [--threads 1]

Prints the median and 90th percentile wall time of ``segment()``, its
median CPU time (process time over all threads: with ``--threads 1`` the
wall time of an otherwise idle core), and the
share of its stages (downscale + features, MLP + softmax, vote, upscale +
argmax). The machine's load average is printed too: timings on a shared
machine are only comparable at similar load.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from clearance_engine.plugins import ground_segmentation as gs

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aerial-seg"
SIZE = (1280, 960)


def images(n: int) -> list[np.ndarray]:
    paths = sorted(DATA.glob("tile*/images/*.jpg"))
    paths = paths[:: max(1, len(paths) // max(n, 1))][:n]
    out = [cv2.resize(cv2.imread(str(p)), SIZE, interpolation=cv2.INTER_LINEAR) for p in paths]
    if not out:
        rng = np.random.default_rng(0)
        img = cv2.GaussianBlur(rng.uniform(40, 220, (SIZE[1], SIZE[0], 3)).astype(np.float32), (0, 0), 3)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def stages(seg: gs.ClassicalGroundSegmenter, img: np.ndarray) -> dict[str, float]:
    """The stages of ``segment()``, timed one by one."""
    p = seg.params
    t = [time.perf_counter()]
    feat = gs.feature_planes(img, p.work_long_side, p.scales_px)
    if p.mlp_stride > 1:
        feat = gs._pool(feat, p.mlp_stride)
    t.append(time.perf_counter())
    F, h, w = feat.shape
    e = gs.mlp_scores_planar(feat.reshape(F, -1), p)
    e -= np.maximum.reduce(e, axis=0)
    np.exp(e, out=e)
    e /= np.add.reduce(e, axis=0)
    prob = e.reshape(-1, h, w)
    t.append(time.perf_counter())
    for k in range(prob.shape[0]):
        cv2.blur(prob[k], (seg.smooth_px, seg.smooth_px), dst=prob[k], borderType=cv2.BORDER_REFLECT)
    t.append(time.perf_counter())
    seg.classes_at(prob, img.shape[:2])
    t.append(time.perf_counter())
    names = ("features", "mlp_softmax", "vote", "upscale_argmax")
    return {n: t[i + 1] - t[i] for i, n in enumerate(names)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=8)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's).")
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    seg = gs.ClassicalGroundSegmenter()
    imgs = images(args.images)
    print(f"{len(imgs)} images ({'aerial-seg' if DATA.is_dir() else 'synthetic'}) at {SIZE[0]}x{SIZE[1]}, "
          f"{args.runs} runs each, work_long_side {seg.params.work_long_side}, mlp_stride {seg.params.mlp_stride}, "
          f"cv2 threads {cv2.getNumThreads()}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    seg.segment(imgs[0])                                  # warm-up
    times, cpu = [], []
    for img in imgs:
        for _ in range(args.runs):
            t, c = time.perf_counter(), time.process_time()
            seg.segment(img)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
    times.sort()
    p90 = times[min(len(times) - 1, math.ceil(0.9 * len(times)) - 1)]
    print(f"segment(): median {statistics.median(times) * 1e3:6.1f} ms, p90 {p90 * 1e3:6.1f} ms per frame "
          f"(wall); CPU time median {statistics.median(cpu) * 1e3:6.1f} ms (all threads)")
    st = [stages(seg, img) for img in imgs]
    total = sum(sum(d.values()) for d in st)
    print("stages: " + ", ".join(f"{k} {100 * sum(d[k] for d in st) / total:.0f} %" for k in st[0]))


if __name__ == "__main__":
    main()
