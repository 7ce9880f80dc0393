"""Training of the shipped ``classical`` ground segmentation weights.

Run (about 13 minutes on two CPU cores, most of it rendering 1536 views;
deterministic for a given ``--seed`` within a process, to float rounding
across processes; ``OMP_NUM_THREADS=1`` keeps numpy's BLAS from
oversubscribing a small machine)::

    OMP_NUM_THREADS=1 .venv/bin/python -m clearance_engine.plugins.learned.seg_train \\
        --out plugins/data/ground_seg_classical.npz --cache /tmp/segcache --workers 2

and the measurement on the hold-outs (synthetic world seeds ``TEST_SEEDS``,
full-size 1280x960 cam2 frames of the flights as ``sim`` plans them; aerial-seg
tile4)::

    OMP_NUM_THREADS=1 .venv/bin/python -m clearance_engine.plugins.learned.seg_train measure \\
        [--weights W] --cache /tmp/segcache

Data (nothing is read from the measurement hold-outs):

- synthetic: lower-left camera (cam2) renders of the fixtures world, all
  three scenes, both flight profiles, world seeds ``TRAIN_SEEDS`` (the
  measurement uses other seeds), key frames spread 12 m apart so the views
  cover the scene's objects, rendered at half size (640x480) and noised as
  a flight's images are; each view also with camera effects drawn for it
  (fixtures/effects.py);
- families: the same worlds in every other development appearance family
  (``DEV_FAMILIES``; the held-back ones are refused), two variants each;
- side: side passes (fixtures/side_scene.py) of ``SIDE_TRAIN_SEEDS`` in
  every development family (benchmarks/side_pass.py flies seeds 0-5, the
  family benchmark measures ``SIDE_TEST_SEEDS``);
- real: ../shared/data/aerial-seg tiles ``--aerial-tiles`` (default
  tile1-3; tile4 is held out for the measurement), colours mapped as in
  :mod:`clearance_engine.plugins.evaluation.segmentation`.

Cells of the MLP grid (2x2 blocks of the working image) are sampled
class-balanced per image, then a
2-layer MLP is fitted with Adam on class-weighted softmax cross-entropy.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from clearance_engine.errors import PluginError
from clearance_engine.evaluation.metrics_segmentation import IGNORE_INDEX
from clearance_engine.fixtures import families as looks

from ..evaluation import segmentation as seg_eval
from ..ground_segmentation import (
    BASE_FEATURES,
    DEFAULT_WEIGHTS,
    FEATURE_NAMES,
    NUM_CLASSES,
    ClassicalGroundSegmenter,
    ClassicalParams,
    _pool,
    feature_planes,
)

TRAIN_SEEDS = (1, 2, 3, 4)
TEST_SEEDS = (10, 11)
AERIAL_TRAIN_TILES = ("tile1", "tile2", "tile3")
AERIAL_TEST_TILES = ("tile4",)
REPO = Path(__file__).resolve().parents[2]
SHARED_AERIAL = REPO.parent / "shared" / "data" / "aerial-seg"


# --------------------------------------------------------------------------
# synthetic renders
# --------------------------------------------------------------------------

# never rendered for training nor looked at here (docs/results/README.md, "Appearance families")
HELD_BACK_FAMILIES = looks.HELD_BACK
# orthophoto paints a photo's roads, roofs and sea flat on ground whose class
# stays the world's: its class maps say "other" where the image shows a road
DEV_FAMILIES = tuple(f for f in looks.DEVELOPMENT if f != "orthophoto")
# side passes (fixtures/side_scene.py): benchmarks/side_pass.py flies seeds 0-5, so train and
# measure on others
SIDE_TRAIN_SEEDS = (6, 7, 8, 9)
SIDE_TEST_SEEDS = (10, 11)
SIDE_OBJECTS = ("building", "tall_tree")
EFFECT_MODES = ("none", "random")


@dataclass
class View:
    """One rendered lower-camera view: ``images`` per camera-effects mode
    (``none``: the renderer's noise only; ``random``: fixtures.effects drawn
    per view), the class map, and the roof pixels of the building class (the
    top surface, not the walls)."""

    name: str
    images: dict
    classes: np.ndarray
    roof: np.ndarray


def family_world(world, family: str, seed: int):
    """``world`` in the appearance ``family`` (development families only)."""
    if family in HELD_BACK_FAMILIES:
        raise PluginError(f"family {family!r} is held back: never rendered for training or tuning")
    if family == "default":
        return world
    ap = looks.appearance_for(family, seed)
    return dataclasses.replace(world, appearance=ap, sun_world=ap.sun_world(world.azimuth_rad, world.sun_world))


def render_views(world, spec, profile: str, seed: int, keyframes: int, spacing_m: float, scale: float, *,
                 name: str, camera: int = 2, effects=("none",), noise_seed: int = 0) -> list[View]:
    """Views of one lower camera along a flight plan of ``world`` with rig ``spec``."""
    from clearance_engine.fixtures import effects as fx
    from clearance_engine.fixtures import render as rnd
    from clearance_engine.fixtures import sim

    rig = sim.build_rig(spec, scale, seed)
    kfs = sim.plan_flight(world, profile, keyframes, 1, spacing_m=spacing_m, seed=seed)
    cam = rig.cameras[camera]
    out = []
    for kf in kfs:
        g = world.pose_to_geodetic(kf.position_world, kf.R_world_body)
        view = rnd.view_for(world, cam, *g)
        r = rnd.render(world, view)
        images = {}
        for mode in effects:
            rng = np.random.default_rng([noise_seed, seed, kf.index, camera])
            if mode == "none":
                images[mode] = rnd.finish(r.image, rng)
            elif mode == "random":
                eff = fx.sample_effects(np.random.default_rng([noise_seed, seed, 29, kf.index, camera]),
                                        focal_px=cam.intrinsics[0] / scale)
                images[mode] = fx.apply_effects(r.image, fx.scaled(eff, scale), rng)
            else:
                raise PluginError(f"camera effects mode {mode!r}: one of {EFFECT_MODES}")
        # roof pixels: building pixels whose 3D point is the top surface there
        dirs = rnd.pixel_rays(view) @ view.R_world_cam.T
        bld = r.classes == 2
        p = view.C_world + np.where(np.isfinite(r.depth), r.depth, 0.0)[..., None] * dirs
        roof = np.zeros_like(bld)
        if bld.any():
            top = world.surface(p[bld, 0], p[bld, 1])[0]
            roof[bld] = np.abs(p[bld, 2] - top) < 0.25
        out.append(View(f"{name}-k{kf.index}", images, r.classes.copy(), roof))
    return out


def lower_views(scene: str, seed: int, profile: str, keyframes: int, spacing_m: float, scale: float, *,
                family: str = "default", effects=("none",), camera: int = 2, noise_seed: int = 0,
                appearance_seed: int | None = None) -> list[View]:
    """Views of the lower camera of a ``scene`` flight in ``profile``, appearance ``family``
    (its variant of ``appearance_seed``, default the world's ``seed``)."""
    from clearance_engine.fixtures import sim
    from clearance_engine.fixtures.world import build_world

    aseed = seed if appearance_seed is None else appearance_seed
    world = family_world(build_world(scene, seed), family, aseed)
    tag = ("" if family == "default" else f"-{family}") + ("" if aseed == seed else f"-a{aseed}")
    return render_views(world, sim.rig_spec(profile), profile, seed, keyframes, spacing_m, scale,
                        name=f"{scene}-s{seed}-{profile}{tag}", camera=camera, effects=effects,
                        noise_seed=noise_seed)


def side_views(seed: int, obj: str, keyframes: int, spacing_m: float, scale: float, *, family: str = "default",
               effects=("none",), camera: int = 2) -> list[View]:
    """Views of the lower camera of a rendered side pass (survey rig, lower pair at
    SIDE_PASS_LOWER_PITCH_DEG, ``obj`` beside the far circuit), appearance ``family``."""
    from clearance_engine.fixtures import sim
    from clearance_engine.fixtures.side_scene import SIDE_PASS_LOWER_PITCH_DEG, side_pass_world

    world = family_world(side_pass_world(seed, obj), family, seed)
    spec = sim.rig_spec("survey", lower_pitch_deg=SIDE_PASS_LOWER_PITCH_DEG)
    tag = "" if family == "default" else f"-{family}"
    return render_views(world, spec, "survey", seed, keyframes, spacing_m, scale, name=f"side-{obj}-s{seed}{tag}",
                        camera=camera, effects=effects)


def cached_views(cache: Path | None, key: str, make) -> list[View]:
    """``make()``'s views, kept as ``cache``/``key``.npz (both effect modes) when ``cache`` is given."""
    path = cache / f"{key}.npz" if cache else None
    if path is not None and path.is_file():
        with np.load(path, allow_pickle=False) as z:
            return [View(str(n), {m: z[f"img{i}_{m}"] for m in EFFECT_MODES if f"img{i}_{m}" in z},
                         z[f"cls{i}"], z[f"roof{i}"]) for i, n in enumerate(z["names"])]
    views = make()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"names": np.array([v.name for v in views])}
        for i, v in enumerate(views):
            arrays.update({f"img{i}_{m}": img for m, img in v.images.items()})
            arrays[f"cls{i}"], arrays[f"roof{i}"] = v.classes, v.roof
        np.savez(path, **arrays)
    return views


def samples_of(views: list[View], mode: str = "none") -> list[seg_eval.Sample]:
    """(name, image, classes) samples of ``views`` in camera-effects ``mode``."""
    return [(f"{v.name}{'' if mode == 'none' else '-' + mode}", v.images[mode], v.classes) for v in views]


def render_lower(scene: str, seed: int, profile: str, keyframes: int, spacing_m: float, scale: float,
                 camera: int = 2, noise_seed: int = 0) -> list[seg_eval.Sample]:
    """Noised renders of one lower camera along a flight plan, with their class maps."""
    return samples_of(lower_views(scene, seed, profile, keyframes, spacing_m, scale, camera=camera,
                                  noise_seed=noise_seed))


def synthetic_set(seeds, keyframes: int, spacing_m: float, scale: float, cache_dir: Path | None = None,
                  log=print) -> list[seg_eval.Sample]:
    """All scenes x both profiles x ``seeds``; cached as .npz under ``cache_dir``."""
    from clearance_engine.fixtures.sim import PROFILES
    from clearance_engine.fixtures.world import SCENES

    out = []
    for scene in SCENES:
        for seed in seeds:
            for profile in PROFILES:
                key = f"{scene}-s{seed}-{profile}-k{keyframes}-d{spacing_m:g}-x{scale:g}"
                path = cache_dir / f"{key}.npz" if cache_dir else None
                if path is not None and path.is_file():
                    with np.load(path, allow_pickle=False) as z:
                        items = [(str(n), z[f"img{i}"], z[f"cls{i}"]) for i, n in enumerate(z["names"])]
                else:
                    t = time.perf_counter()
                    items = render_lower(scene, seed, profile, keyframes, spacing_m, scale)
                    log(f"rendered {key} in {time.perf_counter() - t:.1f} s")
                    if path is not None:
                        path.parent.mkdir(parents=True, exist_ok=True)
                        np.savez(path, names=np.array([n for n, _, _ in items]),
                                 **{f"img{i}": s[1] for i, s in enumerate(items)},
                                 **{f"cls{i}": s[2] for i, s in enumerate(items)})
                out.extend(items)
    return out


def _views_job(job):
    cache, key, make = job
    return cached_views(cache, key, make)


@dataclass(frozen=True)
class ViewPlan:
    """How many views: ``keyframes`` key frames ``spacing_m`` apart of the
    default look, ``family_keyframes`` of each other family, ``variants``
    appearance variants of a family, rendered at ``scale``."""
    keyframes: int
    spacing_m: float
    family_keyframes: int
    scale: float
    variants: int = 1


def training_views(seeds, side_seeds, families, plan: ViewPlan, effects=EFFECT_MODES,
                   cache_dir: Path | None = None, workers: int = 1, scenes=None,
                   log=print) -> dict[str, list[seg_eval.Sample]]:
    """The synthetic training domains, every view in each camera-effects mode of ``effects``
    (``plan``: how many, :class:`ViewPlan`):

    - ``synthetic``: the default look, ``scenes`` (default all) x both profiles x ``seeds``,
      ``keyframes`` key frames ``spacing_m`` apart;
    - ``families``: each other family of ``families``, the same worlds,
      ``family_keyframes`` key frames, ``variants`` variants of the family
      each (appearance seeds: the world's, then its + 100, + 200, ...);
    - ``side``: side passes of ``side_seeds`` (each object of SIDE_OBJECTS) in
      every family of ``families``, ``family_keyframes`` key frames 4 m apart
      (farmland worlds: only when ``scenes`` has farmland).
    """
    from concurrent.futures import ProcessPoolExecutor
    from functools import partial

    from clearance_engine.fixtures.sim import PROFILES
    from clearance_engine.fixtures.world import SCENES

    keyframes, spacing_m, family_keyframes, scale, variants = (
        plan.keyframes, plan.spacing_m, plan.family_keyframes, plan.scale, plan.variants)
    bad = sorted(set(families) - set(DEV_FAMILIES))
    if bad:
        raise PluginError(f"families {bad}: only development families {DEV_FAMILIES} may be trained on")
    jobs = {"synthetic": [], "families": [], "side": []}
    tag = "".join(m[0] for m in effects)
    scenes = SCENES if scenes is None else tuple(scenes)
    for scene in scenes:
        for seed in seeds:
            for prof in PROFILES:
                for fam in families:
                    kf, dom, nv = (keyframes, "synthetic", 1) if fam == "default" else \
                        (family_keyframes, "families", variants)
                    for v in range(nv):
                        aseed = seed + 100 * v
                        key = f"{fam}-{scene}-s{seed}-{prof}-k{kf}-d{spacing_m:g}-x{scale:g}-{tag}" + \
                            (f"-a{aseed}" if v else "")
                        jobs[dom].append((cache_dir, key, partial(
                            lower_views, scene, seed, prof, kf, spacing_m, scale, family=fam,
                            effects=tuple(effects), appearance_seed=aseed)))
    for seed in side_seeds if "farmland" in scenes else ():
        for obj in SIDE_OBJECTS:
            for fam in families:
                key = f"side-{fam}-{obj}-s{seed}-k{family_keyframes}-x{scale:g}-{tag}"
                jobs["side"].append((cache_dir, key, partial(side_views, seed, obj, family_keyframes, 4.0, scale,
                                                             family=fam, effects=tuple(effects))))
    out = {}
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        for dom, js in jobs.items():
            if not js:
                continue
            t = time.perf_counter()
            views = [v for vs in (pool.map(_views_job, js) if workers > 1 else map(_views_job, js)) for v in vs]
            out[dom] = [smp for m in effects for smp in samples_of(views, m)]
            log(f"{dom}: {len(views)} views x {len(effects)} effect modes in {time.perf_counter() - t:.0f} s")
    return out


# --------------------------------------------------------------------------
# pixel sampling and the MLP fit
# --------------------------------------------------------------------------

def sample_pixels(samples, work_long_side: int, scales_px, per_class: int, rng: np.random.Generator,
                  mlp_stride: int = 1, n_features: int = len(FEATURE_NAMES)) -> tuple[np.ndarray, np.ndarray]:
    """Class-balanced (N, F) features and (N,) labels: up to ``per_class``
    cells of every class present in each image, on the MLP grid the
    segmenter scores (the working image pooled by ``mlp_stride``)."""
    xs, ys = [], []
    for _, img, truth in samples:
        planes = feature_planes(img, work_long_side, scales_px, n_features)
        if mlp_stride > 1:
            planes = _pool(planes, mlp_stride)
        feat = np.moveaxis(planes, 0, -1)
        h, w = feat.shape[:2]
        lab = cv2.resize(truth, (w, h), interpolation=cv2.INTER_NEAREST) if truth.shape != (h, w) else truth
        # keep pixels whose 3x3 neighbourhood agrees: resampled boundaries are ambiguous
        lo = cv2.erode(lab, np.ones((3, 3), np.uint8))
        hi = cv2.dilate(lab, np.ones((3, 3), np.uint8))
        ok = (lo == hi) & (lab != IGNORE_INDEX)
        F = feat.shape[2]
        flat_f, flat_l = feat.reshape(-1, F), lab.reshape(-1)
        for k in range(NUM_CLASSES):
            idx = np.flatnonzero(ok.reshape(-1) & (flat_l == k))
            if len(idx) == 0:
                continue
            pick = rng.choice(idx, size=min(per_class, len(idx)), replace=False)
            xs.append(flat_f[pick])
            ys.append(flat_l[pick])
    return np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.int64)


def fit_mlp(x: np.ndarray, y: np.ndarray, hidden: int = 32, epochs: int = 40, batch: int = 2048,
            lr: float = 3e-3, weight_decay: float = 1e-4, seed: int = 0, sample_weight: np.ndarray | None = None,
            log=print) -> tuple[np.ndarray, ...]:
    """Adam on class-balanced softmax cross-entropy; returns (mean, std, w1, b1, w2, b2)."""
    rng = np.random.default_rng(seed)
    mean = x.mean(axis=0)
    std = x.std(axis=0) + 1e-6
    z = ((x - mean) / std).astype(np.float32)
    n, F = z.shape
    counts = np.bincount(y, minlength=NUM_CLASSES).astype(np.float64)
    cw = np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / NUM_CLASSES, 0.0)
    sw = cw[y] * (1.0 if sample_weight is None else sample_weight)
    sw = (sw / sw.mean()).astype(np.float32)
    params = [rng.normal(0, np.sqrt(2 / F), (F, hidden)).astype(np.float32), np.full(hidden, 0.01, np.float32),
              rng.normal(0, 1 / np.sqrt(hidden), (hidden, NUM_CLASSES)).astype(np.float32),
              np.zeros(NUM_CLASSES, np.float32)]
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    b1, b2, step = 0.9, 0.999, 0
    for ep in range(epochs):
        a = lr * 0.5 * (1 + np.cos(np.pi * ep / epochs))      # cosine decay
        order = rng.permutation(n)
        tot = 0.0
        for s in range(0, n, batch):
            i = order[s:s + batch]
            xb, yb, wb = z[i], y[i], sw[i]
            w1, c1, w2, c2 = params
            h = np.maximum(xb @ w1 + c1, 0.0)          # ReLU, as mlp_scores
            o = h @ w2 + c2
            o -= o.max(axis=1, keepdims=True)
            p = np.exp(o)
            p /= p.sum(axis=1, keepdims=True)
            tot += float(-(wb * np.log(p[np.arange(len(i)), yb] + 1e-9)).sum())
            g = p
            g[np.arange(len(i)), yb] -= 1.0
            g *= (wb / len(i))[:, None]
            gw2 = h.T @ g
            gc2 = g.sum(axis=0)
            gh = (g @ w2.T) * (h > 0)
            gw1 = xb.T @ gh
            gc1 = gh.sum(axis=0)
            step += 1
            for j, gr in enumerate((gw1 + weight_decay * w1, gc1, gw2 + weight_decay * w2, gc2)):
                m[j] = b1 * m[j] + (1 - b1) * gr
                v[j] = b2 * v[j] + (1 - b2) * gr * gr
                params[j] -= a * (m[j] / (1 - b1 ** step)) / (np.sqrt(v[j] / (1 - b2 ** step)) + 1e-8)
        if ep % 10 == 0 or ep == epochs - 1:
            log(f"epoch {ep + 1}/{epochs}: loss {tot / n:.4f}")
    return (mean, std, *params)


def train(samples_by_domain: dict[str, list], work_long_side: int = 320, scales_px=(5, 15, 41), hidden: int = 32,
          per_class: int | dict[str, int] = 600, epochs: int = 40, smooth_px: int = 3, mlp_stride: int = 2,
          seed: int = 0, n_features: int = len(FEATURE_NAMES), log=print
          ) -> ClassicalParams:
    """Fit weights on several domains; each domain weighs the same in the loss.
    Features are sampled on the grid the segmenter scores (``mlp_stride``);
    ``per_class``: cells per class and image, or per domain name (600 for a
    domain not named); ``n_features``: the first of FEATURE_NAMES to use
    (BASE_FEATURES: the features before issue 21)."""
    rng = np.random.default_rng(seed)
    xs, ys, ws = [], [], []
    for name, samples in samples_by_domain.items():
        k = per_class.get(name, 600) if isinstance(per_class, dict) else per_class
        x, y = sample_pixels(samples, work_long_side, scales_px, k, rng, mlp_stride, n_features)
        log(f"{name}: {len(samples)} images, {len(y)} pixels, per class {np.bincount(y, minlength=NUM_CLASSES)}")
        xs.append(x)
        ys.append(y)
        ws.append(np.full(len(y), 1.0 / len(y), np.float32))
    x, y, w = np.concatenate(xs), np.concatenate(ys), np.concatenate(ws)
    mean, std, w1, b1, w2, b2 = fit_mlp(x, y, hidden, epochs, seed=seed, sample_weight=w / w.mean(), log=log)
    return ClassicalParams(mean.astype(np.float32), std.astype(np.float32), w1, b1, w2, b2,
                           work_long_side=work_long_side, scales_px=tuple(scales_px), smooth_px=smooth_px,
                           mlp_stride=mlp_stride)


def heldout_synthetic(cache_dir: Path | None = None) -> list[seg_eval.Sample]:
    """The synthetic hold-out: every scene and profile of world seeds
    ``TEST_SEEDS``, the 2 central key frames of a flight plan (4 m apart), cam2,
    1280x960."""
    return synthetic_set(TEST_SEEDS, 2, 4.0, 1.0, cache_dir)


def measure_main(argv) -> int:
    from clearance_engine.evaluation.metrics_segmentation import format_table

    ap = argparse.ArgumentParser(prog="seg_train measure")
    ap.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS)
    ap.add_argument("--aerial", type=Path, default=SHARED_AERIAL)
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--smooth-px", type=int, default=None)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    seg = ClassicalGroundSegmenter(args.weights, args.smooth_px)
    rows = {"synthetic": seg_eval.evaluate(seg, heldout_synthetic(args.cache))}
    rows["aerial-" + "+".join(AERIAL_TEST_TILES)] = seg_eval.evaluate(
        seg, seg_eval.iter_aerial(args.aerial, list(AERIAL_TEST_TILES)))
    print(f"weights {args.weights}; synthetic seeds {TEST_SEEDS} (cam2, 1280x960), aerial-seg {AERIAL_TEST_TILES}")
    print(format_table(rows))
    return 0


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["measure"]:
        return measure_main(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_WEIGHTS)
    ap.add_argument("--aerial", type=Path, default=SHARED_AERIAL)
    ap.add_argument("--aerial-tiles", default=",".join(AERIAL_TRAIN_TILES))
    ap.add_argument("--train-seeds", default=",".join(map(str, TRAIN_SEEDS)))
    ap.add_argument("--side-seeds", default=",".join(map(str, SIDE_TRAIN_SEEDS)),
                    help="Side-pass world seeds ('' for none).")
    ap.add_argument("--families", default=",".join(DEV_FAMILIES),
                    help="Development appearance families to render ('default': the old training set).")
    ap.add_argument("--effects", default=",".join(EFFECT_MODES),
                    help="Camera-effects modes of every view: none, random (fixtures.effects, drawn per view).")
    ap.add_argument("--keyframes", type=int, default=7)
    ap.add_argument("--variants", type=int, default=2, help="Variants of each other family per world.")
    ap.add_argument("--family-keyframes", type=int, default=3, help="Key frames per world of the other families "
                    "and per side pass.")
    ap.add_argument("--spacing-m", type=float, default=12.0)
    ap.add_argument("--scale", type=float, default=0.5)
    ap.add_argument("--cache", type=Path, default=None, help="Folder to cache the renders in.")
    ap.add_argument("--workers", type=int, default=1, help="Render processes.")
    ap.add_argument("--hidden", type=int, default=32)
    ap.add_argument("--per-class", type=int, default=600)
    ap.add_argument("--family-per-class", type=int, default=200, help="Cells per class and image in the "
                    "families and side domains (more images each).")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--base-features", action="store_true", help="Only the features before issue 21.")
    ap.add_argument("--no-synthetic", action="store_true")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    seeds, side_seeds = _ints(args.train_seeds), _ints(args.side_seeds)
    tiles = [t for t in args.aerial_tiles.split(",") if t]
    families = [f for f in args.families.split(",") if f]
    effects = [m for m in args.effects.split(",") if m]
    # the measurement's hold-outs never go into training (side_pass.py flies side seeds 0-5)
    if set(seeds) & set(TEST_SEEDS) or set(tiles) & set(AERIAL_TEST_TILES) \
            or set(side_seeds) & {*SIDE_TEST_SEEDS, *range(6)} \
            or {s + 100 * v for s in seeds for v in range(args.variants)} & set(TEST_SEEDS):
        ap.error(f"seeds {TEST_SEEDS}, side seeds {(*range(6), *SIDE_TEST_SEEDS)} and tiles {AERIAL_TEST_TILES} "
                 "are held out for the measurement")
    if set(families) - set(DEV_FAMILIES) or set(effects) - set(EFFECT_MODES) or not effects:
        ap.error(f"--families: some of {', '.join(DEV_FAMILIES)}; --effects: some of {', '.join(EFFECT_MODES)}")
    domains = {}
    if not args.no_synthetic:
        plan = ViewPlan(args.keyframes, args.spacing_m, args.family_keyframes, args.scale, args.variants)
        domains = training_views(seeds, side_seeds, families, plan, effects, args.cache, args.workers)
    if tiles:
        domains["aerial-seg"] = list(seg_eval.iter_aerial(args.aerial, tiles))
    t_fit = time.perf_counter()
    params = train(domains, hidden=args.hidden, epochs=args.epochs, seed=args.seed,
                   n_features=BASE_FEATURES if args.base_features else len(FEATURE_NAMES),
                   per_class={"families": args.family_per_class, "side": args.family_per_class,
                              "synthetic": args.per_class, "aerial-seg": args.per_class})
    note = (f"synthetic seeds {args.train_seeds if not args.no_synthetic else '-'} (cam2, all scenes, both profiles, "
            f"{args.keyframes} key frames {args.spacing_m:g} m apart, scale {args.scale:g}); "
            f"families {','.join(families)} ({args.family_keyframes} key frames, {args.variants} variants); side-pass seeds "
            f"{args.side_seeds or '-'}; camera effects {','.join(effects)}; aerial-seg {','.join(tiles) or '-'}; "
            f"hidden {args.hidden}, per_class {args.per_class} / {args.family_per_class}, epochs {args.epochs}, "
            f"seed {args.seed}, features {params.n_features}")
    params.save(args.out, training=note, command=" ".join(["seg_train", *argv]))
    digest = hashlib.sha256(args.out.read_bytes()).hexdigest()[:12]
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes, {params.n_weights} weights, sha256 {digest}) "
          f"in {time.perf_counter() - t0:.0f} s (fit {time.perf_counter() - t_fit:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
