"""Flight folders written by the simulator: format, ground truth, profiles, CLI."""
from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from clearance_engine import geometry
from clearance_engine.errors import ClearanceError
from clearance_engine.fixtures import render as R
from clearance_engine.fixtures import sim
from clearance_engine.fixtures import world as W
from clearance_engine.recording import load_rig, read_image_index, read_poses

CHECK_FLIGHT = Path(__file__).resolve().parents[2] / "shared" / "tools" / "check_flight.py"
SCALE = 0.25


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Small flights (320x240, 2 key frames x 2 frame sets): (scene, profile) -> FlightResult."""
    out = {}
    for scene, profile, seed in (("farmland", "published", 0), ("farmland", "survey", 0),
                                 ("village", "survey", 1), ("riverhill", "published", 2)):
        path = tmp_path_factory.mktemp(f"{scene}_{profile}")
        out[(scene, profile)] = sim.write_flight(path, scene, seed=seed, profile=profile, keyframes=2, scale=SCALE,
                                                 overwrite=True)
    return out


def _rows(path):
    with open(path) as f:
        lines = f.read().splitlines()
    return lines[0], [next(csv.reader([ln])) for ln in lines[1:] if ln.strip()]


@pytest.mark.skipif(not CHECK_FLIGHT.is_file(), reason="shared conformance check not present")
@pytest.mark.parametrize("key", [("farmland", "published"), ("farmland", "survey"), ("village", "survey"),
                                 ("riverhill", "published")])
def test_flight_passes_the_independent_conformance_check(flights, key):
    res = subprocess.run([sys.executable, str(CHECK_FLIGHT), str(flights[key].path)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.startswith("OK")


def test_folder_layout_is_the_format(flights):
    p = flights[("farmland", "survey")].path
    for k in range(4):
        rows = read_image_index(p / "mav0" / f"cam{k}")
        assert len(rows) == 4                                        # 2 key frames x 2 frame sets
        for ts, name in rows:
            img = cv2.imread(str(p / "mav0" / f"cam{k}" / "data" / name), cv2.IMREAD_UNCHANGED)
            assert img.shape == (240, 320, 3) and img.dtype == np.uint8
            m = cv2.imread(str(p / "groundtruth" / "masks" / f"cam{k}" / name), cv2.IMREAD_UNCHANGED)
            c = cv2.imread(str(p / "groundtruth" / "classes" / f"cam{k}" / name), cv2.IMREAD_UNCHANGED)
            assert m.shape == (240, 320) and set(np.unique(m)) <= {0, 255}
            assert c.shape == (240, 320) and set(np.unique(c)) <= {0, 1, 2, 3, 4, 255}
    assert (p / "corridor.yaml").is_file() and (p / "groundtruth" / "obstacles.csv").is_file()


def test_rig_yaml_round_trips_through_the_reader(flights):
    for (scene, profile), res in flights.items():
        rig = load_rig(res.path / "rig.yaml")
        assert len(rig) == 4 and not [n for n in rig.notes if "disagrees" in n]
        spec = sim.rig_spec(profile)
        for cam, want in zip(rig.cameras, res.rig.cameras):
            np.testing.assert_allclose(cam.T_cam_imu, want.T_cam_imu, atol=1e-15)
            assert cam.intrinsics == want.intrinsics and cam.resolution == (320, 240)
        for k, pair in enumerate((spec.upper, spec.lower)):
            left, right = rig.pair(k)
            pitch, yaw, roll = geometry.mounting_angles(left.T_cam_imu)
            assert (math.degrees(pitch), math.degrees(roll)) == pytest.approx((pair.pitch_deg, pair.roll_deg), abs=1e-9)
            T = rig.T_right_left(k)
            assert np.linalg.norm(T[:3, 3]) == pytest.approx(pair.baseline_m, rel=1e-9)
            np.testing.assert_allclose(T[:3, 3] / pair.baseline_m, [-1, 0, 0], atol=0.01)
            ang = math.degrees(math.acos((np.trace(T[:3, :3]) - 1) / 2))
            assert ang == pytest.approx(spec.misalign_deg, abs=1e-6)   # the written misalignment
            assert left.intrinsics[0] == pytest.approx(pair.focal_px * SCALE)
        np.testing.assert_allclose(rig[3].T_cn_cnm1, rig.T_right_left(1), atol=1e-12)


def test_groundtruth_clearance_is_altitude_minus_the_true_ground(flights):
    res = flights[("farmland", "survey")]
    header, rows = _rows(res.path / "groundtruth" / "conductors.csv")
    assert header == sim.CONDUCTORS_HEADER
    lat, lon, alt, galt, clr = (np.array([float(r[i]) for r in rows]) for i in (2, 3, 4, 5, 7))
    np.testing.assert_allclose(clr, alt - galt, atol=2e-4)
    assert {r[6] for r in rows} <= {"tree", "building", "road", "river", "other"}
    assert {r[0] for r in rows} == {c.id for c in res.world.conductors_of("T1-T2")}
    # ground altitude is the world's surface under each point, recomputed independently
    w = res.world
    sel = np.arange(0, len(rows), 7)
    p = w.geodetic_to_world(lat[sel], lon[sel], alt[sel])
    h, cls, _ = w.surface(p[:, 0], p[:, 1])
    _, _, gh = w.world_to_geodetic(np.column_stack([p[:, :2], h]))
    np.testing.assert_allclose(galt[sel], gh, atol=1e-3)
    assert [W.GROUND_CLASSES[c] for c in cls] == [rows[i][6] for i in sel]
    assert "tree" in {rows[i][6] for i in sel}


def test_obstacles_csv_names_the_one_violation(flights):
    for key, rule in ((("farmland", "survey"), "tree"), (("village", "survey"), "building")):
        res = flights[key]
        header, rows = _rows(res.path / "groundtruth" / "obstacles.csv")
        assert header == sim.OBSTACLES_HEADER
        bad = [r[0] for r in rows if float(r[4]) < W.RULE_M[r[1]]]
        assert bad == list(res.world.violating) and len(bad) == 1 and rule in bad[0][:4] + "building"
    header, rows = _rows(flights[("riverhill", "published")].path / "groundtruth" / "obstacles.csv")
    assert rows and all(float(r[4]) >= W.RULE_M[r[1]] for r in rows)
    assert "river" in {r[1] for r in rows}
    corridor = yaml.safe_load((flights[("village", "survey")].path / "corridor.yaml").read_text())
    assert corridor["line"]["profile"] == "rs2022-220kv" and corridor["crs"] == "EPSG:4979"
    assert len(corridor["conductors"]) == 28 and corridor["spans"][0]["area"] == "residential"


def test_pose_rows_bracket_every_frame_with_the_hover_pose(flights):
    res = flights[("village", "survey")]
    poses = read_poses(res.path / "mav0" / "pose" / "data.csv")
    ups = [ts for ts, _ in read_image_index(res.path / "mav0" / "cam0")]
    assert ups == [ts for ts, _ in read_image_index(res.path / "mav0" / "cam1")]   # a pair shares stamps
    lows = [ts for ts, _ in read_image_index(res.path / "mav0" / "cam2")]
    assert lows == [ts for ts, _ in read_image_index(res.path / "mav0" / "cam3")]
    assert all(0 < lo - up < sim.FRAME_PERIOD_NS for up, lo in zip(ups, lows))      # pairs not synchronous
    for kf in res.keyframes:
        g = res.world.pose_to_geodetic(kf.position_world, kf.R_world_body)
        for ts in (*kf.upper_ns, *kf.lower_ns):
            p = poses.at(ts)
            assert p is not None
            assert (p.lat_deg, p.lon_deg, p.alt_m) == pytest.approx(g[:3], abs=1e-12)
            assert abs(float(np.dot(p.q_body_to_ned, g[3]))) == pytest.approx(1.0, abs=1e-12)
    # key frames ~4 m apart, heading perpendicular to the line
    a, b = (kf.position_world for kf in res.keyframes)
    assert np.linalg.norm((b - a)[:2]) == pytest.approx(4.0, abs=0.01)
    heading = res.keyframes[0].R_world_body[:2, 0]
    assert abs(float(np.dot(heading / np.linalg.norm(heading), res.world.u))) < 0.05


def _min_distance_to_conductors(world, points):
    pts = np.concatenate([p for _, p in world.conductor_samples(step_m=0.25)])
    return min(float(np.linalg.norm(pts - p, axis=1).min()) for p in points)


@pytest.mark.parametrize("scene,seed", [("farmland", 0), ("village", 1), ("riverhill", 2)])
def test_survey_profile_sees_the_column_below_the_bottom_conductors_from_20_m(scene, seed):
    w = W.build_world(scene, seed)
    rig = sim.build_rig(sim.rig_spec("survey"), SCALE, seed)
    kfs = sim.plan_flight(w, "survey", keyframes=6, seed=seed)
    side = w.flight_side
    near_c = [c for c in w.conductors_of(w.flight_span) if c.phase == "C" and np.sign(c.offset_m) == side]
    for kf in kfs:
        g = w.pose_to_geodetic(kf.position_world, kf.R_world_body)
        centres = [kf.position_world] + [R.view_for(w, cam, *g).C_world for cam in rig.cameras]
        assert _min_distance_to_conductors(w, centres) > 20.0
        s, _ = w.xy_to_line(*kf.position_world[:2])
        for cam in rig.cameras[2:]:
            view = R.view_for(w, cam, *g)
            for c in near_c:
                top = w.conductor_points(c, [float(s) - c.span.tower_from.s_m])[0]
                column = top - np.outer(np.linspace(0.0, 9.0, 10), [0, 0, 1])
                uv, z = view.project(column)
                wd, ht = view.size
                assert (z > 0).all() and (uv[:, 1] > 0).all() and (uv[:, 1] < ht - 1).all(), cam.name


def _visible_in(world, view, point, tol=0.03):
    uv, z = view.project(point[None])
    wd, ht = view.size
    u, v = int(round(uv[0, 0])), int(round(uv[0, 1]))
    if not (z[0] > 0 and 0 <= u < wd and 0 <= v < ht):
        return False
    return abs(R.render(world, view).depth[v, u] / z[0] - 1) < tol


@pytest.mark.parametrize("scene,seed", [("farmland", 0), ("village", 1)])
def test_violation_closest_point_is_seen_by_the_lower_pair_only_in_the_survey_profile(scene, seed):
    w = W.build_world(scene, seed)
    ob = next(o for o in w.obstacle_clearances() if o["id"] == w.violating[0])
    point = ob["point_world"] + [0.0, 0.0, 0.01]
    seen = {}
    for profile in sim.PROFILES:
        rig = sim.build_rig(sim.rig_spec(profile), 0.15, seed)
        kfs = sim.plan_flight(w, profile, keyframes=2, seed=seed)
        seen[profile] = set()
        for kf in kfs:
            g = w.pose_to_geodetic(kf.position_world, kf.R_world_body)
            for cam in rig.cameras:
                if _visible_in(w, R.view_for(w, cam, *g), point):
                    seen[profile].add(cam.name)
    assert {"cam2", "cam3"} <= seen["survey"]
    assert not seen["published"]            # the published rig's blind band


def test_published_profile_flies_near_conductor_height_20_to_26_m_out():
    w = W.build_world("village", 4)
    kfs = sim.plan_flight(w, "published", keyframes=3, seed=4)
    side = w.flight_side
    for kf in kfs:
        s, n = w.xy_to_line(*kf.position_world[:2])
        assert 20.0 <= abs(float(n)) - W.GROUND_WIRE_OFFSET_M <= 26.0 and np.sign(n) == side
        assert _min_distance_to_conductors(w, [kf.position_world]) >= 20.0
        zb = w.conductor_z_at(float(s), "B", side)
        assert abs(kf.position_world[2] - zb) < 3.0


def test_rig_angles_are_parameters():
    spec = sim.RigSpec(upper=sim.PairSpec(0.025, 0.12, pitch_deg=8.0, roll_deg=-5.0),
                       lower=sim.PairSpec(0.016, 0.10, pitch_deg=-30.0, roll_deg=3.0, yaw_deg=2.0),
                       misalign_deg=0.1)
    rig = sim.build_rig(spec, 0.1)
    pitch, yaw, roll = (math.degrees(a) for a in geometry.mounting_angles(rig[2].T_cam_imu))
    assert (pitch, yaw, roll) == pytest.approx((-30.0, 2.0, 3.0), abs=1e-9)
    assert rig[0].resolution == (128, 96)


def test_cli_writes_a_flight_and_reports_user_errors(tmp_path):
    from clearance_engine.cli.sim import PROFILES, SCENES, command

    assert SCENES == W.SCENES and PROFILES == sim.PROFILES
    out = tmp_path / "f"
    runner = CliRunner()
    args = ["flight", "--scene", "village", "--seed", "3", "--keyframes", "1", "--scale", "0.1", "--out", str(out)]
    res = runner.invoke(command, args)
    assert res.exit_code == 0, res.output
    assert "violating" in res.output and (out / "rig.yaml").is_file()
    assert len(read_image_index(out / "mav0" / "cam2")) == 2
    res = runner.invoke(command, args)                      # not empty: refused without --force
    assert isinstance(res.exception, ClearanceError)
    res = runner.invoke(command, args + ["--force", "--no-masks", "--lower-pitch-deg", "-50"])
    assert res.exit_code == 0, res.output
    pitch, _, _ = geometry.mounting_angles(load_rig(out / "rig.yaml")[2].T_cam_imu)
    assert math.degrees(pitch) == pytest.approx(-50.0)
    assert runner.invoke(command, ["flight", "--scene", "moon", "--out", str(out)]).exit_code == 2


def test_closed_loop_source_moves_at_bounded_speed_and_renders_from_the_new_pose():
    loop = sim.ClosedLoopSim("farmland", seed=0, profile="survey", scale=0.1, drift_sigma_m=0.02)
    w = loop.world
    start = loop.position_world.copy()
    goal = start + np.array([*(6.0 * w.u), 0.0])
    lat, lon, h = w.world_to_geodetic(goal[None])
    for k in range(4):
        fs = loop.step(float(lat[0]), float(lon[0]), float(h[0]), dt_s=1.0)
        travelled = np.linalg.norm(loop.position_world - start)
        assert travelled <= 2.0 * (k + 1) + 0.2
        assert fs.lower_ns - fs.upper_ns == sim.LOWER_OFFSET_NS
        assert len(fs.images) == 4 and fs.images[2].shape == (96, 128, 3)
    assert np.linalg.norm(loop.position_world - goal) < 0.3         # arrived, up to the drift
    # the frame set is rendered from the pose it reports
    p, Rwb = w.pose_from_geodetic(fs.pose.lat_deg, fs.pose.lon_deg, fs.pose.alt_m, fs.pose.q_body_to_ned)
    np.testing.assert_allclose(p, loop.position_world, atol=1e-6)
    view = R.view_for(w, loop.rig.cameras[2], fs.pose.lat_deg, fs.pose.lon_deg, fs.pose.alt_m, fs.pose.q_body_to_ned)
    pts = np.concatenate([q for _, q in w.conductor_samples()])
    uv, z = view.project(pts)
    u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    ok = (z > 1) & (u >= 0) & (u < 128) & (v >= 0) & (v < 96)
    assert ok.sum() > 10 and fs.masks[2][v[ok], u[ok]].mean() > 0.9


def test_cached_flight_is_rendered_once_and_reused(tmp_path, monkeypatch):
    calls = []
    real = sim.write_flight

    def counting(*a, **k):
        calls.append(a)
        return real(*a, **k)

    monkeypatch.setattr(sim, "write_flight", counting)
    monkeypatch.setenv(sim.CACHE_ENV, str(tmp_path))
    p1 = sim.cached_flight("riverhill", seed=5, keyframes=1, frames_per_keyframe=1, scale=0.1, masks=False)
    p2 = sim.cached_flight("riverhill", seed=5, keyframes=1, frames_per_keyframe=1, scale=0.1, masks=False)
    assert p1 == p2 and p1.parent == tmp_path and len(calls) == 1
    assert len(read_image_index(p1 / "mav0" / "cam0")) == 1 and load_rig(p1 / "rig.yaml")
    assert [p.name for p in tmp_path.iterdir()] == [p1.name]          # no temporary left behind
