"""Flight reader with images: a recorded FLIGHT folder as stereo pair frames.

Format: ../shared/docs/recording-format.md (v1). The rig and the CSVs are
parsed by the core (:mod:`clearance_engine.geo.recording`); this module adds
what needs the images (cv2): file checks, image sizes, decoding, and the
pairing of the two cameras of each stereo pair.

What is fatal and what is degraded
----------------------------------
Fatal (:class:`RecordingError` at :func:`open_flight`, naming file and line):
fewer than four cameras in rig.yaml; a missing camera folder
(``mav0/camN``) or ``data.csv``; a data.csv timestamp that is not an
integer or lies outside int64; a data.csv filename that is absolute, has a
``..`` or leads (through a symlink) outside the flight folder; a CSV that is
not UTF-8 (a BOM is accepted) or over its size limit; a bad pose row (NaN, non-unit quaternion,
non-increasing timestamp: :func:`clearance_engine.geo.recording.read_poses`);
and a camera whose every image has a size other than its calibrated
``resolution`` (wrong calibration or wrong folder: nothing of that camera
could be used).

Degraded (a :class:`FrameProblem` in :attr:`Flight.problems`, the run goes
on): a row pointing at a missing image; a single image whose size differs
from the calibration while others of the camera match; an image cv2 cannot
decode (found when it is loaded); a left frame without its right partner or
the reverse; a data.csv row whose timestamp does not increase (a clock
jump: its frame set is degraded ``timestamp order`` by the sync gate). Such a frame's pair carries the reason (``"missing right
image"``, ...) and the sync gate turns it into a degraded frame set.

Sizes are checked at open from the file header, whatever the extension
(PNG IHDR, JPEG SOFn; a few bytes, no decoding). Before decoding, the header
is checked again: a file that is not a PNG or JPEG, or whose header size is
not the calibrated resolution, is degraded without being decoded, so no
image larger than the rig's resolution is ever decoded.

Times
-----
``data.csv`` timestamps are the image clock; ``timeshift_cam_imu`` (Kalibr,
seconds) gives the IMU/pose clock: ``t_imu = t_image + timeshift``. The two
cameras of a pair are triggered together and share their data.csv
timestamps; the pair's IMU time uses the left camera's timeshift (the right
one's, if the left frame is missing). Line numbers in messages are 1-based
lines of the CSV file, the header being line 1.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import imagecodecs
import numpy as np

from clearance_engine.errors import RecordingError
from clearance_engine.geo import recording as rec

N_CAMERAS = 4
PAIR_NAMES = ("upper", "lower")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# Left/right timeshifts further apart than this get a note (pairs are one trigger).
_TIMESHIFT_NOTE_NS = 1_000_000


@dataclass(frozen=True)
class FrameProblem:
    """One degraded frame of a recording (reported and skipped, not fatal).

    file: the ``camN/data.csv`` the frame's row is in; row: its 1-based line
    number (header = line 1); reason: what is wrong.
    """

    file: str
    row: int
    reason: str

    def __str__(self) -> str:
        return f"{self.file}: line {self.row}: {self.reason}"


@dataclass(frozen=True, eq=False)
class ImageRef:
    """One camera image: where it is, or the decoded pixels for live sources.

    camera: ``"cam0"`` ...; timestamp_ns: image clock, int ns (data.csv).
    path: the image file, or None for an in-memory frame; row: data.csv line
    (None for live frames); image: (H, W, 3) or (H, W) uint8 when already
    decoded; problem: a reason known before decoding (missing file, size).
    """

    camera: str
    timestamp_ns: int
    path: Path | None = None
    row: int | None = None
    image: np.ndarray | None = None
    problem: str | None = None


@dataclass(frozen=True, eq=False)
class PairFrame:
    """One exposure of a stereo pair (both cameras share the trigger).

    pair: 0 upper (cam0/cam1), 1 lower (cam2/cam3).
    timestamp_ns: image clock, int ns (the data.csv timestamp).
    timestamp_imu_ns: pose clock, ``timestamp_ns + timeshift_cam_imu``.
    left, right: the images, None where that camera has no frame.
    """

    pair: int
    timestamp_ns: int
    timestamp_imu_ns: int
    left: ImageRef | None
    right: ImageRef | None

    @property
    def problems(self) -> tuple[str, ...]:
        """Reasons this pair frame cannot be used as is (empty when fine)."""
        out = []
        for side, ref in (("left", self.left), ("right", self.right)):
            if ref is None:
                out.append(f"missing {side} image")
            elif ref.problem:
                out.append(f"{side} image: {ref.problem}")
        return tuple(out)


@dataclass(eq=False)
class Flight:
    """An opened flight folder (see :func:`open_flight`).

    rig: the four-camera :class:`~clearance_engine.geo.recording.Rig`; poses:
    ``pose/data.csv``; frames: the pair frames of pair 0 (upper) and pair 1
    (lower), each in increasing time; problems: degraded frames found so
    far (decoding adds to it); notes: what the readers ignored.
    """

    path: Path
    rig: rec.Rig
    poses: rec.Poses
    frames: tuple[tuple[PairFrame, ...], tuple[PairFrame, ...]]
    problems: list[FrameProblem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    # conditions.yaml at the root (analysis.conditions.SurveyConditions), None if absent
    conditions: object | None = None

    def pair_frames(self, k: int) -> tuple[PairFrame, ...]:
        """Pair frames of pair ``k`` (0 upper, 1 lower), increasing time."""
        return self.frames[k]

    def load(self, ref: ImageRef | None) -> tuple[np.ndarray | None, str | None]:
        """Decode one image: ``(image, None)`` or ``(None, reason)``.

        image: (H, W, 3) uint8 BGR or (H, W) uint8 gray, at the calibrated
        size. A failure is appended to :attr:`problems` (once per image).
        """
        if ref is None:
            return None, "missing image"
        if ref.image is not None:
            return ref.image, None
        if ref.problem:
            return None, ref.problem
        image, reason = decode_image(ref.path, self.rig[ref.camera].resolution)
        if reason is not None:
            self._report(ref, reason)
        return image, reason

    def load_pair(self, frame: PairFrame) -> tuple[np.ndarray | None, np.ndarray | None, tuple[str, ...]]:
        """``(left, right, reasons)`` of one pair frame; reasons empty when both decoded."""
        reasons = list(frame.problems)
        images = []
        for side, ref in (("left", frame.left), ("right", frame.right)):
            if ref is None or ref.problem:
                images.append(None)
                continue
            image, reason = self.load(ref)
            if reason is not None:
                reasons.append(f"{side} image: {reason}")
            images.append(image)
        return images[0], images[1], tuple(reasons)

    def _report(self, ref: ImageRef, reason: str) -> None:
        csv_path = str(self.path / "mav0" / ref.camera / "data.csv")
        problem = FrameProblem(csv_path, int(ref.row or 0), f"data/{ref.path.name}: {reason}")
        if problem not in self.problems:
            self.problems.append(problem)


def png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG header, or None if the file is not a PNG."""
    got = image_header(path)
    return got[1] if got is not None and got[0] == "png" else None


# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic):
# every SOFn but DHT (C4), JPG (C8) and DAC (CC).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD9)})
_JPEG_MAX_MARKERS = 1024                 # segments scanned before giving up on a SOF
_JPEG_MAX_SCAN_BYTES = 4 * 1024 * 1024   # APPn segments (EXIF, ICC) before the SOF


def _jpeg_size(f) -> tuple[int, int] | None:
    """(width, height) from the SOF segment of an open JPEG, after its SOI."""
    for _ in range(_JPEG_MAX_MARKERS):
        if f.tell() > _JPEG_MAX_SCAN_BYTES:
            return None
        byte = f.read(1)
        if byte != b"\xff":
            return None
        marker = f.read(1)
        while marker == b"\xff":             # fill bytes
            marker = f.read(1)
        if not marker:
            return None
        m = marker[0]
        if m in _JPEG_STANDALONE:
            continue
        if m in (0xD9, 0xDA):                 # end of image / start of scan before any SOF
            return None
        seg = f.read(2)
        if len(seg) < 2:
            return None
        length = struct.unpack(">H", seg)[0]
        if length < 2:
            return None
        if m in _JPEG_SOF:
            body = f.read(5)
            if len(body) < 5:
                return None
            h, w = struct.unpack(">HH", body[1:5])
            return (int(w), int(h)) if w and h else None   # height 0: defined later (DNL)
        f.seek(length - 2, 1)
    return None


def image_header(path: Path) -> tuple[str, tuple[int, int] | None] | None:
    """``(format, (width, height))`` from a PNG (IHDR) or JPEG (SOFn) header,
    whatever the file is named; size None when a JPEG's SOF is not found.
    None when the file is neither (or cannot be read). Reads a few bytes to a
    few kB; never decodes."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
            if head[:8] == _PNG_SIGNATURE:
                if len(head) < 24 or head[12:16] != b"IHDR":
                    return "png", None
                w, h = struct.unpack(">II", head[16:24])
                return "png", (int(w), int(h))
            if head[:2] == b"\xff\xd8":
                f.seek(2)
                return "jpeg", _jpeg_size(f)
    except OSError:
        return None
    return None


def decode_image(path: Path, resolution: tuple[int, int]) -> tuple[np.ndarray | None, str | None]:
    """Decode one 8-bit image and check it against ``resolution`` (width, height).

    Returns ``(image, None)``, image (H, W, 3) uint8 BGR or (H, W) uint8, or
    ``(None, reason)``. BGRA is reduced to BGR (alpha has no meaning here).
    """
    # The header first, whatever the extension: a file is decoded only when
    # it is a PNG or JPEG of the calibrated size, so decoding is bounded by
    # the rig's resolution (a 20000x20000 image is never decoded).
    w, h = resolution
    header = image_header(path)
    if header is None:
        return None, "not a PNG or JPEG image (file header); not decoded"
    fmt, size = header
    if size is None:
        return None, f"{fmt.upper()} header without an image size (corrupt); not decoded"
    if size != (w, h):
        return None, f"image is {size[0]}x{size[1]} ({fmt.upper()} header), calibration says {w}x{h}; not decoded"
    try:
        data = path.read_bytes()
    except OSError as exc:
        return None, f"cannot read the image ({exc.strerror or exc})"
    if fmt == "png" and len(data) > 25 and data[24] == 8 and data[25] in (0, 2):
        # 8-bit gray or RGB, what recorders write: imagecodecs' libspng takes
        # about 0.8x cv2's CPU per 1280x960 PNG (0.8-0.93x libpng's, measured
        # side by side) and releases the GIL as cv2 does (the reader thread
        # decodes beside the chain); pixels are identical, and a tRNS chunk
        # gives no alpha.
        try:
            image = imagecodecs.spng_decode(data)
        except (RuntimeError, ValueError):
            return None, "cannot decode the PNG (corrupt or truncated)"
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR, dst=image)
    else:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None, "cv2 cannot decode the image (corrupt or not an image)"
    if image.dtype != np.uint8:
        return None, f"image is {image.dtype}, expected 8-bit"
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        return None, f"image has shape {image.shape}, expected gray or BGR"
    if image.shape[:2] != (h, w):
        return None, f"image is {image.shape[1]}x{image.shape[0]}, calibration says {w}x{h}"
    return image, None


def _order_reason(ts: int, prev: int) -> str:
    return f"timestamp order (t {ts} ns <= previous {prev} ns: the camera clock went back)"


def _read_camera(flight: Path, cam: rec.Camera, problems: list[FrameProblem],
                 notes: list[str]) -> tuple[list[ImageRef], list[tuple[ImageRef, int]]]:
    """ImageRefs of one camera from its data.csv (path, existence and header size checked).

    Returns (refs in increasing time, late) where ``late`` holds (ref, previous
    timestamp) for rows whose timestamp does not increase (a clock jump): they
    become degraded frame sets ``timestamp order``, the run goes on.
    """
    cam_dir = flight / "mav0" / cam.name
    if not cam_dir.is_dir():
        raise RecordingError(f"{cam_dir}: camera folder missing (rig.yaml calibrates {cam.name}; "
                             f"expected mav0/{cam.name}/data.csv and mav0/{cam.name}/data/)")
    csv_path = cam_dir / "data.csv"
    # The core's read_image_index makes a missing image fatal; here it is a
    # degraded frame, so the rows are read with the core's own CSV helpers.
    refs: list[ImageRef] = []
    late: list[tuple[ImageRef, int]] = []
    prev = None
    w, h = cam.resolution
    sizes: list[tuple[ImageRef, tuple[int, int]]] = []
    for line_no, (ts_text, name) in rec._read_rows(csv_path, rec.IMAGE_INDEX_HEADER, notes):
        ts = rec._timestamp(csv_path, line_no, ts_text)
        if not name:
            raise RecordingError(f"{csv_path}: line {line_no}: filename '' must be a file "
                                 f"name relative to data/")
        path = rec.image_path(cam_dir, name, csv_path, line_no)   # never outside the flight
        problem = None
        if not path.is_file():
            problem = f"image data/{name} does not exist"
        if prev is not None and ts <= prev:
            ref = ImageRef(cam.name, ts, path, line_no, problem=problem)
            late.append((ref, prev))
            problems.append(FrameProblem(str(csv_path), line_no, _order_reason(ts, prev)))
            continue
        prev = ts
        ref = ImageRef(cam.name, ts, path, line_no, problem=problem)
        if problem is None:
            header = image_header(path)
            if header is not None and header[1] is not None:
                sizes.append((ref, header[1]))
        refs.append(ref)
    wrong = [(ref, size) for ref, size in sizes if size != (w, h)]
    if sizes and len(wrong) == len(sizes):
        ref, (iw, ih) = wrong[0]
        raise RecordingError(f"{csv_path}: line {ref.row}: image data/{ref.path.name} is {iw}x{ih}, "
                             f"calibration {cam.name}.resolution is {w}x{h}, and so is every image "
                             f"of {cam.name} (wrong calibration or wrong camera folder)")
    bad = {id(ref): size for ref, size in wrong}
    out = []
    for ref in refs:
        if id(ref) in bad:
            iw, ih = bad[id(ref)]
            ref = ImageRef(ref.camera, ref.timestamp_ns, ref.path, ref.row,
                           problem=f"image data/{ref.path.name} is {iw}x{ih}, calibration says {w}x{h}")
        if ref.problem:
            problems.append(FrameProblem(str(csv_path), int(ref.row), ref.problem))
        out.append(ref)
    return out, late


def _pair_up(k: int, left_cam: rec.Camera, right_cam: rec.Camera, left: list[ImageRef],
             right: list[ImageRef], flight: Path, problems: list[FrameProblem],
             notes: list[str], late_left: list[tuple[ImageRef, int]] = (),
             late_right: list[tuple[ImageRef, int]] = ()) -> tuple[PairFrame, ...]:
    """Pair frames by shared timestamp; a frame without its partner is reported.

    Late rows (timestamp going back) are paired among themselves and placed
    in the stream right after the frame they followed in data.csv, so the
    sync gate sees the clock go back and degrades their frame sets.
    """
    if abs(left_cam.timeshift_ns - right_cam.timeshift_ns) > _TIMESHIFT_NOTE_NS:
        notes.append(f"{left_cam.name}/{right_cam.name}: timeshift_cam_imu differ by "
                     f"{abs(left_cam.timeshift_cam_imu - right_cam.timeshift_cam_imu) * 1e3:.3g} ms; "
                     f"the pair uses {left_cam.name}'s")

    def pairs(left_refs, right_refs, report: bool) -> list[PairFrame]:
        by_ts_l: dict[int, ImageRef] = {}
        by_ts_r: dict[int, ImageRef] = {}
        for refs, by_ts in ((left_refs, by_ts_l), (right_refs, by_ts_r)):
            for r in refs:
                by_ts.setdefault(r.timestamp_ns, r)    # a repeated late stamp: its first row
        out = []
        for ts in sorted(by_ts_l.keys() | by_ts_r.keys()):
            lref, rref = by_ts_l.get(ts), by_ts_r.get(ts)
            for have, have_cam, miss_cam, side in ((lref, left_cam, right_cam, "right"),
                                                   (rref, right_cam, left_cam, "left")):
                if report and have is not None and (lref is None or rref is None):
                    problems.append(FrameProblem(str(flight / "mav0" / have_cam.name / "data.csv"), int(have.row),
                                                 f"{miss_cam.name} has no frame at timestamp {ts} "
                                                 f"(missing {side} image of the {PAIR_NAMES[k]} pair)"))
            shift = left_cam.timeshift_ns if lref is not None else right_cam.timeshift_ns
            out.append(PairFrame(k, ts, ts + shift, lref, rref))
        return out

    ordered = pairs(left, right, True)
    if not late_left and not late_right:
        return tuple(ordered)
    after = {id(r): prev for r, prev in (*late_left, *late_right)}
    by_anchor: dict[int, list[PairFrame]] = {}
    for f in pairs([r for r, _ in late_left], [r for r, _ in late_right], False):
        ref = f.left if f.left is not None else f.right
        by_anchor.setdefault(after[id(ref)], []).append(f)
    out = []
    for f in ordered:
        out.append(f)
        out.extend(sorted(by_anchor.pop(f.timestamp_ns, ()), key=lambda g: (g.left or g.right).row))
    for rest in by_anchor.values():        # anchors of the other camera only
        out.extend(rest)
    return tuple(out)


def open_flight(path) -> Flight:
    """Open a FLIGHT folder (recording-format v1) with four cameras.

    Reads rig.yaml (four cameras required), each ``mav0/camN/data.csv``,
    ``mav0/pose/data.csv``; checks image files and sizes (PNG headers) and
    pairs cam0/cam1 and cam2/cam3 by timestamp. Nothing is decoded yet:
    :meth:`Flight.load` / :meth:`Flight.load_pair` do that.

    Raises :class:`RecordingError` (file and line named) for what makes the
    recording unusable; degraded frames go to :attr:`Flight.problems`.
    """
    path = Path(path)
    if not path.is_dir():
        raise RecordingError(f"{path}: flight folder not found")
    rig = rec.require_four(rec.load_rig(path / "rig.yaml"))
    notes: list[str] = list(rig.notes)
    if len(rig) > N_CAMERAS:
        notes.append(f"{path / 'rig.yaml'}: cameras beyond cam3 ignored ({len(rig)} calibrated)")
    problems: list[FrameProblem] = []
    read = [_read_camera(path, rig[i], problems, notes) for i in range(N_CAMERAS)]
    refs, late = [r for r, _ in read], [lt for _, lt in read]
    poses = rec.read_poses(path / "mav0" / "pose" / "data.csv")
    notes.extend(poses.notes)
    frames = tuple(_pair_up(k, *rig.pair(k), refs[2 * k], refs[2 * k + 1], path, problems, notes,
                            late[2 * k], late[2 * k + 1])
                   for k in range(2))
    from clearance_engine.analysis.conditions import load_conditions

    conditions = load_conditions(path)       # optional survey conditions (v1.1)
    if conditions is not None:
        notes.extend(conditions.notes)
    return Flight(path=path, rig=rig, poses=poses, frames=frames, problems=problems, notes=notes,
                  conditions=conditions)
