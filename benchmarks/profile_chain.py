"""Where a frame set's time goes (issue 22): the default chain under pyinstrument
on three recorded flights, one per scene (survey profile, 12 frame sets,
1280x960, from the flight cache as benchmarks/realtime.py renders them).

    .venv/bin/python benchmarks/profile_chain.py [--flights farmland:survey:1 ...] [--top 12]

Prints, per flight, the stage medians the runner measures, then the
functions with the most self time in the main (processing) thread, as a
share of the profiled replay, inclusive of the libraries they call
(OpenCV, NumPy, SQLite are attributed to the product function that called
them). Decoding happens in the reader thread, overlapped with processing;
its time per frame set is measured apart (the source alone, no processing).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT = ("farmland:survey:1", "village:survey:2", "riverhill:survey:3")
OURS = ("clearance_engine", "onboard", "plugins", "fixtures")


def _ours(frame) -> bool:
    path = (frame.file_path or "").replace("\\", "/")
    return "site-packages" not in path and any(f"/{p}/" in path for p in OURS) or "/clearance_engine/" in path


def product_self_times(root) -> dict[str, float]:
    """Seconds per product function, each library frame's time added to the
    nearest product function above it."""
    out: dict[str, float] = defaultdict(float)

    def walk(frame, owner: str | None):
        if frame.is_synthetic:            # "[self]": already in its parent's total_self_time
            return
        if _ours(frame):
            rel = frame.file_path.replace("\\", "/")
            for p in OURS:
                if f"/{p}/" in rel:
                    rel = p + "/" + rel.split(f"/{p}/", 1)[1]
                    break
            owner = f"{rel}:{frame.function}"
        if owner is not None:
            out[owner] += frame.total_self_time
        for child in frame.children:
            walk(child, owner)

    walk(root, None)
    return out


def decode_s_per_frame_set(flight: Path) -> float:
    from clearance_engine.onboard.sources import RecordedFlightSource
    t0 = time.perf_counter()
    n = sum(1 for _ in RecordedFlightSource(flight))
    return (time.perf_counter() - t0) / max(1, n)


def profile(spec: str, top: int, work: Path) -> None:
    from pyinstrument import Profiler

    from benchmarks.realtime import flight_path
    from clearance_engine.onboard.run import run_flight

    scene, profile_name, seed = spec.split(":")
    flight = flight_path(scene, profile_name, int(seed))
    run_flight(flight, work / f"warm-{scene}.db")                 # imports, model loads, caches
    prof = Profiler(interval=0.002)
    prof.start()
    t0 = time.perf_counter()
    summary = run_flight(flight, work / f"{scene}.db")
    wall = time.perf_counter() - t0
    session = prof.stop()
    n = max(1, summary.judged)
    print(f"\n## {spec}: {wall / n:.3f} s per frame set ({summary.judged} judged, {wall:.1f} s); "
          f"decoding {decode_s_per_frame_set(flight):.3f} s per frame set in the reader thread")
    print("stage medians: " + ", ".join(f"{k} {v['median'] * 1000:.0f} ms" for k, v in summary.stage_latency_s.items()))
    times = product_self_times(session.root_frame())
    total = sum(times.values()) or 1.0
    print("\n| function | s per frame set | share |\n|---|---|---|")
    for name, s in sorted(times.items(), key=lambda kv: -kv[1])[:top]:
        print(f"| `{name}` | {s / n:.3f} | {s / total:.0%} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", default=list(DEFAULT), metavar="SCENE:PROFILE:SEED")
    ap.add_argument("--top", type=int, default=12)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="profile-") as tmp:
        for spec in args.flights:
            profile(spec, args.top, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
