"""Where a synthetic flight's clearance error comes from (issue 4).

Runs the flight through `clearance onboard run`'s chain (or reads an existing
findings store) and splits each measurement's error against the truth
directly below into parts, using the scene's exact surface (fixtures.world):

    conductor height   measured minus true conductor height
    conductor plan     plan distance from the measured to the true point (the
                       measurement's foot on the true conductor, evaluation.truth_foot)
    definition         the judge's measurand (highest true surface within the
                       support radius of the true point) minus the surface
                       directly below it, as a clearance difference
    plan shift         the same measurand at the measured plan position
                       minus at the true one (ground height)
    ground             the measured ground minus the measurand at the measured
                       plan position (what stereo, cells and the judge add)

    .venv/bin/python benchmarks/error_budget.py /tmp/fl/farmland-survey-1 --scene farmland --seed 1

The scene and seed must be those the flight was rendered from (`clearance sim
flight --scene S --seed N`).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", type=Path)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--db", type=Path, help="an existing findings store of this flight (else it is run)")
    args = ap.parse_args(argv)

    from clearance_engine.audit.store import FindingsStore
    from clearance_engine.judging.judge import JudgeParams
    from clearance_engine.onboard.run import run_flight

    db = args.db
    if db is None:
        db = Path(tempfile.mkdtemp()) / "findings.db"
        run_flight(args.flight, db)
    radius = JudgeParams().support_radius_m
    with FindingsStore(db, create=False) as store:
        parts = error_parts(args.flight, store, args.scene, args.seed, radius)
    if parts is None:
        print("no measurement with a clearance on a true conductor")
        return 1
    n = len(parts["total, against directly below"])
    print(f"{args.flight.name}: {n} measurements with a clearance on a true conductor, "
          f"support radius {radius:g} m")
    print(f"{'part':<32} {'mean |e|':>9} {'p95 |e|':>9} {'mean':>8} {'median':>8}")
    for name, e in parts.items():
        if name == "by surface":
            continue
        e = e[np.isfinite(e)]
        print(f"{name:<32} {np.abs(e).mean():>9.3f} {np.percentile(np.abs(e), 95):>9.3f} "
              f"{e.mean():>+8.3f} {np.median(e):>+8.3f}")
    print(f"\nthe ground part by the measurand's surface (flat: the true surface within the support "
          f"disk spans at most {FLAT_SPAN_M:g} m; issue 21: |bias| <= 0.10 m on flat roofs)")
    print(f"{'surface':<32} {'n':>5} {'mean':>8} {'median':>8} {'mean |e|':>9}")
    ground = parts["ground (measured - measurand)"]
    for name, sel in parts["by surface"].items():
        e = ground[sel & np.isfinite(ground)]
        if len(e):
            print(f"{name:<32} {len(e):>5} {e.mean():>+8.3f} {np.median(e):>+8.3f} {np.abs(e).mean():>9.3f}")
    return 0


# A support disk whose true surface spans at most this is flat (a plain roof,
# paving, a field): the max-of-noisy-cells bias shows there undiluted.
FLAT_SPAN_M = 0.10


def error_parts(flight: Path, store, scene: str, seed: int, radius_m: float):
    """{part: (K,) array}, in the order of the module docstring, over the
    store's measurements with a clearance on a true conductor, in store
    order (as `clearance eval flight` selects them), or None without one.
    "total, against the measurand", the error against the judge's measurand
    at the measurement's foot taken from the scene's exact surface, is what
    eval_flights.py reports as MAE@x."""
    from clearance_engine.evaluation.flights import true_conductors, truth_foot
    from clearance_engine.fixtures.world import build_world
    from clearance_engine.geo.corridor import load_corridor

    corridor = load_corridor(flight / "corridor.yaml")
    world = build_world(scene, seed)

    def to_scene(points_world):          # corridor frame -> the scene's world frame
        lonlat = corridor.to_wgs84(points_world)
        return world.geodetic_to_world(lonlat[:, 1], lonlat[:, 0], lonlat[:, 2])

    gt, true_pts, true_clear, _ = true_conductors(flight, corridor.to_world)
    meas = store.measurements(None)
    if not meas:
        return None
    pts = np.array([[m["x"], m["y"], m["z"]] for m in meas], dtype=np.float64)
    clear = np.array([m["clearance_m"] for m in meas], dtype=np.float64)
    ground_alt = np.array([m["ground_alt_m"] for m in meas], dtype=np.float64)
    foot = truth_foot(pts, true_pts, gt)          # the true conductor point of each measurement
    ok = np.isfinite(clear) & (foot.dist_m <= 0.5)
    if not ok.any():
        return None
    meas_s = to_scene(pts[ok])
    true_s = to_scene(np.column_stack([foot.interpolate(true_pts[:, i]) for i in range(3)])[ok])
    ground_s = to_scene(np.column_stack([pts[ok, :2], ground_alt[ok]]))[:, 2]
    top_true, _ = world.support_top(true_s, radius_m)
    top_meas, cls_meas = world.support_top(meas_s, radius_m)

    err = clear[ok] - foot.nearer(true_clear)[ok]          # as `clearance eval flight`
    return {
        "total, against directly below": err,
        "total, against the measurand": (meas_s[:, 2] - ground_s) - (true_s[:, 2] - top_true),
        "conductor height": meas_s[:, 2] - true_s[:, 2],
        "conductor plan": np.hypot(*(meas_s[:, :2] - true_s[:, :2]).T),
        "definition (clearance)": (true_s[:, 2] - top_true) - foot.nearer(true_clear)[ok],
        "plan shift (ground)": top_meas - top_true,
        "ground (measured - measurand)": ground_s - top_meas,
        "by surface": by_surface(world, cls_meas, meas_s, radius_m),
    }


def by_surface(world, cls, points, radius_m: float) -> dict:
    """{surface name: (K,) bool} of the measurands' surfaces: their class
    (the scene's codes) and, for buildings and bare ground, whether the true
    surface within the support disk is flat (spans at most FLAT_SPAN_M)."""
    from clearance_engine.fixtures import world as w

    ox, oy = w.disk_offsets(radius_m, 0.05)
    h = world.surface((points[:, 0, None] + ox).ravel(), (points[:, 1, None] + oy).ravel())[0]
    h = h.reshape(len(points), -1)
    span = np.nanmax(h, axis=1) - np.nanmin(h, axis=1)
    flat = span <= FLAT_SPAN_M
    names = {w.OTHER: "ground", w.TREE: "tree", w.BUILDING: "roof", w.ROAD: "road", w.RIVER: "river"}
    out = {}
    for code, name in names.items():
        sel = cls == code
        if code in (w.OTHER, w.BUILDING, w.ROAD):
            out[f"{name}, flat"] = sel & flat
            out[f"{name}, not flat"] = sel & ~flat
        else:
            out[name] = sel
    return out


if __name__ == "__main__":
    sys.exit(main())
