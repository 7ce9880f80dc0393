"""Default observer: logs runs, frame summaries and confirmed violations.

Everything goes through the ``logging`` module (logger
``clearance_engine.plugins.console``): frame summaries at DEBUG (one per
frame would flood INFO at 10+ Hz), degraded frames at INFO, confirmed
violations at WARNING. Registered like any third-party plugin (entry point
``console_observer``).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from clearance_engine import records
from clearance_engine.hookspecs import hookimpl

log = logging.getLogger(__name__)


def _fmt_m(value: float) -> str:
    return "n/a" if value is None or math.isnan(value) else f"{value:.2f} m"


@hookimpl
def clearance_on_run_start(manifest: Mapping[str, Any]) -> None:
    log.info("run %s started (rules %s)", manifest.get("run_id", "?"),
             manifest.get("rules_id", "?"))


@hookimpl
def clearance_on_frame_judged(judgement: records.FrameJudgement, frame_ts: int) -> None:
    counts = judgement.counts()
    clearance = np.asarray(judgement.clearance_m, dtype=np.float64)
    finite = clearance[np.isfinite(clearance)]
    lowest = float(finite.min()) if finite.size else math.nan
    log.debug("frame %d: %d points, %s, min clearance %s", frame_ts, len(judgement),
              " ".join(f"{k}={v}" for k, v in counts.items()), _fmt_m(lowest))


@hookimpl
def clearance_on_frame_degraded(frame_ts: int, reason: str) -> None:
    log.info("frame %d degraded: %s", frame_ts, reason)


@hookimpl
def clearance_on_violation_confirmed(track: records.Track) -> None:
    log.warning("VIOLATION %s: span %s, %s below the conductor, clearance %s < %s "
                "at chainage %.1f m (%d frames)", track.id, track.span_id, track.ground_class,
                _fmt_m(track.min_clearance_m), _fmt_m(track.threshold_m), track.chainage_m,
                track.frames)


@hookimpl
def clearance_on_run_end(summary: Mapping[str, Any]) -> None:
    error = summary.get("error")
    log.log(logging.ERROR if error else logging.INFO, "run ended: %s",
            ", ".join(f"{k}={v}" for k, v in summary.items()))
