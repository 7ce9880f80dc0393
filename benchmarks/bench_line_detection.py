"""Benchmark of the classical power line detector: time per image.

Real PLD-UAV photos (../shared/data/pld-uav, Zhang et al. 2019, CC BY 4.0)
at their own size (540x360, or 360x540 turned to landscape) and upscaled to
1280x960 (the detector processes images above ``work_diag_px`` = 800 px
diagonal downscaled, so the upscaled run measures that path); without the
data, a synthetic textured image with four conductors.

    .venv/bin/python benchmarks/bench_line_detection.py [--images 12] [--runs 3] [--threads 1]

Prints the median and 90th percentile wall time and the median CPU time of
``detect()`` per image (probability map + centreline) at each size, and
the share of the detector's stages in one run.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from clearance_engine.plugins import line_detection as ld

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pld-uav"
SIZES = ((540, 360), (1280, 960))


def images(n: int) -> list[np.ndarray]:
    paths = sorted(DATA.glob("PLD*/images/*.jpg"))[:: max(1, 54 // max(n, 1))][:n]
    out = []
    for p in paths:
        img = cv2.imread(str(p))
        if img.shape[0] > img.shape[1]:
            img = cv2.rotate(img, cv2.ROTATE_90_CLOCKWISE)
        out.append(img)
    if not out:
        rng = np.random.default_rng(0)
        img = cv2.GaussianBlur(rng.uniform(60, 200, (360, 540)).astype(np.float32), (0, 0), 6)
        for y0, y1 in ((60, 100), (150, 180), (250, 270), (320, 300)):
            cv2.line(img, (0, y0), (539, y1), 20.0, 3)
        out.append(cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--images", type=int, default=12)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1,
                    help="cv2 threads (1: the cost on one core, as the pipeline budgets it)")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    det = ld.ClassicalLineDetector()
    base = images(args.images)
    print(f"{len(base)} images ({'PLD-UAV' if DATA.is_dir() else 'synthetic'}), "
          f"{args.runs} runs each, cv2 threads {cv2.getNumThreads()}")
    for w, h in SIZES:
        imgs = [cv2.resize(b, (w, h), interpolation=cv2.INTER_LINEAR) for b in base]
        det.detect(imgs[0])                              # warm-up
        times, cpu = [], []
        for img in imgs:
            for _ in range(args.runs):
                t, c = time.perf_counter(), time.process_time()
                det.detect(img)
                times.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
        times.sort()
        p90 = times[min(len(times) - 1, math.ceil(0.9 * len(times)) - 1)]
        # CPU time: what the detector itself costs when other processes
        # share the cores (wall time then includes their turns)
        print(f"{w}x{h}: median {statistics.median(times) * 1e3:7.1f} ms, "
              f"p90 {p90 * 1e3:7.1f} ms per image (wall); "
              f"median CPU {statistics.median(cpu) * 1e3:7.1f} ms")
    # stage split on one native-size image (the gray ridge filter alone; the
    # chroma pass costs about the same again)
    img = base[0]
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    p = det.params
    t0 = time.perf_counter()
    ld.ridge_response(gray, p.sigmas_px, p.edge_weight)
    t1 = time.perf_counter()
    lines, shape = det.detect_lines(img)
    t2 = time.perf_counter()
    ld.render(lines, shape)
    t3 = time.perf_counter()
    print(f"stages at {img.shape[1]}x{img.shape[0]}: gray ridge filter {(t1 - t0) * 1e3:.1f} ms; "
          f"detect_lines {(t2 - t1) * 1e3:.1f} ms ({len(lines)} lines); "
          f"render {(t3 - t2) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
