"""Image evidence of violation tracks (issue 24, onboard side): crops of the
real camera images around each track's obstacle, committed with the frame
set, checked against the simulator's own per-pixel truth.

The recorded fixture flight (4 frame sets at scale 0.2) is perceived by a
stand-in built from its ground truth: the true conductor samples over the
ground camera's view, lowered by DROP_M (so its trees, 6.7-8.4 m below,
break the 3.5 m tree rule), above the true surface. The marker drawn on
each photo must then land on a tree pixel of the renderer's class image
(groundtruth/classes/cam2), which nothing here computed.
"""
from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest

from clearance_engine.audit.store import FindingsStore
from clearance_engine.geo import geometry as geom
from clearance_engine.geo.corridor import load_corridor
from clearance_engine.onboard import evidence as ev
from clearance_engine.onboard.flight import open_flight
from clearance_engine.onboard.pipeline import Pipeline
from clearance_engine.onboard.rectify import rectifiers
from clearance_engine.onboard.run import run_flight
from clearance_engine.onboard.sources import RecordedFlightSource
from clearance_engine.records import FrameJudgement, Track

REPO = Path(__file__).resolve().parents[2]
FLIGHT = REPO / "fixtures" / "flights" / "farmland-survey-s0"     # 4 frame sets, 256 x 192 px
N_FLIGHT = 4
LOOPS = 4

TRUTH_STUB = r'''
import csv, os, time
from pathlib import Path
import numpy as np
from clearance_engine.onboard.evidence import GROUND_CAMERA, in_image, project
from clearance_engine.onboard.pipeline import STAGES, Perceived
from clearance_engine.records import GROUND_CLASSES

DROP_M = 4.0
DELAY_S = float(os.environ.get("STUB_DELAY_S", "0"))


class TruthBelow:
    """Pipeline(rig, corridor, config, registry) stand-in: the flight's true
    conductor samples whose surface is in the ground camera's view, lowered
    by DROP_M plus a step per frame set (so a track's minimum moves), over
    the true surface below each (groundtruth/conductors.csv)."""

    def __init__(self, rig, corridor, config=None, registry=None):
        self.rig, self.corridor = rig, corridor
        path = Path(os.environ["TRUTH_FLIGHT"]) / "groundtruth" / "conductors.csv"
        with open(path, encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if not r[0].startswith("#")]
        a = np.array([[float(v) for v in r[2:6]] for r in rows])
        self.ids = np.array([r[0] for r in rows], dtype=object)
        self.cond = corridor.to_world(a[:, 1], a[:, 0], a[:, 2])
        self.ground = corridor.to_world(a[:, 1], a[:, 0], a[:, 3])
        self.labels = np.array([GROUND_CLASSES.index(r[6]) for r in rows], dtype=np.int64)

    def perceive(self, fs):
        time.sleep(DELAY_S)
        cam = self.rig.cameras[GROUND_CAMERA]
        seen = in_image(project(cam, fs.lower_pose, self.corridor, self.ground), cam.resolution)
        cond = self.cond[seen].copy()
        cond[:, 2] -= DROP_M + 0.05 * ((int(fs.frame_ts_ns) // 100_000_000) % 7)
        n = len(cond)
        return Perceived(int(fs.frame_ts_ns), cond, self.ids[seen], self.ground[seen], self.labels[seen],
                         np.full(n, 40.0), np.ones(n, bool), np.zeros(3), {s: 0.001 for s in STAGES}, 2)
'''

@pytest.fixture(scope="module")
def truth_stub():
    ns: dict = {}
    exec(compile(TRUTH_STUB, "truth_stub", "exec"), ns)
    return ns["TruthBelow"]


@pytest.fixture(scope="module")
def flown(tmp_path_factory, truth_stub):
    """The fixture flight judged once through the runner, with photos."""
    import clearance_engine.onboard.run as runner

    mp = pytest.MonkeyPatch()
    mp.setenv("TRUTH_FLIGHT", str(FLIGHT))
    mp.setattr(runner, "Pipeline", truth_stub)
    try:
        db = tmp_path_factory.mktemp("evidence") / "f.db"
        summary = run_flight(FLIGHT, db)
    finally:
        mp.undo()
    return db, summary


@pytest.fixture(scope="module")
def frame_sets():
    return {int(fs.frame_ts_ns): fs for fs in RecordedFlightSource(open_flight(FLIGHT))}


def test_every_violation_track_has_a_photo_whose_marker_is_on_the_obstacle(flown, frame_sets):
    db, summary = flown
    assert summary.judged == N_FLIGHT
    with FindingsStore(db, readonly=True) as st:
        tracks = st.tracks()
        photos = st.evidence(jpeg=True)
        manifest = st.manifest(st.runs()[0]["id"])
    assert manifest.extra["evidence"]["crop_px"] == [320, 240]
    assert len(tracks) >= 2 and {t["ground_class"] for t in tracks} == {"tree"}
    by_track = {t["id"]: [p for p in photos if p["track_id"] == t["id"]] for t in tracks}
    for t in tracks:
        mine = by_track[t["id"]]
        ground = [p for p in mine if p["camera"] == "cam2"]
        assert ground, t["id"]
        # the first sighting, and the current minimum (one photo per camera of each)
        assert [p["frame_ts"] for p in ground if p["first"]] == [t["first_ts"]]
        (low,) = [p for p in ground if p["minimum"]]
        assert low["clearance_m"] == t["min_clearance_m"]
        assert len(mine) <= 4
    for p in photos:
        image = cv2.imdecode(np.frombuffer(p["jpeg"], np.uint8), cv2.IMREAD_COLOR)
        assert image.shape == (p["height_px"], p["width_px"], 3)
        assert p["jpeg_bytes"] == len(p["jpeg"]) <= 60_000
        assert image.std() > 10                                     # a photo, not a blank
        assert p["subject"] == "obstacle" and p["camera"] == "cam2"  # the line camera looks above the wires
        x, y = p["marker_x_px"], p["marker_y_px"]
        assert 0 <= x < p["width_px"] and 0 <= y < p["height_px"]
        # the marker lies on a tree in the renderer's truth of that very image
        fs = frame_sets[p["frame_ts"]]
        classes = cv2.imread(str(FLIGHT / "groundtruth" / "classes" / "cam2" / f"{fs.lower.left.timestamp_ns}.png"),
                             cv2.IMREAD_UNCHANGED)
        assert p["scale"] == 1.0                                    # an image this small is not scaled
        assert classes[round(p["crop_y0_px"] + y), round(p["crop_x0_px"] + x)] == 1, p
        # and the crop is the camera's image there (the drawing aside)
        full = fs.images[2][p["crop_y0_px"]:p["crop_y0_px"] + p["height_px"],
                            p["crop_x0_px"]:p["crop_x0_px"] + p["width_px"]]
        assert np.median(np.abs(image.astype(int) - full.astype(int))) <= 6
    # images this small: the crop is the whole image (clipped at the borders)
    assert {(p["width_px"], p["height_px"], p["crop_x0_px"], p["crop_y0_px"]) for p in photos} == {(256, 192, 0, 0)}


def test_the_projection_agrees_with_the_perception_chain_and_inverts_the_camera(frame_sets):
    rig = RecordedFlightSource(open_flight(FLIGHT)).rig
    corridor = load_corridor(FLIGHT / "corridor.yaml")
    fs = next(iter(frame_sets.values()))
    cam = rig.cameras[2]
    # pixels -> camera rays at 30 m -> world -> pixels again
    px = np.array([[10.0, 20.0], [128.0, 96.0], [250.5, 180.25]])
    fu, fv, pu, pv = cam.intrinsics
    rays = np.column_stack([(px[:, 0] - pu) / fu, (px[:, 1] - pv) / fv, np.ones(3)]) * 30.0
    lat, lon, h = geom.cam_points_to_geodetic(rays, cam.T_cam_imu, fs.lower_pose.q_body_to_ned,
                                              fs.lower_pose.lat_deg, fs.lower_pose.lon_deg, fs.lower_pose.alt_m)
    world = corridor.to_world(lon, lat, h)
    assert np.abs(ev.project(cam, fs.lower_pose, corridor, world) - px).max() < 1e-6
    # the same world points through the pipeline's rectified pair
    pipe = Pipeline.__new__(Pipeline)
    pipe.rect, pipe.corridor, pipe._affines = rectifiers(rig), corridor, {}
    r = pipe.rect[1]
    rect = pipe.world_to_rect(1, fs.lower_pose, world)
    want = np.column_stack([r.focal_px * rect[:, 0] / rect[:, 2] + r.cx_px, r.focal_px * rect[:, 1] / rect[:, 2] + r.cy_px])
    # (the pipeline's map is the exact chain's affine fit: 0.06 mm at 30 m here, 0.002 px)
    assert np.abs(r.rectify_points(ev.project(cam, fs.lower_pose, corridor, world)) - want).max() < 0.01
    # behind the camera: no pixel
    pose = fs.lower_pose
    lat, lon, h = geom.cam_points_to_geodetic(np.array([[0.0, 0.0, -5.0]]), cam.T_cam_imu, pose.q_body_to_ned,
                                              pose.lat_deg, pose.lon_deg, pose.alt_m)
    assert np.isnan(ev.project(cam, pose, corridor, corridor.to_world(lon, lat, h))).all()


def test_crop_window_holds_the_conductor_above_where_it_can_and_jpeg_budget():
    size, crop = (1920, 1200), (320, 240)
    assert ev.crop_window((5.0, 5.0), size, crop) == (0, 0, 320, 240)
    assert ev.crop_window((1000.4, 600.0), size, crop) == (840, 480, 320, 240)
    assert ev.crop_window((1919.0, 1199.0), size, crop) == (1600, 960, 320, 240)
    assert ev.crop_window((50.0, 50.0), (256, 192), crop) == (0, 0, 256, 192)
    # the conductor 400 px above the obstacle: one window, 4:3, holding both with a margin
    obstacle, conductor = np.array([900.0, 800.0]), np.array([950.0, 400.0])
    x0, y0, w, h = win = ev.crop_window(obstacle, size, crop, conductor)
    assert abs(w / h - 4 / 3) < 0.01 and 240 < h <= 4 * 240
    for p in (obstacle, conductor):
        assert x0 + 16 <= p[0] <= x0 + w - 16 and y0 + 16 <= p[1] <= y0 + h - 16
    scale = min(1.0, 320 / w, 240 / h)
    photo = ev.to_photo(np.vstack([obstacle, conductor]), win, scale)
    assert (photo >= 0).all() and (photo[:, 0] < 320).all() and (photo[:, 1] < 240).all()
    assert np.allclose((photo + 0.5) / scale - 0.5 + (x0, y0), [obstacle, conductor])
    # too far to hold both within max_zoom: the obstacle stays in
    x0, y0, w, h = ev.crop_window(obstacle, size, crop, np.array([900.0, -3000.0]), max_zoom=2.0)
    assert (w, h) == (640, 480) and y0 + 16 <= obstacle[1] <= y0 + h - 16
    noise = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    big = ev.encode_jpeg(noise, ev.EvidenceParams(max_jpeg_bytes=10**7))
    small = ev.encode_jpeg(noise, ev.EvidenceParams(max_jpeg_bytes=len(big) - 1))
    assert len(small) < len(big) and cv2.imdecode(np.frombuffer(small, np.uint8), cv2.IMREAD_COLOR).shape == noise.shape


def _track(tid, point, ts, clearance=2.0, cls="tree", frames=1, evidence=None):
    return Track(id=tid, span_id="T1-T2", ground_class=cls, threshold_m=3.5, min_clearance_m=clearance,
                 chainage_m=10.0, point_world=np.asarray(point, dtype=np.float64), chainage_lo_m=9.0,
                 chainage_hi_m=11.0, first_ts=ts, last_ts=ts, frames=frames, evidence=evidence)


def test_line_camera_photo_forecast_skipped_and_a_seen_in_part_track_first_only(frame_sets):
    """A conductor point 30 m in front of the upper camera is photographed by
    it (subject conductor); a growth-forecast track is not; an obstacle seen
    only in part gets its first sighting, marked at its seen top."""
    rig = RecordedFlightSource(open_flight(FLIGHT)).rig
    corridor = load_corridor(FLIGHT / "corridor.yaml")
    fs = next(iter(frame_sets.values()))
    cam0 = rig.cameras[0]
    lat, lon, h = geom.cam_points_to_geodetic(np.array([[2.0, 1.0, 30.0]]), cam0.T_cam_imu,
                                              fs.upper_pose.q_body_to_ned, fs.upper_pose.lat_deg,
                                              fs.upper_pose.lon_deg, fs.upper_pose.alt_m)
    p = corridor.to_world(lon, lat, h)[0]
    ts = int(fs.frame_ts_ns)
    j = FrameJudgement(frame_ts=ts, points_world=p[None], conductor_id=np.array(["1A1"], dtype=object),
                       span_id=np.array(["T1-T2"], dtype=object), chainage_m=np.array([10.0]),
                       ground_alt_m=np.array([p[2] - 2.0]), ground_class=np.array(["tree"], dtype=object),
                       clearance_m=np.array([2.0]), threshold_m=np.array([3.5]), margin_m=np.array([0.5]),
                       observed_depth_m=np.array([40.0]), status=np.array(["violation"], dtype=object),
                       rules_id="x")
    cap = ev.EvidenceCamera(rig, corridor)
    top = (p - [0.0, 0.0, 2.0]).tolist()
    photos = cap.capture(fs, j, [_track("T1-T2:tree:1", p, ts),
                                 _track("T1-T2:tree@forecast:1", p, ts, cls="tree@forecast"),
                                 _track("T1-T2:tree:2", p, ts, clearance=math.nan,
                                        evidence={"seen_top_world": top})])
    got = [(x.track_id, x.camera, x.subject, x.first, x.minimum) for x in photos]
    assert ("T1-T2:tree:1", "cam0", "conductor", True, True) in got
    assert not any("forecast" in x.track_id for x in photos)
    partial = [x for x in photos if x.track_id == "T1-T2:tree:2"]
    assert partial and all(x.first and not x.minimum for x in partial)
    shot = next(x for x in photos if x.camera == "cam0" and x.track_id == "T1-T2:tree:1")
    image = cv2.imdecode(np.frombuffer(shot.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (shot.height_px, shot.width_px, 3)
    cx, cy = shot.conductor_px
    assert abs(cx + shot.crop_origin_px[0] - (cam0.intrinsics[0] * 2 / 30 + cam0.intrinsics[2])) < 1e-6
    assert abs(cy + shot.crop_origin_px[1] - (cam0.intrinsics[1] * 1 / 30 + cam0.intrinsics[3])) < 1e-6
    # the same minimum again: nothing new to keep; a lower one (of this frame set): kept
    t = _track("T1-T2:tree:1", p, ts, frames=2)
    assert cap.capture(fs, j, [t]) == []
    t.min_clearance_m = 1.5
    n = sum(x.track_id == t.id for x in photos)
    assert [(x.first, x.minimum) for x in cap.capture(fs, j, [t])] == [(False, True)] * n
    # ... unless the minimum came from another frame set (its point is not in this one)
    t.min_clearance_m, t.point_world = 1.0, p + 1.0
    assert cap.capture(fs, j, [t]) == []


# ------------------------------------------------------------------ resume

class Crash(Exception):
    """Stands for a kill between tracking and commit."""


def _photos(db) -> list[tuple]:
    conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return conn.execute("SELECT run_id, track_id, frame_ts, camera, subject, width_px, height_px, crop_x0_px, "
                            "crop_y0_px, scale, marker_x_px, marker_y_px, conductor_x_px, conductor_y_px, clearance_m, "
                            "is_first, is_minimum, jpeg FROM evidence ORDER BY track_id, frame_ts, camera").fetchall()
    finally:
        conn.close()


def test_a_resumed_run_keeps_the_photos_an_uninterrupted_one_does(tmp_path, truth_stub, monkeypatch):
    """The flight looped 4 times (16 frame sets; the stand-in's per-frame-set
    step moves the minima), once straight through, once crashed twice while
    a frame set's photos were being made (its tracks updated in memory, not
    committed) and resumed: the same photos, byte for byte."""
    import clearance_engine.onboard.run as runner

    monkeypatch.setenv("TRUTH_FLIGHT", str(FLIGHT))
    monkeypatch.setattr(runner, "Pipeline", truth_stub)
    run_flight(FLIGHT, tmp_path / "clean.db", loops=LOOPS)
    want = _photos(tmp_path / "clean.db")
    # the minimum moved over the loops: some track kept a later frame set than its first
    assert any(r[16] and not r[15] for r in want) and any(r[15] and not r[16] for r in want)
    db = tmp_path / "crashed.db"
    capture = ev.EvidenceCamera.capture
    for crash_at in (6, 11):
        calls = []

        def crashing(self, fs, judgement, touched, calls=calls, crash_at=crash_at):
            calls.append(1)
            if len(calls) == crash_at:
                raise Crash(f"frame set {crash_at}")
            return capture(self, fs, judgement, touched)

        monkeypatch.setattr(ev.EvidenceCamera, "capture", crashing)
        with pytest.raises(Crash):
            run_flight(FLIGHT, db, loops=LOOPS)
    monkeypatch.setattr(ev.EvidenceCamera, "capture", capture)
    s = run_flight(FLIGHT, db, loops=LOOPS)
    assert s.resumed_from_state and s.skipped_already_stored == 5 + 10
    assert _photos(db) == want


def test_xlsx_register_rows_carry_the_track_photo(flown, tmp_path):
    """The register sheet's photo column holds each violation track's photo
    at its minimum (the ground camera's), the bytes the store kept."""
    openpyxl = pytest.importorskip("openpyxl")
    from clearance_engine.audit.export_xlsx import PHOTO_COLUMN, REGISTER_SHEET_COLUMNS, write_xlsx
    from clearance_engine.audit.photos import track_photo
    from clearance_engine.audit.report import load_corridor_of

    db, _ = flown
    with FindingsStore(db, readonly=True) as st:
        counts = write_xlsx(st, tmp_path / "r.xlsx", load_corridor_of(st))
        photos = {t["id"]: track_photo(st, t["id"]) for t in st.tracks()}
    assert counts["register"] == len(photos) >= 1 and counts["photos"] == len(photos)
    assert all(p["minimum"] and p["subject"] == "obstacle" for p in photos.values())
    ws = openpyxl.load_workbook(tmp_path / "r.xlsx")["register"]
    assert ws.cell(row=1, column=len(REGISTER_SHEET_COLUMNS)).value == PHOTO_COLUMN
    anchored = {img.anchor._from.row + 1: img for img in ws._images}     # 0-based anchor rows
    ids = [ws.cell(row=r, column=1).value for r in range(2, ws.max_row + 1)]
    assert sorted(anchored) == list(range(2, 2 + len(ids)))
    for r, tid in enumerate(ids, start=2):
        assert anchored[r]._data() == photos[tid]["jpeg"]


def test_report_shows_each_violation_tracks_photo(flown):
    """The report's evidence cell holds the photo the run kept (base64 of the
    very bytes), beside the geometry sketch."""
    import base64

    from clearance_engine.audit.photos import track_photo
    from clearance_engine.audit.report import build_report

    db, _ = flown
    with FindingsStore(db, readonly=True) as st:
        html = build_report(st)
        tracks = st.tracks()
        photos = {t["id"]: track_photo(st, t["id"]) for t in tracks}
    assert tracks
    for t in tracks:
        b64 = base64.b64encode(photos[t["id"]]["jpeg"]).decode("ascii")
        assert f"alt='photo {t['id']}' src='data:image/jpeg;base64,{b64}'" in html
        assert f"alt='evidence {t['id']}'" in html              # the sketch stays
        # and at its own resolution in the evidence section, beside the sketch
        block = html.split(f"id='evidence-{t['id']}'")[1].split("</div>")[0]
        assert f"src='data:image/jpeg;base64,{b64}'" in block and f"alt='sketch {t['id']}'" in block


def test_geojson_and_gpkg_violations_reference_their_photo_by_id(flown, tmp_path):
    import json as _json

    from click.testing import CliRunner

    from clearance_engine.audit.photos import track_photo
    from clearance_engine.cli import main

    db, _ = flown
    with FindingsStore(db, readonly=True) as st:
        want = {t["id"]: track_photo(st, t["id"], jpeg=False)["id"] for t in st.tracks()}
    res = CliRunner().invoke(main, ["audit", "export", str(db), "--format", "geojson", "--kind", "violation"])
    assert res.exit_code == 0, res.output
    got = {f["properties"]["id"]: f["properties"]["photo_id"] for f in _json.loads(res.stdout)["features"]}
    assert got == want and all(isinstance(v, int) for v in got.values())
    out = tmp_path / "f.gpkg"
    res = CliRunner().invoke(main, ["audit", "export", str(db), "--format", "gpkg", "--out", str(out)])
    assert res.exit_code == 0, res.output
    con = sqlite3.connect(out)
    try:
        rows = dict(con.execute("SELECT id, photo_id FROM violations").fetchall())
        decl = {r[1]: r[2] for r in con.execute("PRAGMA table_info(violations)")}
    finally:
        con.close()
    assert rows == want and decl["photo_id"].upper() in ("INTEGER", "BIGINT", "INTEGER64")
