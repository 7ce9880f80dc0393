"""Line detection per appearance family (issue 21): recall and precision of the
default detector's centrelines against the renderer's conductor masks.

    .venv/bin/python benchmarks/detection_families.py [--families default grass ...]
        [--seeds 1 2 3] [--profiles survey published] [--keyframes 2] [--effects none|ordinary|random]
        [--backend NAME]

Per family, scene (farmland; village for plain-roofs), seed and profile,
both left cameras (cam0, cam2: which pair sees the conductors depends on the
profile; an image without any still counts for precision) are rendered at 1280x960 at each of ``--keyframes``
key frames, with the sensor finish and the chosen camera effects, and the
registry's default line detector (or --backend) runs on it.
- recall: of the true centreline (the thinned skeleton of the mask, a
  bundle's strands first closed into one band, 11 px) where the conductor
  is wider than 2.5 px (twice the mask's distance transform), the
  share within 3 px of a detected centreline pixel;
- precision: of the detected centreline pixels, the share within 3 px of
  the conductor mask (a thin conductor found counts as found).
Pooled over the seeds and key frames of a family (pixels, not images).
Targets: recall >= 0.95 and precision >= 0.95. Held-back families
(docs/results/README.md) are refused unless --held-back is given: they are
reported once, after the fixes.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from clearance_engine.fixtures import effects as fx  # noqa: E402
from clearance_engine.fixtures import families as fam  # noqa: E402
from clearance_engine.fixtures import render as rnd  # noqa: E402
from clearance_engine.fixtures import sim  # noqa: E402
from clearance_engine.fixtures.world import build_world  # noqa: E402

DEVELOPMENT, HELD_BACK = fam.DEVELOPMENT, fam.HELD_BACK
SCENE_OF = {"plain-roofs": "village", "water-glint": "riverhill"}
TOL_PX, MIN_WIDTH_PX = 3.0, 2.5
BUNDLE_CLOSE_PX = 11


def frames(family: str, seed: int, profile: str, keyframes: int, effects: str):
    """(image BGR uint8, conductor mask bool) of both left cameras (cam0 of
    the upper pair, cam2 of the lower) at each key frame, finished as the
    simulator finishes them (``random``: drawn per pair, sim.camera_effects_at)."""
    world = build_world(SCENE_OF.get(family, "farmland"), seed, family=family)
    rig = sim.build_rig(sim.rig_spec(profile), 1.0, seed)
    fixed = fx.effects_named(effects)
    kfs = sim.plan_flight(world, profile, keyframes, 1, seed=seed)
    for k, kf in enumerate(kfs):
        g = world.pose_to_geodetic(kf.position_world, kf.R_world_body)
        lefts = (rig.cameras[0], rig.cameras[2])
        cleans = [rnd.render(world, rnd.view_for(world, cam, *g)) for cam in lefts]
        drawn = None if fixed is not None else sim.camera_effects_at(world, rig, kfs, k, seed,
                                                                      [c.depth for c in cleans])
        for cam, clean in zip(lefts, cleans):
            rng = np.random.default_rng([seed, 13, kf.index, cam.index])
            eff = fixed if fixed is not None else drawn[cam.index]
            image = (rnd.finish(clean.image, rng) if eff == fx.PRESETS["none"]
                     else fx.apply_effects(clean.image, eff, rng))
            yield image, np.asarray(clean.conductor_mask, bool)


def score(centreline: np.ndarray, mask: np.ndarray) -> tuple[int, int, int, int]:
    """(true centreline px found, true centreline px, detected px near the mask, detected px)."""
    # a bundle is one conductor: its sub-conductors' strands (0.4 m apart, a
    # few px at the ranges flown) are closed into one band first
    m8 = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE,
                          cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (BUNDLE_CLOSE_PX, BUNDLE_CLOSE_PX)))
    skeleton = cv2.ximgproc.thinning(m8 * 255) > 0
    width = 2.0 * cv2.distanceTransform(m8, cv2.DIST_L2, 5)
    truth = skeleton & (width > MIN_WIDTH_PX)
    det = np.asarray(centreline, bool)
    to_det = cv2.distanceTransform((~det).astype(np.uint8), cv2.DIST_L2, 5)
    to_mask = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    return (int((truth & (to_det <= TOL_PX)).sum()), int(truth.sum()),
            int((det & (to_mask <= TOL_PX)).sum()), int(det.sum()))


def detector(name: str | None, **options):
    from clearance_engine import backends as bk
    from clearance_engine.pluginmanager import build_registry
    return build_registry().create(bk.LINE_DETECTOR, name, **options)      # None: the registry's default


def _settings(texts: list[str]) -> list[dict]:
    """--option KEY=V1,V2 ...: one detector per value (the first option's
    values; a second option multiplies them)."""
    settings = [{}]
    for text in texts:
        key, _, values = text.partition("=")
        settings = [dict(s, **{key: float(v)}) for s in settings for v in values.split(",")]
    return settings


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", nargs="+", default=list(DEVELOPMENT))
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    ap.add_argument("--profiles", nargs="+", default=["survey", "published"], choices=["survey", "published"])
    ap.add_argument("--keyframes", type=int, default=2)
    ap.add_argument("--effects", default="none", help="none, ordinary or random (fixtures.effects)")
    ap.add_argument("--backend", help="line detector (default: the registry's)")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=V1,V2",
                    help="detector option values to compare on the same renders (repeatable)")
    ap.add_argument("--held-back", action="store_true", help="allow held-back families (report once)")
    args = ap.parse_args(argv)
    unknown = [f for f in args.families if f not in fam.FAMILIES]
    if unknown:
        ap.error(f"unknown families {unknown}: {', '.join(fam.FAMILIES)}")
    held = [f for f in args.families if f in HELD_BACK]
    if held and not args.held_back:
        ap.error(f"held-back families {held}: reported once, after the fixes (--held-back)")
    settings = _settings(args.option)
    dets = [detector(args.backend, **o) for o in settings]
    print("| family | profile | option | recall | precision | true px | detected px | images |\n"
          "|---|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for family in args.families:
        for profile in args.profiles:
            tot = np.zeros((len(dets), 4), np.int64)
            n = 0
            for seed in args.seeds:
                for image, mask in frames(family, seed, profile, args.keyframes, args.effects):
                    for i, det in enumerate(dets):
                        tot[i] += score(det.detect(image)[1], mask)
                    n += 1
            for o, t in zip(settings, tot):
                recall = t[0] / t[1] if t[1] else float("nan")
                precision = t[2] / t[3] if t[3] else float("nan")
                opt = ", ".join(f"{k}={v:g}" for k, v in o.items()) or "default"
                print(f"| {family} | {profile} | {opt} | {recall:.3f} | {precision:.3f} | {t[1]} | {t[3]} | {n} |",
                      flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s; tolerance {TOL_PX:g} px, true centreline where wider than "
          f"{MIN_WIDTH_PX:g} px; effects {args.effects}; seeds {args.seeds}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
