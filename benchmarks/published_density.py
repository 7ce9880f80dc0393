"""Flown as published (issue 21): reported measurements per metre of conductor
that the upper pair sees.

    .venv/bin/python benchmarks/published_density.py [--flights farmland:1 village:2 riverhill:3]

Per recorded published-profile flight (12 frame sets, 1280x960, from the
flight cache as benchmarks/realtime.py renders them): the metres of true
conductor (groundtruth/conductors.csv, its points' spacing) whose points
project into the conductor masks of both upper cameras (cam0, cam1; masks
dilated by 2 px) at each frame set's pose, counted once per phase bundle
(the sub-conductors of one span, phase and side, attached within
BUNDLE_M of each other: the chain reports a bundle as one conductor, as
detection_families.py scores it; the largest of its sub-conductors'
metres), against the measurements the
default chain reports for that frame set (every status: a conductor seen but
not observed below is reported `unverified`), and the run summary's reasons
for lines seen but not measured. Target: >= 2 reported measurements per metre seen.
"""
from __future__ import annotations

import argparse
import collections
import csv
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
TARGET_PER_M = 2.0
BUNDLE_M = 1.0        # sub-conductors attached closer than this are one phase bundle


def seen_m(flight: Path) -> dict[int, float]:
    """{frame_ts: metres of true conductor in both upper cameras' masks}."""
    from clearance_engine.geo.corridor import load_corridor
    from clearance_engine.onboard import evidence as ev
    from clearance_engine.onboard.flight import open_flight
    from clearance_engine.onboard.sources import RecordedFlightSource

    corridor = load_corridor(flight / "corridor.yaml")
    with open(flight / "groundtruth" / "conductors.csv", newline="", encoding="utf-8") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("#")]
    lat, lon, alt = (np.array([float(r[i]) for r in rows]) for i in (2, 3, 4))
    world = corridor.to_world(lon, lat, alt)
    key = np.array([r[0] + "/" + r[1] for r in rows], dtype=object)
    bundle = bundles(corridor)
    phase_of = np.array([bundle.get((r[0], r[1]), r[0] + "/" + r[1]) for r in rows], dtype=object)
    step = np.zeros(len(world))                 # each point stands for the way to the next of its conductor
    same = key[:-1] == key[1:]
    step[:-1][same] = np.linalg.norm(np.diff(world, axis=0), axis=1)[same]
    fl = open_flight(flight)
    out = {}
    for fs in RecordedFlightSource(fl):
        ok = np.ones(len(world), bool)
        for ci in (0, 1):
            mask = cv2.imread(str(flight / "groundtruth" / "masks" / f"cam{ci}" / f"{fs.upper_ts_ns}.png"), 0)
            if mask is None:
                raise SystemExit(f"{flight}: no conductor mask for cam{ci} at {fs.upper_ts_ns} (render with masks)")
            near = cv2.dilate(mask, np.ones((5, 5), np.uint8)) > 0
            px = ev.project(fl.rig.cameras[ci], fs.upper_pose, corridor, world)
            h, w = near.shape
            inside = np.isfinite(px).all(axis=1)
            inside[inside] = ((px[inside, 0] > -0.5) & (px[inside, 0] < w - 0.5)
                              & (px[inside, 1] > -0.5) & (px[inside, 1] < h - 0.5))
            vis = np.zeros(len(world), bool)
            xi = np.rint(px[inside]).astype(np.intp)
            vis[inside] = near[xi[:, 1], xi[:, 0]]
            ok &= vis
        per_sub = {}
        for k, m in zip(key[ok], step[ok]):
            per_sub[k] = per_sub.get(k, 0.0) + m
        per_phase = {}
        for k, m in per_sub.items():
            ph = phase_of[np.flatnonzero(key == k)[0]]
            per_phase[ph] = max(per_phase.get(ph, 0.0), m)
        out[int(fs.frame_ts_ns)] = float(sum(per_phase.values()))
    return out


def bundles(corridor) -> dict[tuple[str, str], str]:
    """{(conductor id, span id): bundle name} from the corridor's design
    conductors: those of one span and phase whose attachments lie within
    BUNDLE_M of each other (both ends) share the first one's name."""
    out, heads = {}, []
    for c in corridor.conductors:
        for h in heads:
            if (h.span_id == c.span_id and h.phase == c.phase and c.phase is not None
                    and max(np.hypot(*np.subtract(h.attach_from, c.attach_from)),
                            np.hypot(*np.subtract(h.attach_to, c.attach_to))) <= BUNDLE_M):
                out[(c.id, c.span_id)] = f"{h.id}/{h.span_id}"
                break
        else:
            heads.append(c)
            out[(c.id, c.span_id)] = f"{c.id}/{c.span_id}"
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", default=["farmland:1", "village:2", "riverhill:3"], metavar="SCENE:SEED")
    args = ap.parse_args(argv)
    from benchmarks.realtime import flight_path
    from clearance_engine.audit.store import FindingsStore
    from clearance_engine.onboard.run import run_flight

    print("| flight | seen m | reported | per m seen | by status | lines seen, not measured |\n|---|---|---|---|---|---|")
    for spec in args.flights:
        scene, seed = spec.split(":")
        flight = flight_path(scene, "published", int(seed))
        seen = seen_m(flight)
        with tempfile.TemporaryDirectory(prefix="density-") as tmp:
            summary = run_flight(flight, Path(tmp) / "f.db")
            with FindingsStore(Path(tmp) / "f.db") as store:
                meas = store.measurements()
        status = collections.Counter(m["status"] for m in meas)
        total = sum(seen.values())
        per_m = len(meas) / total if total > 0 else float("nan")
        why = ", ".join(f"{k} {v}" for k, v in sorted(summary.lines_seen_not_measured.items())) or "-"
        print(f"| {scene} published s{seed} | {total:.0f} | {len(meas)} | {per_m:.2f} | "
              f"{', '.join(f'{k} {v}' for k, v in sorted(status.items()))} | {why} |", flush=True)
    print(f"\ntarget: >= {TARGET_PER_M:g} reported measurements per metre seen")
    return 0


if __name__ == "__main__":
    sys.exit(main())
