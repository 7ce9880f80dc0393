"""Accuracy vs distance and speed of the epipolar power line reconstructor.

Synthetic rectified 1280x960 pairs (B = 0.1 m): three sagging conductors
(a = 300 m) at depth Z in a vertical plane facing the camera, spaced so
they are ~250 px apart in the image, seen by a camera rolled ``--roll`` deg
(a horizontal conductor crosses the rows at about that angle), drawn as
anti-aliased polylines at 1/16 px, blurred into a probability map, thinned
into centrelines; ``--noise`` adds Gaussian noise to the probability maps
before thresholding and thinning (a second row per case).

For every f in --focals and Z in --depths it prints: conductors found /
drawn, points, the depth error on each point's own left ray (rms, 95th
percentile, max, m), the median reported sigma_Z (m), the share of points
within 3 sigma_Z, the chord-sag error of the catenary fits (max over the
conductors, m) and the median wall time of one ``reconstruct_lines`` call.

    .venv/bin/python benchmarks/bench_line_3d.py [--focals 1500 4267 6667]
        [--depths 10 20 30 40] [--roll 30] [--noise 0.05] [--runs 3]
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import cv2
import numpy as np

from clearance_engine.plugins.line_3d import EpipolarLineReconstructor

W, H, B = 1280, 960, 0.1


class Calib:
    def __init__(self, f):
        self.focal_px, self.cx_px, self.cy_px, self.baseline_m = f, W / 2, H / 2, B


def conductors(f, z, roll_deg, a_m=300.0):
    r = math.radians(roll_deg)
    up = np.array([math.sin(r), -math.cos(r), 0.0])
    along = np.array([math.cos(r), math.sin(r), 0.0])
    gap = 250.0 * z / f
    return [(np.array([0.0, 0.0, z]) + k * gap * up, along, up, a_m) for k in (-1, 0, 1)], up


def curve(c, s):
    o, u, up, a = c
    return o + s[:, None] * u + (a * (np.cosh(s / a) - 1))[:, None] * up


def in_view(c, cal, step=0.005):
    s = np.linspace(-150, 150, 6001)
    p = curve(c, s)
    x = cal.focal_px * p[:, 0] / p[:, 2] + cal.cx_px
    y = cal.focal_px * p[:, 1] / p[:, 2] + cal.cy_px
    ok = (x > -20) & (x < W + 20) & (y > -20) & (y < H + 20)
    if not ok.any():
        return np.zeros((0, 3))
    return curve(c, np.arange(s[ok].min() - 0.1, s[ok].max() + 0.1, step))


def draw(cs, cal, right, noise, rng):
    img = np.zeros((H, W), np.uint8)
    for c in cs:
        p = in_view(c, cal, 0.02)
        x = cal.focal_px * p[:, 0] / p[:, 2] + cal.cx_px
        y = cal.focal_px * p[:, 1] / p[:, 2] + cal.cy_px
        if right:
            x = x - cal.focal_px * cal.baseline_m / p[:, 2]
        pts = np.round(np.column_stack([x, y]) * 16).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, 255, 1, cv2.LINE_AA, 4)
    prob = cv2.GaussianBlur(img.astype(np.float32) / 255.0, (0, 0), 0.8)
    prob /= max(float(prob.max()), 1e-6)
    if noise > 0:
        prob = np.clip(prob + rng.normal(0, noise, prob.shape).astype(np.float32), 0, 1)
    centre = cv2.ximgproc.thinning(((prob > 0.3) * 255).astype(np.uint8)) > 0
    return prob, centre


def truth(res, cs, cal):
    x, y = res.pixels_left[:, 0], res.pixels_left[:, 1]
    ray = np.column_stack([(x - cal.cx_px) / cal.focal_px, (y - cal.cy_px) / cal.focal_px,
                           np.ones(len(x))])
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    best, zt, which = np.full(len(x), np.inf), np.full(len(x), np.nan), np.full(len(x), -1)
    for k, c in enumerate(cs):
        pts = in_view(c, cal)
        sq = (pts ** 2).sum(1)
        for i in range(0, len(x), 512):
            r = ray[i:i + 512]
            d2 = sq[:, None] - (pts @ r.T) ** 2
            j = d2.argmin(0)
            dist = np.sqrt(np.maximum(d2[j, np.arange(len(j))], 0))
            sel = dist < best[i:i + 512]
            best[i:i + 512][sel], zt[i:i + 512][sel], which[i:i + 512][sel] = dist[sel], pts[j[sel], 2], k
    return zt, which


def sag_error(res, cs, which):
    worst = 0.0
    for line in res.lines:
        ks = which[res.line_id == line.line_id]
        o, u, up, a = cs[int(np.bincount(ks).argmax())]
        ends = line.points_at(np.array([line.s_min_m, line.s_max_m]))
        s0, s1 = sorted((ends - o) @ u)
        s = np.linspace(s0, s1, 401)
        h = a * (np.cosh(s / a) - 1)
        true_sag = float(np.max(h[0] + (h[-1] - h[0]) * (s - s0) / (s1 - s0) - h))
        worst = max(worst, abs(line.sag_m - true_sag))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--focals", type=float, nargs="+", default=[1500.0, 4267.0, 6667.0])
    ap.add_argument("--depths", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0])
    ap.add_argument("--roll", type=float, default=30.0)
    ap.add_argument("--noise", type=float, default=0.05)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rec = EpipolarLineReconstructor()
    print(f"1280x960, B = {B} m, roll {args.roll} deg, 3 conductors a = 300 m; "
          f"errors in m on each point's own ray")
    print(f"{'f px':>6} {'Z m':>5} {'noise':>5} {'lines':>5} {'pts':>5} {'rms':>7} {'p95':>7} "
          f"{'max':>7} {'sigZ':>7} {'<3sig':>6} {'sag err':>7} {'ms':>6}")
    for f in args.focals:
        cal = Calib(f)
        for z in args.depths:
            cs, up = conductors(f, z, args.roll)
            for noise in sorted({0.0, args.noise}):
                pl, cl = draw(cs, cal, False, noise, rng)
                pr, cr = draw(cs, cal, True, noise, rng)
                times = []
                for _ in range(args.runs):
                    t0 = time.perf_counter()
                    res = rec.reconstruct_lines(cl, cr, cal, pl, pr, up_cam=up)
                    times.append(time.perf_counter() - t0)
                if len(res.points_cam) == 0:
                    print(f"{f:6.0f} {z:5.0f} {noise:5.2f} {0:>5} {0:>5}")
                    continue
                zt, which = truth(res, cs, cal)
                e = np.abs(res.points_cam[:, 2] - zt)
                print(f"{f:6.0f} {z:5.0f} {noise:5.2f} {len(res.lines):>3}/3 {len(e):5d} "
                      f"{math.sqrt(float(np.mean(e ** 2))):7.3f} {np.percentile(e, 95):7.3f} "
                      f"{e.max():7.3f} {np.median(res.sigma_z_m):7.3f} "
                      f"{np.mean(e < 3 * res.sigma_z_m):6.1%} {sag_error(res, cs, which):7.3f} "
                      f"{1000 * statistics.median(times):6.1f}")


if __name__ == "__main__":
    main()
