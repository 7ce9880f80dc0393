"""The photo that stands for a violation track in the report and the XLSX
register (issue 24): of the photos the onboard run kept (store.evidence),
the one at the track's minimum clearance taken by the ground camera
(subject "obstacle"), else the minimum's conductor view, else the first
sighting. JPEG bytes only: no image library in the core."""
from __future__ import annotations

from ..errors import StoreError
from .store import FindingsStore

_SUBJECT_ORDER = ("obstacle", "conductor")


def track_photo(store: FindingsStore, track_id, *, jpeg: bool = True) -> dict | None:
    """The photo of ``track_id`` (an ``evidence()`` dict, with the bytes as
    ``jpeg`` unless ``jpeg=False``), or None when the run kept none (a store
    before v10, evidence off, a forecast-only track)."""
    try:
        rows = store.evidence(track_id=track_id)
    except StoreError:
        return None
    if not rows:
        return None

    def rank(r):
        subject = _SUBJECT_ORDER.index(r["subject"]) if r["subject"] in _SUBJECT_ORDER else len(_SUBJECT_ORDER)
        return (not r["minimum"], subject, r["frame_ts"])

    best = dict(min(rows, key=rank))
    if jpeg:
        best["jpeg"] = store.evidence_jpeg(best["id"])
    return best


__all__ = ["track_photo"]
