"""How far background texture pulls the conductors' sub-pixel centres (issue 4).

Paints a straight synthetic wire (box coverage of ``--width`` px, the
renderer's 0.6 px blur, gray level 45 like a rendered conductor) into real
rendered lower-left frames at known positions, then runs the pipeline's
centre estimator on it (onboard.pipeline.cross_profile, then the line
reconstructor's pixel chains and sub-pixel centres) from the true pixel
chain, and compares the centres with the painted axis:

    sd        px, spread of the centres' offsets across the wire
    block50   px, rms of the offsets' means over 50 px stretches: the part
              a line fit does not average away (what a disparity error is
              made of; a centre error s_n across a line crossing the rows at
              theta is s_n / sin(theta) along them)

On a uniform background (--uniform) a 3.5 px wire at 9 deg gives sd 0.037
px and block50 0.0045 px, against 0.13 / 0.066 px on the rendered frames:
the rest is texture. The painted wire is a flat box, a rendered
conductor a shaded cylinder, so compare estimators on whole flights too
(benchmarks/line_errors.py): a 1.0 px DoG centre does better than 0.7 px
here on 3.5 px wires, and worse on 7 of 8 rendered survey flights.

    .venv/bin/python benchmarks/line_centre_texture.py FLIGHT [FLIGHT ...]
    .venv/bin/python benchmarks/line_centre_texture.py FLIGHT --centre-px 1.0 --surround-px 4
    .venv/bin/python benchmarks/line_centre_texture.py FLIGHT --uniform     # no texture
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def paint(image, y0_px: float, angle_rad: float, width_px: float, level: float = 45.0):
    """``image`` (H, W, 3) with a wire along y = y0 + tan(angle) x."""
    import cv2

    from clearance_engine.fixtures.render import _coverage

    h, w = image.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    dist = np.abs(-xx * np.sin(angle_rad) + (yy - y0_px) * np.cos(angle_rad))
    cov = cv2.GaussianBlur(_coverage(dist, width_px).astype(np.float32), (0, 0), 0.6)[..., None]
    return np.clip(np.rint(image.astype(np.float32) * (1 - cov) + level * cov), 0, 255).astype(np.uint8)


def centre_offsets(image, y0_px: float, angle_rad: float, centre_px: float, surround_px: float):
    """Signed offsets (px, across the wire) of the estimated centres from the axis."""
    import clearance_engine.plugins.line_3d as line_3d
    from clearance_engine.onboard.pipeline import cross_profile

    h, w = image.shape[:2]
    xs = np.arange(w)
    ys = np.rint(y0_px + np.tan(angle_rad) * xs).astype(int)
    inside = (ys >= 3) & (ys < h - 3)
    chain = np.zeros((h, w), bool)
    chain[ys[inside], xs[inside]] = True
    prof = cross_profile(image, chain, centre_px, surround_px)
    curves = line_3d._curves(chain, prof, 20, line_3d.EpipolarParams())
    if not curves:
        return np.zeros(0)
    sub = max(curves, key=lambda c: len(c.sub)).sub
    off = (sub[:, 1] - (y0_px + np.tan(angle_rad) * sub[:, 0])) * np.cos(angle_rad)
    off = off[(sub[:, 0] > 20) & (sub[:, 0] < w - 20)]
    return off[np.abs(off - np.median(off)) < 1.0]        # a real wire crossed: not texture


def main(argv=None) -> int:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flights", nargs="+", type=Path, help="rendered flight folders")
    ap.add_argument("--frames", type=int, default=2, help="frames per flight (spread over the flight)")
    ap.add_argument("--width", type=float, action="append", help="wire width px (default 2, 3.5, 5)")
    ap.add_argument("--angle", type=float, action="append", help="deg to the rows (default 9, 30)")
    ap.add_argument("--centre-px", type=float, default=None)
    ap.add_argument("--surround-px", type=float, default=None)
    ap.add_argument("--uniform", action="store_true",
                    help="instead of the flights' frames, a uniform gray one with the renderer's sensor noise")
    args = ap.parse_args(argv)
    from clearance_engine.onboard.pipeline import PROFILE_CENTRE_PX, PROFILE_SURROUND_PX

    sc = args.centre_px if args.centre_px is not None else PROFILE_CENTRE_PX
    ss = args.surround_px if args.surround_px is not None else PROFILE_SURROUND_PX
    images = []
    if args.uniform:
        from clearance_engine.fixtures.render import finish

        # the noise is added after the wire is painted (paint_noisy below)
        images = [np.full((960, 1280, 3), 150, np.uint8)] * args.frames
    for flight in ([] if args.uniform else args.flights):
        files = sorted((flight / "mav0" / "cam2" / "data").glob("*.png"))
        if not files:
            print(f"{flight}: no mav0/cam2/data/*.png", file=sys.stderr)
            return 1
        pick = np.linspace(0, len(files) - 1, args.frames + 2)[1:-1].round().astype(int)
        images += [cv2.imread(str(files[i])) for i in pick]
    print(f"{len(images)} frames, DoG {sc:g} / {ss:g} px")
    for width in args.width or (2.0, 3.5, 5.0):
        for angle in args.angle or (9.0, 30.0):
            sd, blocks = [], []
            for img in images:
                h = img.shape[0]
                for y0 in np.linspace(0.25 * h, 0.8 * h, 4) + 0.37:
                    painted = paint(img, y0, np.radians(angle), width)
                    if args.uniform:
                        painted = finish(painted[..., ::-1].astype(np.float32), np.random.default_rng(len(sd)),
                                         blur_sigma_px=0.0)
                    off = centre_offsets(painted, y0, np.radians(angle), sc, ss)
                    if off.size < 100:
                        continue
                    sd.append(off.std())
                    blocks += [off[i:i + 50].mean() for i in range(0, off.size - 50, 50)]
            print(f"width {width:g} px, {angle:g} deg: sd {np.mean(sd):.3f} px, "
                  f"block50 {np.sqrt(np.mean(np.square(blocks))):.4f} px ({len(sd)} wires)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
