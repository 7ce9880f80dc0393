"""The classical ground segmenter: shipped weights, API contract, accuracy on
held-out data, the training step, and the `segment` / `eval segmentation`
commands."""
from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from clearance_engine.backends import GroundSegmenter
from clearance_engine.errors import ClearanceError, PluginError
from clearance_engine.evaluation.metrics_segmentation import score
from clearance_engine.plugins import ground_segmentation as gs
from clearance_engine.plugins.evaluation import segmentation as seg_eval
from clearance_engine.plugins.learned import seg_train

cv2.setNumThreads(1)


@pytest.fixture(scope="module")
def seg():
    return gs.ClassicalGroundSegmenter()


@pytest.fixture(scope="module")
def aerial_holdout(shared_data):
    # tile4 is held out of the shipped weights' training (seg_train.AERIAL_TEST_TILES)
    return list(seg_eval.iter_aerial(shared_data / "aerial-seg", ["tile4"]))[:3]


@pytest.fixture(scope="module")
def synthetic_holdout():
    # world seed 10 is held out of training (seg_train.TEST_SEEDS); half size keeps it quick
    out = []
    for scene, profile in (("village", "survey"), ("riverhill", "survey")):   # all five classes
        out += seg_train.render_lower(scene, 10, profile, keyframes=1, spacing_m=4.0, scale=0.5)
    return out


def test_shipped_weights_are_small_and_consistent():
    assert gs.DEFAULT_WEIGHTS.is_file()
    assert gs.DEFAULT_WEIGHTS.stat().st_size <= 1_000_000
    p = gs.ClassicalParams.load(gs.DEFAULT_WEIGHTS)
    assert p.w1.shape[0] == len(gs.FEATURE_NAMES) and p.w2.shape[1] == 5
    assert np.isfinite(p.w1).all() and (p.std > 0).all()
    with np.load(gs.DEFAULT_WEIGHTS, allow_pickle=False) as z:
        assert "tile4" not in str(z["meta_training"]).split("aerial-seg")[1]   # the hold-out stays out


def test_weights_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "w.npz"
    bad.write_bytes(b"not an npz")
    with pytest.raises(PluginError, match="w.npz"):
        gs.ClassicalGroundSegmenter(bad)
    other = tmp_path / "other.npz"
    np.savez(other, format=np.array("something/1"))
    with pytest.raises(PluginError, match="not a ground_seg_classical/1"):
        gs.ClassicalGroundSegmenter(other)
    with pytest.raises(PluginError, match="smooth_px"):
        gs.ClassicalGroundSegmenter(smooth_px=0)


def test_save_load_roundtrip(tmp_path, seg):
    path = tmp_path / "copy.npz"
    seg.params.save(path, training="test")
    q = gs.ClassicalParams.load(path)
    np.testing.assert_array_equal(q.w1, seg.params.w1)
    assert q.scales_px == seg.params.scales_px and q.work_long_side == seg.params.work_long_side


@pytest.mark.parametrize("shape", [(37, 53, 3), (960, 1280, 3), (300, 200, 3)])
def test_segment_contract_shape_dtype_range(seg, shape):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    out = seg.segment(img)
    assert isinstance(seg, GroundSegmenter)
    assert out.shape == shape[:2] and out.dtype == np.uint8
    assert out.max() < 5


def test_bad_images_raise(seg):
    with pytest.raises(ClearanceError):
        seg.segment(np.zeros((10, 10), np.uint8))
    with pytest.raises(PluginError, match="uint8"):
        seg.segment(np.zeros((10, 10, 3), np.float32))


def test_registered_through_the_plugin_registry():
    from clearance_engine.pluginmanager import build_registry

    reg = build_registry()
    assert "classical" in reg.names("ground_segmenter")
    assert isinstance(reg.create("ground_segmenter", "classical"), GroundSegmenter)


def test_no_position_prior_a_flipped_image_gives_the_flipped_map(seg, aerial_holdout):
    # the vertical image position is not a feature: flipping commutes with segmenting
    # (on the full working grid; a stride-2 MLP grid would shift by a pixel)
    one = gs.ClassicalGroundSegmenter(dataclasses.replace(seg.params, mlp_stride=1))
    _, img, _ = aerial_holdout[0]
    a = one.probability_planes(img).argmax(axis=0)
    b = one.probability_planes(np.ascontiguousarray(img[::-1])).argmax(axis=0)[::-1]
    assert (a == b).mean() > 0.98
    # and the shipped stride-2 grid changes little against the full grid
    assert (seg.segment(img) == one.segment(img)).mean() > 0.9


def test_features_are_finite_and_scale_invariant_in_size(seg):
    rng = np.random.default_rng(2)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320, 3)).astype(np.float32), (0, 0), 2)
    base = np.clip(base, 0, 255).astype(np.uint8)
    f1 = gs.features(base, 320, seg.params.scales_px)
    f2 = gs.features(cv2.resize(base, (1280, 960), interpolation=cv2.INTER_LINEAR), 320, seg.params.scales_px)
    assert f1.shape == f2.shape == (240, 320, len(gs.FEATURE_NAMES))
    assert np.isfinite(f1).all()
    # colour planes agree after the round trip through the larger size
    assert np.abs(f1[..., :3] - f2[..., :3]).mean() < 0.02


def test_accuracy_on_held_out_synthetic_frames(seg, synthetic_holdout):
    s = score((t, seg.segment(img)) for _, img, t in synthetic_holdout)
    present = np.isfinite(s.iou)
    assert present[[0, 1, 2, 3, 4]].all()           # all five classes are in these views
    assert s.miou > 0.85, s.as_dict()          # measured 0.98 (docs/results/README.md#ground-segmentation: 0.98 on 24 frames)
    assert s.iou[0] > 0.9 and s.iou[4] > 0.85        # other, river


def test_accuracy_on_held_out_aerial_tile(seg, aerial_holdout):
    s = seg_eval.evaluate(seg, aerial_holdout)
    # a nadir satellite view is a domain shift; it must still beat chance (about 0.1) clearly
    assert s.miou > 0.28, s.as_dict()          # measured 0.37 on these 3 images
    assert s.iou[2] > 0.4                            # building


def test_training_is_deterministic_and_learns(synthetic_holdout):
    data = {"synthetic": synthetic_holdout[:2]}
    # 900 cells are one Adam step an epoch: 36 features need 200 of them (80 underfit: 0.45-0.86)
    p1 = seg_train.train(data, hidden=8, per_class=150, epochs=200, seed=3, log=lambda *_: None)
    p2 = seg_train.train(data, hidden=8, per_class=150, epochs=200, seed=3, log=lambda *_: None)
    # the same to float32 rounding: OpenCV's SIMD kernels (cv2.magnitude in the
    # gradient features) round the last bit by the buffers' memory alignment,
    # which differs from call to call (seen: 6e-8 in w1, one run in three)
    np.testing.assert_allclose(p1.w1, p2.w1, rtol=0, atol=1e-5)
    np.testing.assert_allclose(p1.w2, p2.w2, rtol=0, atol=1e-5)
    s = score((t, gs.ClassicalGroundSegmenter(p1).segment(img)) for _, img, t in synthetic_holdout[:2])
    assert s.accuracy > 0.7
    assert p1.n_features == len(gs.FEATURE_NAMES)


def test_weights_of_the_base_features_still_load_and_run(tmp_path, synthetic_holdout):
    # weights trained before issue 21 name the first 28 features only; the segmenter computes those
    p = seg_train.train({"synthetic": synthetic_holdout[:1]}, hidden=4, per_class=50, epochs=5, seed=1,
                        n_features=gs.BASE_FEATURES, log=lambda *_: None)
    p.save(tmp_path / "base.npz")
    q = gs.ClassicalParams.load(tmp_path / "base.npz")
    assert q.n_features == gs.BASE_FEATURES and q.w1.shape[0] == gs.BASE_FEATURES
    _, img, _ = synthetic_holdout[0]
    assert gs.ClassicalGroundSegmenter(q).segment(img).shape == img.shape[:2]


def test_aerial_colours_map_to_our_classes(shared_data):
    pal = seg_eval.aerial_palette(shared_data / "aerial-seg" / "mask_colors_actual.json")
    assert pal[(60, 16, 152)] == 2          # Building
    assert pal[(132, 41, 246)] == 0         # Land -> other
    assert pal[(110, 193, 228)] == 3        # Road
    assert pal[(254, 221, 58)] == 1         # Vegetation -> tree
    assert pal[(226, 169, 41)] == 4         # Water -> river
    assert pal[(155, 155, 155)] == 255      # Unlabeled: not scored
    m = np.array([[[152, 16, 60], [0, 0, 0]]], np.uint8)      # BGR; black is no class
    assert seg_eval.decode_color_mask(m, pal).tolist() == [[2, 255]]


# --------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------

def _plain_dataset(root, samples):
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    for k, (_, img, truth) in enumerate(samples):
        cv2.imwrite(str(root / "images" / f"f{k}.png"), img)
        cv2.imwrite(str(root / "masks" / f"f{k}.png"), truth)


def test_segment_command_writes_class_maps_at_input_size(tmp_path, synthetic_holdout):
    from clearance_engine.cli.segment import command

    _plain_dataset(tmp_path / "d", synthetic_holdout[:2])
    res = CliRunner().invoke(command, ["--images", str(tmp_path / "d" / "images"), "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    for k, (_, img, _) in enumerate(synthetic_holdout[:2]):
        m = cv2.imread(str(tmp_path / "o" / f"f{k}.png"), cv2.IMREAD_UNCHANGED)
        assert m.shape == img.shape[:2] and m.dtype == np.uint8 and m.max() < 5
    res = CliRunner().invoke(command, ["--images", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    assert res.exit_code != 0 and isinstance(res.exception, ClearanceError)


def test_eval_segmentation_command_on_a_plain_set(tmp_path, synthetic_holdout):
    from clearance_engine.cli.segment import eval_segmentation

    _plain_dataset(tmp_path / "d", synthetic_holdout[:2])
    res = CliRunner().invoke(eval_segmentation, [str(tmp_path / "d"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["kind"] == "plain" and doc["images"] == 2
    r = doc["backends"]["classical"]
    assert 0.5 < r["miou"] <= 1.0 and set(r["iou"]) == {"other", "tree", "building", "road", "river"}
    res = CliRunner().invoke(eval_segmentation, [str(tmp_path / "d")])
    assert "mIoU" in res.output and "classical" in res.output
    res = CliRunner().invoke(eval_segmentation, [str(tmp_path)])
    assert isinstance(res.exception, ClearanceError)
    res = CliRunner().invoke(eval_segmentation, [str(tmp_path / "d"), "--backend", "nope"])
    assert isinstance(res.exception, ClearanceError)


def test_eval_reads_a_single_aerial_tile_and_a_flight_folder(shared_data, tmp_path, synthetic_holdout):
    tile = shared_data / "aerial-seg" / "tile4"
    assert seg_eval.dataset_kind(tile) == "aerial"
    names = [n for n, _, _ in seg_eval.iter_dataset(tile, limit=2)]
    assert names == ["tile4/image_part_001", "tile4/image_part_002"]
    fl = tmp_path / "flight"
    _, img, truth = synthetic_holdout[0]
    for sub, arr in (("mav0/cam2/data", img), ("groundtruth/classes/cam2", truth)):
        (fl / sub).mkdir(parents=True)
        cv2.imwrite(str(fl / sub / "100.png"), arr)
    assert seg_eval.dataset_kind(fl) == "flight"
    (got,) = list(seg_eval.iter_dataset(fl))
    assert got[0] == "cam2/100" and (got[2] == truth).all()


# --------------------------------------------------------------------------
# appearance families (issue 21): held-out seeds only (seg_train.TEST_SEEDS, SIDE_TEST_SEEDS)
# --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def roof_views():
    # a grey gable roof of a side pass and the village's plain flat roofs (plain-roofs), and the
    # default tiled gable roof of a side pass; half size, as the training renders
    return (seg_train.side_views(10, "building", 1, 4.0, 0.5, family="plain-roofs")
            + seg_train.lower_views("village", 10, "survey", 1, 4.0, 0.5, family="plain-roofs")
            + seg_train.side_views(11, "building", 1, 4.0, 0.5))


def test_plain_and_tiled_roofs_are_building_not_road_or_tree(seg, roof_views):
    # the weights before issue 21 read 95 % of these plain roofs as road; now 3 % and 21 %
    for v in roof_views:
        assert v.roof.sum() > 5000, v.name
        pred = seg.segment(v.images["none"])[v.roof]
        assert (pred == 3).mean() < 0.3, (v.name, (pred == 3).mean())
        assert (pred == 1).mean() < 0.05, (v.name, (pred == 1).mean())
        assert (pred == 2).mean() > 0.7, (v.name, (pred == 2).mean())


def test_crop_rows_are_not_trees(seg):
    # oblique crop rows under the published rig: no tree in view (the weights before issue 21: 28 % tree)
    (v,) = seg_train.lower_views("riverhill", 11, "published", 1, 4.0, 0.5, family="croprows-oblique",
                                 effects=("none", "random"))
    assert not (v.classes == 1).any()
    for mode, img in v.images.items():
        pred = seg.segment(img)[v.classes == 0]
        assert (pred == 1).mean() < 0.05, (mode, (pred == 1).mean())


def test_held_back_families_are_never_rendered_for_training():
    from clearance_engine.fixtures.world import build_world

    world = build_world("farmland", 1)
    for fam in seg_train.HELD_BACK_FAMILIES:
        with pytest.raises(PluginError, match="held back"):
            seg_train.family_world(world, fam, 1)
    with pytest.raises(PluginError, match="development families"):
        seg_train.training_views([1], [], ["gravel"], seg_train.ViewPlan(1, 12.0, 1, 0.25))
    assert seg_train.family_world(world, "grass", 1).appearance.family == "grass"


def test_coherence_and_relative_texture_features():
    i = {n: k for k, n in enumerate(gs.FEATURE_NAMES)}
    yy, xx = np.mgrid[0:240, 0:320]
    stripes = (128 + 60 * np.sin(xx * 0.8 + yy * 0.3)).astype(np.uint8)
    noise = cv2.GaussianBlur(np.random.default_rng(0).uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 1.2)
    f_s = gs.feature_planes(np.dstack([stripes] * 3), 320)
    f_n = gs.feature_planes(np.dstack([np.clip(noise, 0, 255).astype(np.uint8)] * 3), 320)
    c = slice(40, 200), slice(60, 260)
    assert np.median(f_s[i["coherence_s2"]][c]) > 0.9           # stripes of one direction
    assert np.median(f_n[i["coherence_s2"]][c]) < 0.3           # isotropic texture
    # a texture relative to the image's own median: about 0 on a uniformly textured image
    assert abs(np.median(f_n[i["grad_s2_rel"]][c])) < 0.1
    # weights of the features before issue 21 still load and run
    assert gs.feature_planes(np.dstack([stripes] * 3), 320, n_features=gs.BASE_FEATURES).shape[0] == 28
    with pytest.raises(PluginError, match="n_features"):
        gs.feature_planes(np.dstack([stripes] * 3), 320, n_features=30)
