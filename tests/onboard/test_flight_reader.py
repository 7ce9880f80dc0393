"""onboard.flight: opening flight folders with images; every bad-recording case.

``make_flight`` (also used by test_sync.py and test_sources.py) writes a tiny
flight folder with numpy + cv2.imwrite + the core writers.
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from clearance_engine.errors import RecordingError
from clearance_engine.geo import geometry as g
from clearance_engine.geo import recording as rec
from clearance_engine.onboard.flight import FrameProblem, decode_image, open_flight, png_size

W, H = 160, 120
T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 200_000_000


def tiny_rig(w=W, h=H, n=4, timeshift_s=(0.0, 0.0, 0.0, 0.0)) -> rec.Rig:
    """Four small cameras: upper pair 5 deg up, lower 60 deg down, 0.1 m baselines."""
    cams = []
    for i in range(n):
        pitch = 5.0 if i < 2 else -60.0
        y = -0.05 if i % 2 == 0 else 0.05
        cams.append(rec.Camera(
            name=f"cam{i}", model="pinhole", intrinsics=(150.0, 150.0, w / 2, h / 2), distortion_model="radtan",
            distortion_coeffs=(0.0, 0.0, 0.0, 0.0), resolution=(w, h),
            T_cam_imu=g.mounting_transform(math.radians(pitch), translation_body=(0.1, y, 0.0)),
            timeshift_cam_imu=timeshift_s[i] if i < len(timeshift_s) else 0.0))
    return rec.Rig(cameras=tuple(cams))


def frame_image(cam: int, k: int, w=W, h=H) -> np.ndarray:
    """A recognisable (H, W, 3) uint8 image for camera ``cam``, frame ``k``."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:, :, 0] = 20 * cam + k
    img[:, :, 1] = np.arange(w, dtype=np.uint8)[None, :]
    img[:, :, 2] = np.arange(h, dtype=np.uint8)[:, None]
    return img


def upper_ts(k: int) -> int:
    return T0_NS + k * PERIOD_NS


def make_flight(root: Path, n_frames=4, lower_offset_ns=50_000_000, rig: rec.Rig | None = None,
                skip: dict | None = None, pose_times_ns=None) -> Path:
    """Write a flight folder: ``n_frames`` per camera, upper at T0 + k * 200 ms,
    lower ``lower_offset_ns`` later; ``skip`` {cam: {k, ...}} leaves frames out.
    Poses every 0.5 s from 1 s before to 1 s after the frames (altitude rising
    1 m/s, a slow yaw), unless ``pose_times_ns`` is given."""
    rig = rig or tiny_rig()
    skip = skip or {}
    rec.write_rig(rig, root / "rig.yaml")
    for cam in range(4):
        cam_dir = root / "mav0" / f"cam{cam}"
        (cam_dir / "data").mkdir(parents=True)
        rows = []
        for k in range(n_frames):
            if k in skip.get(cam, ()):
                continue
            ts = upper_ts(k) + (lower_offset_ns if cam >= 2 else 0)
            cv2.imwrite(str(cam_dir / "data" / f"{ts}.png"), frame_image(cam, k))
            rows.append((ts, f"{ts}.png"))
        rec.write_image_index(cam_dir, rows)
    if pose_times_ns is None:
        pose_times_ns = np.arange(T0_NS - 1_000_000_000, upper_ts(n_frames) + 1_000_000_001, 500_000_000)
    write_pose_rows(root, pose_times_ns)
    return root


def write_pose_rows(root: Path, times_ns) -> None:
    t = np.asarray(times_ns, dtype=np.int64)
    s = (t - T0_NS) / 1e9
    q = g.quat_from_ypr(0.1 * s, 0.0, 0.0)
    poses = rec.Poses(timestamp_ns=t, lat_deg=31.0 + 1e-6 * s, lon_deg=120.0 + 0 * s, alt_m=50.0 + s,
                      q_body_to_ned=q)
    rec.write_poses(root / "mav0" / "pose" / "data.csv", poses)


def replace_line(path: Path, line_no: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line_no - 1] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture()
def flight_dir(tmp_path):
    return make_flight(tmp_path / "flight")


# ---------------------------------------------------------------- good flights

def test_open_pairs_and_decodes(flight_dir):
    fl = open_flight(flight_dir)
    assert fl.problems == []
    up, low = fl.pair_frames(0), fl.pair_frames(1)
    assert [f.timestamp_ns for f in up] == [upper_ts(k) for k in range(4)]
    assert [f.timestamp_ns for f in low] == [upper_ts(k) + 50_000_000 for k in range(4)]
    assert all(f.problems == () for f in up + low)
    assert (up[2].left.camera, up[2].right.camera, low[2].left.camera) == ("cam0", "cam1", "cam2")
    assert up[2].left.row == 4    # header is line 1
    left, right, reasons = fl.load_pair(low[3])
    assert reasons == ()
    np.testing.assert_array_equal(left, frame_image(2, 3))
    np.testing.assert_array_equal(right, frame_image(3, 3))
    assert len(fl.poses) > 0 and len(fl.rig) == 4


def test_timeshift_gives_pose_clock(tmp_path):
    rig = tiny_rig(timeshift_s=(0.002, 0.002, -0.001, -0.001))
    fl = open_flight(make_flight(tmp_path / "f", rig=rig))
    assert fl.pair_frames(0)[1].timestamp_imu_ns == upper_ts(1) + 2_000_000
    assert fl.pair_frames(1)[1].timestamp_imu_ns == upper_ts(1) + 50_000_000 - 1_000_000
    assert fl.pair_frames(1)[1].timestamp_ns == upper_ts(1) + 50_000_000


def test_grayscale_and_png_size(tmp_path, flight_dir):
    p = tmp_path / "g.png"
    cv2.imwrite(str(p), np.full((H, W), 7, np.uint8))
    assert png_size(p) == (W, H)
    (tmp_path / "x.png").write_bytes(b"not a png at all, but long enough to have a header")
    assert png_size(tmp_path / "x.png") is None
    # a grayscale frame in place of a colour one loads as (H, W)
    fl = open_flight(flight_dir)
    ref = fl.pair_frames(0)[0].left
    cv2.imwrite(str(ref.path), np.full((H, W), 9, np.uint8))
    img, reason = fl.load(ref)
    assert reason is None and img.shape == (H, W) and img[0, 0] == 9


# ---------------------------------------------------------------- fatal errors

def test_fewer_than_four_cameras(tmp_path):
    root = make_flight(tmp_path / "f")
    rec.write_rig(tiny_rig(n=3), root / "rig.yaml")
    with pytest.raises(RecordingError, match=r"rig\.yaml: a flight needs four cameras.*found 3"):
        open_flight(root)


def test_missing_camera_folder(flight_dir):
    import shutil
    shutil.rmtree(flight_dir / "mav0" / "cam2")
    with pytest.raises(RecordingError, match=r"mav0/cam2: camera folder missing"):
        open_flight(flight_dir)
    (flight_dir / "mav0" / "cam2" / "data").mkdir(parents=True)
    with pytest.raises(RecordingError, match=r"mav0/cam2/data\.csv: cannot read"):
        open_flight(flight_dir)


def test_timestamps_not_increasing_is_a_degraded_frame(flight_dir):
    csv = flight_dir / "mav0" / "cam1" / "data.csv"
    name = f"{upper_ts(0)}.png"
    replace_line(csv, 4, f"{upper_ts(0)},{name}")   # line 4 (frame 2) goes back to frame 0's time
    fl = open_flight(flight_dir)                      # a clock jump is not fatal
    order = [p for p in fl.problems if p.reason.startswith("timestamp order")]
    assert [(Path(p.file).parent.name, p.row) for p in order] == [("cam1", 4)]
    up = fl.pair_frames(0)
    # in data.csv order: frames 0, 1, the late row (after frame 1), then 2 (right missing), 3
    assert [f.timestamp_ns for f in up] == [upper_ts(0), upper_ts(1), upper_ts(0), upper_ts(2), upper_ts(3)]
    assert up[2].left is None and up[2].right.row == 4
    assert up[3].problems == ("missing right image",)


def test_timestamp_not_an_integer(flight_dir):
    csv = flight_dir / "mav0" / "cam3" / "data.csv"
    replace_line(csv, 3, "12.5e9,x.png")
    with pytest.raises(RecordingError, match=r"cam3/data\.csv: line 3: timestamp '12\.5e9' is not an integer"):
        open_flight(flight_dir)


def test_whole_camera_wrong_size_is_fatal(tmp_path):
    root = make_flight(tmp_path / "f")
    for p in sorted((root / "mav0" / "cam3" / "data").iterdir()):
        cv2.imwrite(str(p), np.zeros((H // 2, W // 2, 3), np.uint8))
    with pytest.raises(RecordingError, match=r"cam3/data\.csv: line 2: image data/\d+\.png is 80x60, "
                                             r"calibration cam3\.resolution is 160x120"):
        open_flight(root)


def test_non_unit_quaternion(flight_dir):
    csv = flight_dir / "mav0" / "pose" / "data.csv"
    lines = csv.read_text().splitlines()
    fields = lines[3].split(",")
    fields[4:8] = ["0.9", "0.0", "0.0", "0.0"]
    replace_line(csv, 4, ",".join(fields))
    with pytest.raises(RecordingError, match=r"pose/data\.csv: line 4: quaternion norm 0\.9 is not 1"):
        open_flight(flight_dir)


def test_nan_in_pose(flight_dir):
    csv = flight_dir / "mav0" / "pose" / "data.csv"
    fields = csv.read_text().splitlines()[2].split(",")
    fields[3] = "nan"
    replace_line(csv, 3, ",".join(fields))
    with pytest.raises(RecordingError, match=r"pose/data\.csv: line 3: altitude is nan"):
        open_flight(flight_dir)


def test_missing_rig_or_pose_file(flight_dir):
    (flight_dir / "mav0" / "pose" / "data.csv").unlink()
    with pytest.raises(RecordingError, match=r"pose/data\.csv: cannot read"):
        open_flight(flight_dir)
    (flight_dir / "rig.yaml").unlink()
    with pytest.raises(RecordingError, match=r"rig\.yaml: cannot read"):
        open_flight(flight_dir)
    with pytest.raises(RecordingError, match="flight folder not found"):
        open_flight(flight_dir / "nope")


# ---------------------------------------------------------------- degraded frames

def test_row_pointing_at_missing_image_is_degraded(flight_dir):
    csv = flight_dir / "mav0" / "cam1" / "data.csv"
    replace_line(csv, 3, f"{upper_ts(1)},gone.png")
    fl = open_flight(flight_dir)
    assert fl.problems == [FrameProblem(str(csv), 3, "image data/gone.png does not exist")]
    assert str(fl.problems[0]).endswith("cam1/data.csv: line 3: image data/gone.png does not exist")
    bad = fl.pair_frames(0)[1]
    assert bad.problems == ("right image: image data/gone.png does not exist",)
    left, right, reasons = fl.load_pair(bad)
    assert right is None and left is not None and reasons == bad.problems
    # the other frames are intact
    assert all(f.problems == () for k, f in enumerate(fl.pair_frames(0)) if k != 1)


def test_unreadable_image_is_degraded_when_decoded(flight_dir):
    fl0 = open_flight(flight_dir)
    ref = fl0.pair_frames(1)[2].left
    ref.path.write_bytes(b"\x00garbage" * 10)
    fl = open_flight(flight_dir)           # opens: the header is not PNG, size unknown yet
    assert fl.problems == []
    left, right, reasons = fl.load_pair(fl.pair_frames(1)[2])
    assert left is None and right is not None
    assert reasons == ("left image: not a PNG or JPEG image (file header); not decoded",)
    csv = str(flight_dir / "mav0" / "cam2" / "data.csv")
    assert fl.problems == [FrameProblem(csv, 4, f"data/{ref.path.name}: not a PNG or JPEG image "
                                                f"(file header); not decoded")]
    fl.load_pair(fl.pair_frames(1)[2])
    assert len(fl.problems) == 1           # reported once


def test_truncated_png_is_degraded(flight_dir):
    ref = open_flight(flight_dir).pair_frames(0)[3].right
    data = ref.path.read_bytes()
    ref.path.write_bytes(data[:60])        # valid header, no image data
    fl = open_flight(flight_dir)
    image, reason = fl.load(fl.pair_frames(0)[3].right)
    assert image is None and "cannot decode" in reason


def test_single_wrong_size_frame_is_degraded(flight_dir):
    ref = open_flight(flight_dir).pair_frames(0)[2].left
    cv2.imwrite(str(ref.path), np.zeros((H, W + 2, 3), np.uint8))
    fl = open_flight(flight_dir)
    csv = str(flight_dir / "mav0" / "cam0" / "data.csv")
    assert fl.problems == [FrameProblem(csv, 4, f"image data/{ref.path.name} is 162x120, calibration says 160x120")]
    assert fl.pair_frames(0)[2].problems == (f"left image: image data/{ref.path.name} is 162x120, "
                                             f"calibration says 160x120",)


def test_left_without_right_partner_is_reported(tmp_path):
    root = make_flight(tmp_path / "f", skip={1: {2}, 2: {0}})
    fl = open_flight(root)
    up, low = fl.pair_frames(0), fl.pair_frames(1)
    assert up[2].right is None and up[2].problems == ("missing right image",)
    assert low[0].left is None and low[0].problems == ("missing left image",)
    assert low[0].timestamp_ns == upper_ts(0) + 50_000_000
    reasons = sorted(str(p) for p in fl.problems)
    assert any("cam0/data.csv: line 4: cam1 has no frame at timestamp" in r
               and "missing right image of the upper pair" in r
               for r in reasons)
    assert any("cam3/data.csv: line 2: cam2 has no frame" in r and "missing left image of the lower pair" in r
               for r in reasons)


def test_jpeg_named_png_is_size_checked_from_its_header(flight_dir):
    ref = open_flight(flight_dir).pair_frames(1)[0].right
    ok, jpeg = cv2.imencode(".jpg", np.zeros((H // 2, W // 2, 3), np.uint8))
    ref.path.write_bytes(jpeg.tobytes())     # a JPEG under a .png name, wrong size
    fl = open_flight(flight_dir)             # the JPEG SOF header gives the size at open
    assert fl.problems == [FrameProblem(str(flight_dir / "mav0" / "cam3" / "data.csv"), 2,
                                        f"image data/{ref.path.name} is 80x60, calibration says 160x120")]
    assert fl.pair_frames(1)[0].problems == (f"right image: image data/{ref.path.name} is 80x60, "
                                             f"calibration says 160x120",)
    # decode_image checks the header itself too, without decoding
    image, reason = decode_image(ref.path, (W, H))
    assert image is None and reason == "image is 80x60 (JPEG header), calibration says 160x120; not decoded"
    ok, jpeg = cv2.imencode(".jpg", np.full((H, W, 3), 90, np.uint8))
    ref.path.write_bytes(jpeg.tobytes())     # the right size: decoded although named .png
    image, reason = decode_image(ref.path, (W, H))
    assert reason is None and image.shape == (H, W, 3)


def test_png_decodes_as_cv2_does_every_colour_type(tmp_path):
    """8-bit gray and RGB go through imagecodecs, the rest through cv2: the
    pixels (BGR order) are cv2's either way, and a truncated PNG is a reason."""
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (H, W, 3), np.uint8)
    cases = {"bgr": bgr, "gray": bgr[:, :, 1].copy(), "bgra": np.dstack([bgr, bgr[:, :, :1]]),
             "gray16": bgr[:, :, 0].astype(np.uint16) * 257}
    for name, pixels in cases.items():
        path = tmp_path / f"{name}.png"
        assert cv2.imwrite(str(path), pixels)
        image, reason = decode_image(path, (W, H))
        if name == "gray16":
            assert image is None and reason == "image is uint16, expected 8-bit"
            continue
        assert reason is None
        want = pixels[:, :, :3] if name == "bgra" else pixels
        assert image.dtype == np.uint8 and np.array_equal(image, want), name
    data = (tmp_path / "bgr.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    assert decode_image(tmp_path / "cut.png", (W, H)) == (None, "cannot decode the PNG (corrupt or truncated)")


def test_rgb_png_with_a_transparency_chunk_decodes_to_bgr(tmp_path):
    """An 8-bit RGB PNG with a tRNS chunk (one colour marked transparent)
    is still a 3-channel BGR frame with the written pixels."""
    import struct
    import zlib
    bgr = np.random.default_rng(4).integers(0, 256, (H, W, 3), np.uint8)
    ok, enc = cv2.imencode(".png", bgr)
    data = enc.tobytes()
    trns = struct.pack(">HHH", 1, 2, 3)
    chunk = struct.pack(">I", len(trns)) + b"tRNS" + trns + struct.pack(">I", zlib.crc32(b"tRNS" + trns))
    path = tmp_path / "trns.png"
    path.write_bytes(data[:33] + chunk + data[33:])          # after the signature and IHDR
    image, reason = decode_image(path, (W, H))
    assert reason is None and image.shape == (H, W, 3) and np.array_equal(image, bgr)
