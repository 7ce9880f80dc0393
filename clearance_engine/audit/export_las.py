"""LAS 1.4 point cloud of a findings store (issue 24, item 4), through laspy.

The store keeps one conductor point per measurement, the height of the
surface observed below it (the plumb line), and (schema v8) the surface
cells the judge used, one per 0.25 m voxel and run. The export writes,
per measurement of a judgement set,

- the conductor point (x, y, z world) as ASPRS class 14 (wire conductor);
- where a surface below was observed (ground_alt_m not null), the surface
  point (x, y, ground_alt_m) with the ASPRS class of its ground class
  (GROUND_CLASS_TO_ASPRS: other 2 ground, tree 5 high vegetation, building 6,
  river 9 water, road 11 road surface, anything else 1 unclassified);

then every kept surface point with the ASPRS class of its ground class,
clearance NaN and status 255 (no judgement of its own).

Point format 6, coordinates in the run's projected local CRS (metres,
scale 0.001, heights WGS 84 ellipsoidal as in the store), the CRS as an
OGC WKT (WKT1, as the LAS 1.4 specification asks) coordinate system VLR;
WKT1 without AXIS means easting, northing, which is what LAS x, y hold (the
world frame is always_xy), even for an EPSG CRS defined northing first.
Extra dimensions (both points of a measurement carry its values):

- ``clearance_m`` float32: the measurement's clearance, NaN where unknown;
- ``status`` uint8: STATUS_CODES (0 unverified, 1 safe, 2 warning,
  3 violation).

point_source_id is the run id; gps_time the frame time as adjusted
standard GPS time (GPS seconds - 1e9). laspy is imported only here (the
``audit`` extra).
"""
from __future__ import annotations

import json

import numpy as np

from ..errors import StoreError
from ..records import SAFE, UNVERIFIED, VIOLATION, WARNING
from .export import _resolve, check_output_path, replaced_when_done
from .store import FindingsStore

ASPRS_UNCLASSIFIED, ASPRS_GROUND, ASPRS_HIGH_VEGETATION = 1, 2, 5
ASPRS_BUILDING, ASPRS_WATER, ASPRS_ROAD, ASPRS_WIRE_CONDUCTOR = 6, 9, 11, 14
GROUND_CLASS_TO_ASPRS = {"other": ASPRS_GROUND, "tree": ASPRS_HIGH_VEGETATION,
                         "building": ASPRS_BUILDING, "river": ASPRS_WATER, "road": ASPRS_ROAD}
STATUS_CODES = {UNVERIFIED: 0, SAFE: 1, WARNING: 2, VIOLATION: 3}
STATUS_NONE = 255        # a kept surface point: it carries no judgement of its own
POINT_FORMAT = 6
SCALE_M = 0.001
# GPS time runs ahead of UTC by the leap seconds since 1980: 18 s since
# 2017-01-01 (no leap second has been added since).
GPS_MINUS_UTC_S = 18
_GPS_EPOCH_UNIX_S = 315_964_800          # 1980-01-06T00:00:00Z
_ADJUSTED_GPS_OFFSET_S = 1e9             # LAS "adjusted standard GPS time"
INFO_USER_ID = "clearance"  # 16 bytes at most, NUL-terminated


def _gps_time(frame_ts_ns: np.ndarray) -> np.ndarray:
    unix_s = frame_ts_ns.astype(np.float64) / 1e9
    return unix_s - _GPS_EPOCH_UNIX_S + GPS_MINUS_UTC_S - _ADJUSTED_GPS_OFFSET_S


def _store_crs(store: FindingsStore):
    """The one projected CRS of the store's runs (pyproj.CRS)."""
    from pyproj import CRS

    names = sorted({r["local_crs"] for r in store.runs()})
    if not names:
        raise StoreError(f"{store.path}: no run in the store: no CRS for a LAS file")
    if len(names) > 1:
        raise StoreError(f"{store.path}: runs are in several CRSs ({', '.join(names)}); "
                         "a LAS file holds one")
    crs = CRS(names[0])
    if not crs.is_projected:
        raise StoreError(f"{store.path}: local CRS {names[0]} is not projected; LAS needs metres")
    return crs


def las_points(store: FindingsStore, judgement_set: int | None = None) -> dict[str, np.ndarray]:
    """The points ``write_las`` writes, as arrays (conductor points first, in
    store order, then the surface points): xyz (N, 3) float64 world m,
    classification (N,) uint8, clearance_m (N,) float32, status (N,) uint8,
    run_id (N,) int64, frame_ts (N,) int64 ns."""
    jset = _resolve(store, judgement_set)
    rows = [] if jset is None else store.measurements(judgement_set=jset)
    n = len(rows)
    xyz = np.array([(m["x"], m["y"], m["z"]) for m in rows], dtype=np.float64).reshape(n, 3)
    ground = np.array([m["ground_alt_m"] for m in rows], dtype=np.float64)
    clearance = np.array([m["clearance_m"] for m in rows], dtype=np.float32)
    status = np.array([STATUS_CODES[m["status"]] for m in rows], dtype=np.uint8)
    run_id = np.array([m["run_id"] for m in rows], dtype=np.int64)
    frame_ts = np.array([m["frame_ts"] for m in rows], dtype=np.int64)
    ground_cls = np.array([GROUND_CLASS_TO_ASPRS.get(m["ground_class"], ASPRS_UNCLASSIFIED)
                           for m in rows], dtype=np.uint8)
    finite = np.isfinite(xyz).all(axis=1)
    below = finite & np.isfinite(ground)
    surface = np.column_stack([xyz[below, :2], ground[below]])
    kept = store.surface_points()                         # the judge's surface cells (schema v8)
    k = len(kept["run_id"])
    kept_cls = np.array([GROUND_CLASS_TO_ASPRS.get(c, ASPRS_UNCLASSIFIED) for c in kept["ground_class"]],
                        dtype=np.uint8)
    return {
        "xyz": np.concatenate([xyz[finite], surface, kept["points_world"]]),
        "classification": np.concatenate([np.full(int(finite.sum()), ASPRS_WIRE_CONDUCTOR, np.uint8),
                                          ground_cls[below], kept_cls]),
        "clearance_m": np.concatenate([clearance[finite], clearance[below], np.full(k, np.nan, np.float32)]),
        "status": np.concatenate([status[finite], status[below], np.full(k, STATUS_NONE, np.uint8)]),
        "run_id": np.concatenate([run_id[finite], run_id[below], kept["run_id"]]),
        "frame_ts": np.concatenate([frame_ts[finite], frame_ts[below], kept["frame_ts"]]),
    }


def write_las(store: FindingsStore, path, judgement_set: int | None = None) -> dict[int, int]:
    """Write the judged conductor points and the surface points below them
    as LAS 1.4 (see the module doc); returns {ASPRS class: points}.

    The file is written next to ``path`` and moved into place (an error
    leaves no half file). StoreError when laspy is missing or the store has no
    single projected CRS; OutputError (export.check_output_path) when the
    folder does not exist or ``path`` is the store or one of its files.
    """
    try:
        import laspy
        from laspy.vlrs.known import WktCoordinateSystemVlr
        from pyproj.enums import WktVersion
    except ImportError:
        raise StoreError("LAS export needs laspy: pip install 'clearance-engine[audit]'") from None
    path = check_output_path(path, store.path)      # never the store or its -wal/-shm; folder exists
    crs = _store_crs(store)
    jset = _resolve(store, judgement_set)
    pts = las_points(store, jset)
    xyz = pts["xyz"]

    header = laspy.LasHeader(point_format=POINT_FORMAT, version="1.4")
    header.add_extra_dims([
        laspy.ExtraBytesParams("clearance_m", np.float32, "clearance m, NaN unknown"),
        laspy.ExtraBytesParams("status", np.uint8, "0unv 1safe 2warn 3viol 255none"),
    ])
    header.scales = np.full(3, SCALE_M)
    header.offsets = np.floor(xyz.min(axis=0)) if len(xyz) else np.zeros(3)
    header.system_identifier = "clearance-engine findings"
    header.generating_software = "clearance-engine"
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD
    header.vlrs.append(WktCoordinateSystemVlr(crs.to_wkt(WktVersion.WKT1_GDAL)))
    header.global_encoding.wkt = True
    info = {"judgement_set": jset, "rules": None if jset is None else store.judgement_set_rules(jset),
            "crs": crs.to_string(), "heights": "WGS 84 ellipsoidal",
            "status_codes": STATUS_CODES, "classes": {"14": "conductor point of a measurement",
                                                      **{str(v): f"surface below: {k}"
                                                         for k, v in GROUND_CLASS_TO_ASPRS.items()},
                                                      "1": "surface below: unclassified"}}
    header.vlrs.append(laspy.VLR(INFO_USER_ID, 1, "findings export",
                                 json.dumps(info, sort_keys=True).encode()))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.classification = pts["classification"]
    las.return_number = np.ones(len(xyz), np.uint8)
    las.number_of_returns = np.ones(len(xyz), np.uint8)
    las.point_source_id = np.clip(pts["run_id"], 0, 65535).astype(np.uint16)
    las.gps_time = _gps_time(pts["frame_ts"])
    las.clearance_m = pts["clearance_m"]
    las.status = pts["status"]
    try:
        with replaced_when_done(path) as tmp:
            las.write(str(tmp))
    except ValueError as exc:          # laspy refusing the points
        raise StoreError(f"{path}: LAS export failed: {exc}") from None
    classes, counts = np.unique(pts["classification"], return_counts=True)
    return {int(c): int(n) for c, n in zip(classes, counts)}


__all__ = ["ASPRS_WIRE_CONDUCTOR", "GROUND_CLASS_TO_ASPRS", "STATUS_CODES", "POINT_FORMAT",
           "las_points", "write_las"]
