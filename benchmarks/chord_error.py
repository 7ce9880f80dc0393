"""What a wrong design chord costs the line reconstructor's span-direction prior.

The simulator's design geometry is exact and has no wind, so on rendered
flights the prior's chords are the true ones. This runs eval_flights.py
with the chords the pipeline hands over (Pipeline._along_rect) turned by
DEG about the vertical, as a corridor model off in azimuth (tower
positions) or a wire turned by wind would give:

    .venv/bin/python benchmarks/chord_error.py 2 farmland:survey:1 village:survey:7 --errors-out t.json

Every argument after DEG is eval_flights.py's.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv:
        print(__doc__)
        return 2
    try:
        turn_rad = np.radians(float(argv[0]))
    except ValueError:
        print(f"chord_error.py: the first argument is the turn in degrees, got {argv[0]!r}", file=sys.stderr)
        return 2
    import clearance_engine.onboard.pipeline as pipeline_mod

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import eval_flights

    original = pipeline_mod.Pipeline._along_rect

    def turned(self, k, pose, reach_m=500.0):
        along = original(self, k, pose, reach_m)
        if along is None:
            return None
        up = self._up_rect(k, pose)          # Rodrigues about the vertical
        return (along * np.cos(turn_rad) + np.cross(up, along) * np.sin(turn_rad)
                + np.outer(along @ up, up) * (1.0 - np.cos(turn_rad)))

    pipeline_mod.Pipeline._along_rect = turned
    try:
        return eval_flights.main(argv[1:])
    finally:
        pipeline_mod.Pipeline._along_rect = original


if __name__ == "__main__":
    sys.exit(main())
