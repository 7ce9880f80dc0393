"""Image evidence of violation tracks (issue 24): JPEG crops of the real camera images.

After a frame set is judged, every track it touched whose minimum this
frame set set (a new track: its first sighting too) gets photos:

* the **ground camera** (left of the lower pair, rig camera 2): the
  obstacle's surface point below the track's minimum (the measured
  ``ground_alt_m`` under the conductor point) projected into the original
  image (not rectified) through rig, pose and lens model; a fixed window
  (``EvidenceParams.crop_px``, clipped at the borders) around it, widened
  up to ``max_zoom`` times (then scaled down to ``crop_px``) to hold the
  conductor point above it too;
* the **line camera** (left of the upper pair, rig camera 0): the conductor
  point, when it is in view.

On each crop: the conductor of that frame set (its judged points), the
plumb line from the conductor point down to the surface, a ring on the
surface point and a tick on the conductor point, and the class and
clearance. JPEG at ``jpeg_quality`` (lowered in steps while above
``max_jpeg_bytes``).

What is kept stays bounded per track: the first sighting and the current
minimum (the store drops the old minimum when a lower one comes; see
clearance_engine.audit.store.EvidencePhoto). The photos go into the frame
set's own transaction (Engine.process(photos=...)), and which track needs
a photo depends only on the tracks and what the store holds, so a resumed
run keeps the photos an uninterrupted one does. Obstacles seen only in
part (top unseen, clearance NaN) get their first sighting only (the seen
top marked); growth-forecast tracks get none.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from clearance_engine.arrays import check_shape
from clearance_engine.audit.store import EvidencePhoto
from clearance_engine.geo import geometry as geom
from clearance_engine.records import FORECAST, FrameJudgement, Track, split_condition

GROUND_CAMERA = 2          # rig index: left camera of the lower pair (looks at the obstacles)
LINE_CAMERA = 0            # left camera of the upper pair (looks at the conductors)

# BGR
_OBSTACLE = (0, 0, 255)
_CONDUCTOR = (0, 255, 255)
_PLUMB = (255, 255, 255)


@dataclass(frozen=True)
class EvidenceParams:
    """crop_px: (width, height) of a photo at most; max_zoom: the image window
    it is cut from may be up to this many times larger (to hold the conductor
    above the obstacle too), then it is scaled down to crop_px;
    jpeg_quality: the first quality tried, lowered by 10 down to
    min_quality while the bytes exceed max_jpeg_bytes; line_camera: also
    photograph the conductor with the upper pair's left camera when it is
    in view."""

    crop_px: tuple[int, int] = (320, 240)
    max_zoom: float = 4.0
    jpeg_quality: int = 85
    min_quality: int = 45
    max_jpeg_bytes: int = 60_000
    line_camera: bool = True


def project(camera, pose, corridor, points_world) -> np.ndarray:
    """(N, 2) float64 pixel positions (OpenCV: the first pixel's centre at 0)
    of world points in ``camera``'s original image (its lens model applied)
    seen from ``pose``; NaN behind the camera."""
    pts = check_shape(points_world, ["N", 3], "points_world")
    out = np.full((len(pts), 2), np.nan)
    if not len(pts):
        return out
    geo = corridor.to_wgs84(pts)
    cam = geom.geodetic_to_cam_points(geo[:, 1], geo[:, 0], geo[:, 2], camera.T_cam_imu, pose.q_body_to_ned,
                                      pose.lat_deg, pose.lon_deg, pose.alt_m)
    ahead = cam[:, 2] > 1e-6
    if not ahead.any():
        return out
    K, D = camera.K, np.asarray(camera.distortion_coeffs, dtype=np.float64)
    obj = cam[ahead].reshape(-1, 1, 3)
    zero = np.zeros(3)
    if camera.distortion_model == "equidistant":
        px, _ = cv2.fisheye.projectPoints(obj, zero, zero, K, D)
    else:
        px, _ = cv2.projectPoints(obj, zero, zero, K, D)
    out[ahead] = px.reshape(-1, 2)
    return out


def in_image(px, size) -> np.ndarray:
    """(N,) bool: pixel positions inside an image of ``size`` (width, height)."""
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    w, h = size
    with np.errstate(invalid="ignore"):
        return (px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] <= h - 0.5)


def crop_window(subject_px, image_size, crop_px, context_px=None, max_zoom: float = 4.0
                ) -> tuple[int, int, int, int]:
    """(x0, y0, width, height) of the image window a photo is cut from: at
    least ``crop_px``, at its aspect, holding the subject and, where that fits
    within ``max_zoom`` times ``crop_px``, the context point too (the
    conductor above an obstacle) with a margin; moved inside the image
    (smaller where the image is). A subject nearer an edge than the margin
    stays in, off centre."""
    (W, H), (cw, ch) = image_size, crop_px
    sx, sy = float(subject_px[0]), float(subject_px[1])
    lo, hi = np.array([sx, sy]), np.array([sx, sy])
    if context_px is not None and np.isfinite(context_px).all():
        lo, hi = np.minimum(lo, context_px), np.maximum(hi, context_px)
    pad = 0.15 * float((hi - lo).max()) + 16.0
    w, h = max(cw, hi[0] - lo[0] + 2 * pad), max(ch, hi[1] - lo[1] + 2 * pad)
    w, h = max(w, h * cw / ch), max(h, w * ch / cw)          # the crop's aspect
    w, h = min(w, max_zoom * cw), min(h, max_zoom * ch)
    w, h = min(int(round(w)), W), min(int(round(h)), H)
    # centred on what it holds, but never so far that the subject leaves it
    cx = float(np.clip((lo[0] + hi[0]) / 2, sx - w / 2 + 16, sx + w / 2 - 16))
    cy = float(np.clip((lo[1] + hi[1]) / 2, sy - h / 2 + 16, sy + h / 2 - 16))
    x0 = int(np.clip(round(cx - w / 2), 0, W - w))
    y0 = int(np.clip(round(cy - h / 2), 0, H - h))
    return x0, y0, w, h


def to_photo(px, window, scale: float) -> np.ndarray:
    """Image pixel positions (N, 2) -> positions in the photo cut from
    ``window`` (x0, y0, w, h) and resized by ``scale`` (cv2.resize's pixel
    centres). Inverse: image = (photo + 0.5) / scale - 0.5 + (x0, y0)."""
    x0, y0 = window[:2]
    return (np.asarray(px, dtype=np.float64) - (x0, y0) + 0.5) * scale - 0.5


def encode_jpeg(image: np.ndarray, params: EvidenceParams) -> bytes:
    """JPEG bytes of a BGR image within params.max_jpeg_bytes where the
    quality floor allows (else the smallest tried)."""
    q = int(params.jpeg_quality)
    while True:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, q])
        if not ok:
            raise ValueError("JPEG encoding failed")
        if len(buf) <= params.max_jpeg_bytes or q - 10 < params.min_quality:
            return buf.tobytes()
        q -= 10


class EvidenceCamera:
    """Makes the photos of one run (see the module docstring).

    ``capture(frame_set, judgement, touched_tracks)`` -> the frame set's
    EvidencePhoto list (what Engine.process(photos=...) takes, bound to the
    frame set with functools.partial); ``restore(store.evidence(run_id=...))``
    on a resume, so that a track's kept minimum is known."""

    def __init__(self, rig, corridor, params: EvidenceParams = EvidenceParams()):
        self.rig, self.corridor, self.params = rig, corridor, params
        self.cameras = []               # (rig camera, image index, which pose)
        if rig is not None and len(rig.cameras) > GROUND_CAMERA:
            self.cameras.append((rig.cameras[GROUND_CAMERA], GROUND_CAMERA, "lower"))
        if params.line_camera and rig is not None and len(rig.cameras) > LINE_CAMERA:
            self.cameras.append((rig.cameras[LINE_CAMERA], LINE_CAMERA, "upper"))
        self._minimum: dict[str, float] = {}     # tracker id -> clearance of its kept minimum

    def restore(self, rows) -> None:
        """The kept minima of a run's stored photos (``store.evidence(run_id=...)``)."""
        self._minimum = {r["tracker_id"]: float(r["clearance_m"]) for r in rows if r["minimum"]}

    def capture(self, fs, judgement: FrameJudgement, touched: list[Track]) -> list[EvidencePhoto]:
        if fs.images is None or not touched:
            return []
        ts = int(judgement.frame_ts)
        photos = []
        for t in touched:
            cls, condition = split_condition(t.ground_class)
            if condition == FORECAST:
                continue
            first = t.first_ts == ts and t.frames == 1
            c = float(t.min_clearance_m)
            minimum = (math.isfinite(c) and self._minimum.get(t.id) != c and t.last_ts == ts
                       and _row_of(judgement, t.point_world) is not None)
            if not (first or minimum):
                continue
            shots = self._shots(fs, judgement, t, cls, first, minimum)
            if shots and minimum:
                self._minimum[t.id] = c
            photos += shots
        return photos

    def _shots(self, fs, j: FrameJudgement, t: Track, cls: str, first: bool, minimum: bool) -> list[EvidencePhoto]:
        conductor = np.asarray(t.point_world, dtype=np.float64)
        row = _row_of(j, conductor)
        surface = None
        if t.evidence is not None:                      # seen only in part: the seen top
            top = t.evidence.get("seen_top_world")
            if top is not None and None not in top:
                surface = np.asarray(top, dtype=np.float64)
        elif row is not None and math.isfinite(float(j.ground_alt_m[row])):
            surface = np.array([conductor[0], conductor[1], float(j.ground_alt_m[row])])
        line = np.empty((0, 3))
        if row is not None:
            same = np.asarray(j.conductor_id, dtype=object) == j.conductor_id[row]
            if j.conductor_id[row] is not None and same.sum() > 1:
                idx = np.flatnonzero(same)
                line = np.asarray(j.points_world)[idx[np.argsort(np.asarray(j.chainage_m)[idx], kind="stable")]]
        label = f"{cls} {t.min_clearance_m:.2f} m" if math.isfinite(t.min_clearance_m) else f"{cls} top unseen"
        out = []
        for camera, index, which in self.cameras:
            image = fs.images[index] if len(fs.images) > index else None
            pose = fs.lower_pose if which == "lower" else fs.upper_pose
            if image is None or pose is None:
                continue
            size = (image.shape[1], image.shape[0])
            pts = np.vstack([conductor, surface if surface is not None else np.full(3, np.nan), line])
            px = project(camera, pose, self.corridor, pts)
            seen = in_image(px, size)
            if which == "lower" and seen[1]:
                subject, centre, context = "obstacle", px[1], (px[0] if seen[0] else None)
            elif seen[0]:
                subject, centre, context = "conductor", px[0], (px[1] if seen[1] else None)
            else:
                continue
            window = crop_window(centre, size, self.params.crop_px, context, self.params.max_zoom)
            x0, y0, w, h = window
            crop = _bgr(np.asarray(image)[y0:y0 + h, x0:x0 + w])
            scale = min(1.0, self.params.crop_px[0] / w, self.params.crop_px[1] / h)
            if scale < 1.0:
                crop = cv2.resize(crop, (max(1, round(w * scale)), max(1, round(h * scale))),
                                  interpolation=cv2.INTER_AREA)
            local = to_photo(px, window, scale)
            inside = in_image(local, (crop.shape[1], crop.shape[0]))
            _draw(crop, local, inside, label)
            out.append(EvidencePhoto(
                track_id=t.id, camera=camera.name, subject=subject, width_px=crop.shape[1],
                height_px=crop.shape[0], crop_origin_px=(x0, y0),
                marker_px=tuple(local[1]) if inside[1] else None,
                conductor_px=tuple(local[0]) if inside[0] else None, clearance_m=float(t.min_clearance_m),
                first=first, minimum=minimum, jpeg=encode_jpeg(crop, self.params), scale=scale))
        return out


def _row_of(j: FrameJudgement, point_world) -> int | None:
    """The judged point of this frame set at ``point_world`` (a track's minimum
    is a copy of one), or None: the minimum came from another frame set."""
    pts = np.asarray(j.points_world, dtype=np.float64)
    if not len(pts):
        return None
    hit = np.flatnonzero(np.all(pts == np.asarray(point_world, dtype=np.float64), axis=1))
    return int(hit[0]) if hit.size else None


def _bgr(image: np.ndarray) -> np.ndarray:
    """A BGR copy to draw on (the frame set's images stay as they are)."""
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    return np.array(image[:, :, :3], order="C", copy=True)


def _draw(crop: np.ndarray, px: np.ndarray, inside: np.ndarray, label: str) -> None:
    """Conductor (rows 2:), plumb line (0 -> 1), surface ring, conductor tick and label, in place."""
    h, w = crop.shape[:2]
    s = max(1, round(min(w, h) / 120))           # line width and marker size follow the crop
    sh = 4                                        # sub-pixel bits of cv2's drawing

    def fixed(p):
        return (round(p[0] * (1 << sh)), round(p[1] * (1 << sh)))

    line = px[2:][np.isfinite(px[2:]).all(axis=1)]
    if len(line) > 1:
        cv2.polylines(crop, [np.round(line * (1 << sh)).astype(np.int32).reshape(-1, 1, 2)], False,
                      _CONDUCTOR, s, cv2.LINE_AA, sh)
    if np.isfinite(px[:2]).all():
        cv2.line(crop, fixed(px[0]), fixed(px[1]), _PLUMB, s, cv2.LINE_AA, sh)
    if inside[1]:
        cv2.circle(crop, fixed(px[1]), (4 * s) << sh, _OBSTACLE, s + 1, cv2.LINE_AA, sh)
    if inside[0]:
        x, y = px[0]
        cv2.line(crop, fixed((x - 4 * s, y)), fixed((x + 4 * s, y)), _CONDUCTOR, s + 1, cv2.LINE_AA, sh)
    scale = 0.35 * s
    cv2.putText(crop, label, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), s + 2, cv2.LINE_AA)
    cv2.putText(crop, label, (3, h - 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), s, cv2.LINE_AA)
