"""The renderer against its own geometry (small downscaled cameras)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from clearance_engine.fixtures import render as R
from clearance_engine.fixtures import sim
from clearance_engine.fixtures import world as W

SCALE = 0.25


@pytest.fixture(scope="module")
def setup():
    """farmland seed 0; per profile: rig, first key frame pose, the four clean renders."""
    w = W.build_world("farmland", 0)
    out = {}
    for profile in sim.PROFILES:
        rig = sim.build_rig(sim.rig_spec(profile), SCALE, seed=0)
        kf = sim.plan_flight(w, profile, keyframes=3)[1]
        pose = w.pose_to_geodetic(kf.position_world, kf.R_world_body)
        views = [R.view_for(w, cam, *pose) for cam in rig.cameras]
        out[profile] = (rig, pose, views, [R.render(w, v) for v in views])
    return w, out


def _visible(view, rend, pts, tol=0.01):
    """Pixels (rounded) of world points inside the image and not hidden behind the scene."""
    uv, z = view.project(pts)
    w, h = view.size
    u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (z > 1) & (u >= 2) & (u < w - 2) & (v >= 2) & (v < h - 2)
    u, v, z = u[ok], v[ok], z[ok]
    front = z <= rend.depth[v, u] * (1 + tol)
    return u[front], v[front], z[front]


@pytest.mark.parametrize("profile,pair", [("published", (0, 1)), ("survey", (2, 3))])
def test_true_conductor_points_land_on_conductor_pixels_in_both_eyes(setup, profile, pair):
    w, out = setup
    rig, pose, views, rends = out[profile]
    pts = np.concatenate([p for _, p in w.conductor_samples()])
    for k in pair:
        u, v, _ = _visible(views[k], rends[k], pts)
        assert len(u) > 50, f"cam{k} sees no conductor"
        on_mask = rends[k].conductor_mask[v, u]
        assert on_mask.mean() > 0.97, f"cam{k}: {on_mask.mean():.3f}"
        # and they are darker than the scene around them
        img = cv2.cvtColor(rends[k].image, cv2.COLOR_RGB2GRAY)
        bg = cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((15, 15), np.uint8))
        assert ((bg[v, u] - img[v, u]) > 6).mean() > 0.95


def test_conductor_width_is_the_true_projected_diameter():
    view = R.View(K=np.array([[1000.0, 0, 50], [0, 1000.0, 50], [0, 0, 1]]), dist=np.zeros(4), size=(101, 101),
                  R_world_cam=np.eye(3), C_world=np.zeros(3))
    for dia, depth in ((0.0268, 100.0), (0.0268, 8.0), (0.05, 10.0)):
        p0 = np.array([[-1.0, 0.013, depth]])
        p1 = np.array([[1.0, 0.013, depth]])
        idx, cov, _, z = R.raster_segments(view, p0, p1, np.array([dia]))
        img = np.zeros(101 * 101)
        np.maximum.at(img, idx, cov)
        column = img.reshape(101, 101)[:, 50]
        assert column.sum() == pytest.approx(dia * 1000.0 / depth, rel=1e-6)
        np.testing.assert_allclose(z, depth)


def test_a_3d_point_satisfies_the_rectified_epipolar_relation_and_both_eyes_agree(setup):
    w, out = setup
    for profile, (l, r) in (("survey", (2, 3)), ("published", (2, 3))):
        rig, pose, views, rends = out[profile]
        cl, cr = rig.cameras[l], rig.cameras[r]
        T = rig.T_right_left(1)
        size = tuple(cl.resolution)
        R1, R2, P1, P2, *_ = cv2.stereoRectify(cl.K, np.zeros(4), cr.K, np.zeros(4), size, T[:3, :3], T[:3, 3:].copy(),
                                               flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        # 3D points from the left eye's own depth map
        vl, ul = np.mgrid[10:size[1] - 10:7, 10:size[0] - 10:7]
        ul, vl = ul.ravel(), vl.ravel()
        d = rends[l].depth[vl, ul]
        rays = R.pixel_rays(views[l])[vl, ul]
        P = views[l].C_world + (d[:, None] * rays) @ views[l].R_world_cam.T
        uvl, _ = views[l].project(P)
        uvr, zr = views[r].project(P)
        np.testing.assert_allclose(uvl, np.column_stack([ul, vl]), atol=1e-6)
        a = cv2.undistortPoints(uvl.reshape(-1, 1, 2), cl.K, np.zeros(4), R=R1, P=P1).reshape(-1, 2)
        b = cv2.undistortPoints(uvr.reshape(-1, 1, 2), cr.K, np.zeros(4), R=R2, P=P2).reshape(-1, 2)
        np.testing.assert_allclose(a[:, 1], b[:, 1], atol=1e-6)           # same rectified row
        assert (a[:, 0] - b[:, 0] > 0).all()                               # positive disparity
        # the right eye renders the same surface there: same depth, same texture
        ur, vr = np.rint(uvr[:, 0]).astype(int), np.rint(uvr[:, 1]).astype(int)
        ok = (ur >= 1) & (ur < size[0] - 1) & (vr >= 1) & (vr < size[1] - 1)
        # (except at occlusion edges, where the nearest pixel may lie on the other surface)
        same = np.abs(rends[r].depth[vr[ok], ur[ok]] / zr[ok] - 1) < 0.02
        assert same.mean() > 0.98
        gl = rends[l].image[vl[ok], ul[ok]].mean(axis=1)
        gr = np.array([cv2.getRectSubPix(rends[r].image, (1, 1), (float(x), float(y)))[0, 0].mean()
                       for x, y in uvr[ok][:400]])
        corr = np.corrcoef(gl[:400], gr)[0, 1]
        assert corr > 0.9, f"{profile}: left/right texture correlation {corr:.2f}"


def test_class_map_is_the_world_class_under_each_pixel(setup):
    w, out = setup
    rig, pose, views, rends = out["survey"]
    view, rend = views[2], rends[2]
    v, u = np.mgrid[0:view.size[1]:3, 0:view.size[0]:3]
    u, v = u.ravel(), v.ravel()
    d = rend.depth[v, u]
    assert np.isfinite(d).all()                                  # the lower pair sees ground only
    P = view.C_world + (d[:, None] * R.pixel_rays(view)[v, u]) @ view.R_world_cam.T
    h, cls, _ = w.surface(P[:, 0], P[:, 1])
    top = np.abs(P[:, 2] - h) < 0.02                             # hit the top of what stands there
    assert top.mean() > 0.5
    assert (rend.classes[v, u][top] == cls[top]).mean() > 0.99
    assert (rend.classes[v, u] == W.TREE).any()
    up = rends[0]
    assert (up.classes == W.SKY).mean() > 0.9 and not np.isfinite(up.depth[up.classes == W.SKY]).any()


def test_terrain_hits_lie_on_the_exact_surface(setup):
    w, out = setup
    rig, pose, views, rends = out["published"]
    view, rend = views[2], rends[2]
    ground = rend.classes == W.OTHER
    v, u = np.nonzero(ground)
    P = view.C_world + (rend.depth[v, u][:, None] * R.pixel_rays(view)[v, u]) @ view.R_world_cam.T
    np.testing.assert_allclose(P[:, 2], w.terrain_height(P[:, 0], P[:, 1]), atol=2e-3)


def test_finish_blurs_adds_noise_and_is_reproducible():
    img = np.full((40, 60, 3), 120.0, np.float32)
    img[:, 30:] = 200.0
    a = R.finish(img, np.random.default_rng(5))
    b = R.finish(img, np.random.default_rng(5))
    c = R.finish(img, np.random.default_rng(6))
    assert a.dtype == np.uint8 and a.shape == (40, 60, 3)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert 1.0 < a[:, :20].std() < 6.0                            # sensor noise, not a flat field
    edge = a[:, 29:31, 1].mean(axis=0)
    assert 125 < edge[0] < 195 and 125 < edge[1] < 195            # the step is blurred


def test_radtan_distortion_is_rendered_as_opencv_projects_it():
    w = W.build_world("village", 2)
    from dataclasses import replace
    spec = replace(sim.rig_spec("survey"), distortion=(-0.25, 0.1, 0.001, -0.0007))
    rig = sim.build_rig(spec, SCALE, seed=2)
    kf = sim.plan_flight(w, "survey", keyframes=1, seed=2)[0]
    pose = w.pose_to_geodetic(kf.position_world, kf.R_world_body)
    cam = rig.cameras[2]
    view = R.view_for(w, cam, *pose)
    rays = R.pixel_rays(view)
    v, u = np.mgrid[0:240:17, 0:320:13]
    P = view.C_world + (rays[v.ravel(), u.ravel()] * 30.0) @ view.R_world_cam.T
    uv, _ = view.project(P)
    np.testing.assert_allclose(uv, np.column_stack([u.ravel(), v.ravel()]), atol=1e-6)   # rays invert projection
    pc = view.world_to_cam(P)
    ocv, _ = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion_coeffs))
    np.testing.assert_allclose(ocv.reshape(-1, 2), uv, atol=1e-6)
    rend = R.render(w, view)
    pts = np.concatenate([p for _, p in w.conductor_samples()])
    ocv, _ = cv2.projectPoints(view.world_to_cam(pts), np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion_coeffs))
    uv = ocv.reshape(-1, 2)
    z = view.world_to_cam(pts)[:, 2]
    uu, vv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (z > 1) & (uu >= 0) & (uu < 320) & (vv >= 0) & (vv < 240)
    assert ok.sum() > 50 and rend.conductor_mask[vv[ok], uu[ok]].mean() > 0.97
