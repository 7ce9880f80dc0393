"""Survey history: every obstacle of a span matched across the surveys of the span.

A survey of a span is the measurements of that span recorded on one UTC
date (every run of that date; the date is the frame sets' recording time,
not the time they were processed). Per survey and span, the measured
obstacle points (finite clearance, a class that is not bare surface:
``SURFACE_CLASSES``) are grouped by class and plan position (single link
within ``link_m``); an obstacle's clearance in a survey is the minimum of its
group, at the plan position and chainage of that point.

Groups of one class are the same obstacle across surveys when some point of
one lies within ``match_radius_m`` (plan) of some point of the other. The
change per year is the least-squares slope of the minimum clearance over the
survey dates (negative: it grew toward the line).

An obstacle missing from the latest survey is *removed* only where that
survey measured a clearance within ``link_m`` of at least half of its points
(the place was seen, the obstacle was not); else it is *not seen* (unseen is
not gone). In
the same way an obstacle of the latest survey is *new* only where the
survey before measured the place; else it is *first seen*.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from collections import defaultdict

import numpy as np

from ..judging.tracker import cluster_xy
from ..records import SAFE, VIOLATION, WARNING
from . import FleetError

SURFACE_CLASSES = ("other", "road", "river")    # ground, not an obstacle that grows or is built
JUDGED = (VIOLATION, WARNING, SAFE)
YEAR_S = 365.25 * 86400.0

_ROWS_SQL = """
SELECT f.run_id AS run_id, f.frame_ts AS frame_ts, m.id AS measurement_id, m.x AS x, m.y AS y,
       m.lon AS lon, m.lat AS lat, m.span_id AS span_id, m.chainage_m AS chainage_m,
       m.ground_class AS ground_class, m.clearance_m AS clearance_m, j.status AS status
FROM measurements m
JOIN frames f ON f.id = m.frame_id
JOIN runs r ON r.id = f.run_id
LEFT JOIN judgements j ON j.measurement_id = m.id AND j.judgement_set = r.live_judgement_set
"""


class SqliteReader:
    """An archive (or any findings store) opened read-only."""

    placeholder = "?"

    def __init__(self, path):
        from ..audit.store import FindingsStore

        self.path = str(path)
        self.store = FindingsStore(path, readonly=True)
        self.db = self.store._db      # the store's read-only (possibly migrated) connection

    def has_table(self, name: str) -> bool:
        return self.db.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                               (name,)).fetchone() is not None

    def query(self, sql: str, args=()) -> list[dict]:
        return [dict(r) for r in self.db.execute(sql, args)]

    def close(self):
        self.store.close()


def open_reader(target):
    from .archive import is_dsn

    if is_dsn(target):
        from .postgis import PostgisReader

        return PostgisReader(str(target))
    return SqliteReader(target)


def _date(ts_ns: int) -> str:
    return _dt.datetime.fromtimestamp(int(ts_ns) / 1e9, tz=_dt.timezone.utc).date().isoformat()


def _parse_date(text: str) -> _dt.date:
    try:
        return _dt.date.fromisoformat(str(text))
    except ValueError:
        raise FleetError(f"--not-judged-since '{text}': give a date as YYYY-MM-DD") from None


def survey_history(archive, *, spans=None, not_judged_since: str | None = None,
                   match_radius_m: float = 3.0, link_m: float = 2.0) -> dict:
    """The history of ``archive`` (SQLite path or postgresql:// DSN); see the
    module docstring. spans: span ids to keep (None: all)."""
    reader = open_reader(archive)
    return history_from(reader, str(archive), spans=spans, not_judged_since=not_judged_since,
                        match_radius_m=match_radius_m, link_m=link_m)


class _StoreReader(SqliteReader):
    """A reader over an open FindingsStore (closing it leaves the store open)."""

    def __init__(self, store):
        self.path, self.store, self.db = str(store.path), None, store._db

    def close(self):
        pass


def history_from(reader, name: str, *, spans=None, not_judged_since: str | None = None,
                 match_radius_m: float = 3.0, link_m: float = 2.0, keep_points: bool = False) -> dict:
    """survey_history over an open reader (closed at the end). keep_points:
    each obstacle also gets ``points_xy``, (K, 2) plan m, its points of every
    survey (for ``measured_growth``)."""
    archive = name
    try:
        since = _parse_date(not_judged_since) if not_judged_since else None
        if not (match_radius_m > 0 and link_m > 0):
            raise FleetError("match radius and link distance must be positive (m)")
        runs = {int(r["id"]): r for r in reader.query("SELECT id, run_key, local_crs FROM runs")}
        sql, args = _ROWS_SQL, []
        if spans:
            sql += f" WHERE m.span_id IN ({', '.join([reader.placeholder] * len(spans))})"
            args = list(spans)
        rows = reader.query(sql, args)
        known_spans = _corridor_spans(reader)
    finally:
        reader.close()
    _plan_xy(rows, runs)
    by_span: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        if r["span_id"] is not None:
            by_span[r["span_id"]].append(r)
    span_ids = sorted(set(by_span) | ({s for s in known_spans if not spans or s in spans}))
    out_spans, new, removed = [], [], []
    for sid in span_ids:
        entry = _span_history(sid, by_span.get(sid, []), runs, match_radius_m, link_m)
        for o in entry["obstacles"]:
            xy = o.pop("_xy")
            if keep_points:
                o["points_xy"] = xy
        out_spans.append(entry)
        new += [o["id"] for o in entry["obstacles"] if o["state"] == "new"]
        removed += [o["id"] for o in entry["obstacles"] if o["state"] == "removed"]
    out = {"archive": str(archive), "match_radius_m": match_radius_m, "spans": out_spans,
           "new": new, "removed": removed}
    if since is not None:
        out["not_judged_since"] = {
            "date": since.isoformat(),
            "spans": [{"span_id": s["span_id"], "last_judged": s["last_judged"]} for s in out_spans
                      if s["last_judged"] is None or _dt.date.fromisoformat(s["last_judged"]) < since]}
    return out


def _plan_xy(rows: list[dict], runs: dict) -> None:
    """Plan positions in one frame: the first run's local CRS (a run in
    another CRS is brought there through its lon/lat)."""
    crs = {runs[k]["local_crs"] for k in runs}
    if len(crs) <= 1:
        return
    from ..geo.crs import LocalFrame

    frame = LocalFrame(runs[min(runs)]["local_crs"])
    base = runs[min(runs)]["local_crs"]
    idx = [i for i, r in enumerate(rows) if runs[int(r["run_id"])]["local_crs"] != base]
    if idx:
        lon = np.array([_num(rows[i]["lon"]) for i in idx])
        lat = np.array([_num(rows[i]["lat"]) for i in idx])
        xy = frame.to_world(lon, lat)
        for k, i in enumerate(idx):
            rows[i]["x"], rows[i]["y"] = float(xy[k, 0]), float(xy[k, 1])


def _corridor_spans(reader) -> set[str]:
    """Span ids of the corridor models the archive keeps (YAML), so a span
    never measured is listed too."""
    import yaml

    if not reader.has_table("archive_corridors"):
        return set()
    out = set()
    for r in reader.query("SELECT text FROM archive_corridors"):
        try:
            doc = yaml.safe_load(r["text"])
            out |= {str(s["id"]) for s in (doc or {}).get("spans", []) if isinstance(s, dict) and "id" in s}
        except (yaml.YAMLError, AttributeError, TypeError):
            continue                   # another format: its spans show once measured
    return out


def _num(v) -> float:
    return math.nan if v is None else float(v)


def _near(a: np.ndarray, b: np.ndarray, radius: float) -> bool:
    """Whether some point of a (N, 2) is within radius of some point of b (M, 2)."""
    if not len(a) or not len(b):
        return False
    for k in range(0, len(a), 512):
        d2 = ((a[k:k + 512, None, :] - b[None, :, :]) ** 2).sum(axis=2)
        if (d2 <= radius * radius).any():
            return True
    return False


def _covered(seen_xy: np.ndarray, pts: np.ndarray, radius: float) -> bool:
    """Whether a survey saw the place of an obstacle: at least half of its
    points have a measured clearance within ``radius`` (plan)."""
    if not len(seen_xy) or not len(pts):
        return False
    hit = np.zeros(len(pts), dtype=bool)
    for k in range(0, len(pts), 256):
        d2 = ((pts[k:k + 256, None, :] - seen_xy[None, :, :]) ** 2).sum(axis=2)
        hit[k:k + 256] = (d2 <= radius * radius).any(axis=1)
    return bool(hit.mean() >= 0.5)


def _span_history(span_id: str, rows: list[dict], runs: dict, radius: float, link_m: float) -> dict:
    by_date: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_date[_date(r["frame_ts"])].append(r)
    dates = sorted(by_date)
    surveys, found = [], []        # found[k]: obstacle groups of survey k
    for d in dates:
        rs = by_date[d]
        clear = np.array([_num(r["clearance_m"]) for r in rs])
        xy = np.array([[_num(r["x"]), _num(r["y"])] for r in rs]).reshape(-1, 2)
        seen = np.isfinite(clear) & np.isfinite(xy).all(axis=1)
        judged = [r for r in rs if r["status"] in JUDGED]
        surveys.append({"date": d, "run_ids": sorted({int(r["run_id"]) for r in rs}),
                        "run_keys": sorted({runs[int(r["run_id"])]["run_key"] for r in rs}),
                        "measurements": len(rs), "judged": len(judged),
                        "_seen_xy": xy[seen]})
        groups = []
        cls = np.array([r["ground_class"] or "" for r in rs], dtype=object)
        for c in sorted({k for k in cls[seen] if k and k not in SURFACE_CLASSES}):
            idx = np.flatnonzero(seen & (cls == c))
            for g in cluster_xy(xy[idx], link_m):
                members = idx[g]
                best = members[np.argmin(clear[members])]
                r = rs[best]
                groups.append({"ground_class": c, "xy": xy[members], "min_clearance_m": float(clear[best]),
                               "chainage_m": _num(r["chainage_m"]), "x": float(xy[best, 0]),
                               "y": float(xy[best, 1]), "measurement_id": int(r["measurement_id"]),
                               "run_id": int(r["run_id"]), "frame_ts": int(r["frame_ts"]),
                               "points": int(len(members))})
        found.append(groups)
    # chains: obstacles matched survey to survey (a group joins the chain it touches)
    chains: list[dict] = []
    for k, groups in enumerate(found):
        for g in sorted(groups, key=lambda g: g["chainage_m"] if math.isfinite(g["chainage_m"]) else 0.0):
            hit = None
            for ch in chains:
                if ch["ground_class"] == g["ground_class"] and _near(ch["last_xy"], g["xy"], radius):
                    hit = ch
                    break
            if hit is None:
                hit = {"ground_class": g["ground_class"], "seen": {}, "last_xy": g["xy"]}
                chains.append(hit)
            prev = hit["seen"].get(k)
            if prev is None or g["min_clearance_m"] < prev["min_clearance_m"]:
                hit["seen"][k] = g
            hit["last_xy"] = g["xy"] if prev is None else np.vstack([hit["last_xy"], g["xy"]])
    last = len(dates) - 1
    obstacles = []
    for n, ch in enumerate(sorted(chains, key=lambda c: min(g["chainage_m"] for g in c["seen"].values())), 1):
        ks = sorted(ch["seen"])
        per = []
        for k in ks:
            g = ch["seen"][k]
            per.append({"date": dates[k], "run_id": g["run_id"], "run_key": runs[g["run_id"]]["run_key"],
                        "min_clearance_m": g["min_clearance_m"], "chainage_m": g["chainage_m"],
                        "x": g["x"], "y": g["y"], "measurement_id": g["measurement_id"], "points": g["points"],
                        "frame_ts": g["frame_ts"]})
        change = per[-1]["min_clearance_m"] - per[0]["min_clearance_m"] if len(per) > 1 else None
        rate = _slope([p["frame_ts"] for p in per], [p["min_clearance_m"] for p in per])
        all_xy = np.vstack([ch["seen"][k]["xy"] for k in ks])
        state = "persisting"
        if last > 0 and ks[-1] < last:
            state = "removed" if _covered(surveys[last]["_seen_xy"], all_xy, link_m) else "not_seen"
        elif last > 0 and ks == [last]:
            state = "new" if _covered(surveys[last - 1]["_seen_xy"], all_xy, link_m) else "first_seen"
        elif last == 0:
            state = "first_seen"
        obstacles.append({"id": f"{span_id}:{ch['ground_class']}:{n}", "ground_class": ch["ground_class"],
                          "chainage_m": per[-1]["chainage_m"], "x": per[-1]["x"], "y": per[-1]["y"],
                          "surveys": per, "change_m": change, "change_per_year_m": rate, "state": state,
                          "_xy": all_xy})
    judged_dates = [s["date"] for s in surveys if s["judged"]]
    for s in surveys:
        s.pop("_seen_xy")
    return {"span_id": span_id, "surveys": surveys, "last_judged": judged_dates[-1] if judged_dates else None,
            "obstacles": obstacles}


def _slope(ts_ns, values) -> float | None:
    """Least-squares change per year (m/yr); None with fewer than two surveys
    or all on one day."""
    if len(values) < 2:
        return None
    t = np.array(ts_ns, dtype=np.float64) / 1e9 / YEAR_S
    v = np.array(values, dtype=np.float64)
    if np.ptp(t) < 1.0 / 365.25:
        return None
    t = t - t.mean()
    return float((t * (v - v.mean())).sum() / (t * t).sum())


def measured_growth(store, *, match_radius_m: float = 3.0, link_m: float = 2.0) -> list[dict]:
    """The obstacles of an open FindingsStore (an archive) measured in two or
    more surveys: span_id, ground_class, id, rate_m_per_year (growth toward
    the line: minus the change per year of its minimum clearance), surveys
    (how many), points_xy (K, 2) plan m of its points in every survey, in
    the first run's local CRS. Empty for a store of one survey date."""
    hist = history_from(_StoreReader(store), str(store.path), match_radius_m=match_radius_m, link_m=link_m,
                        keep_points=True)
    return [{"span_id": s["span_id"], "ground_class": o["ground_class"], "id": o["id"],
             "rate_m_per_year": -float(o["change_per_year_m"]), "surveys": len(o["surveys"]),
             "points_xy": o["points_xy"]}
            for s in hist["spans"] for o in s["obstacles"] if o["change_per_year_m"] is not None]


def format_history(hist: dict) -> str:
    lines = []
    for s in hist["spans"]:
        dates = ", ".join(f"{x['date']} ({x['measurements']} measurements)" for x in s["surveys"]) or "none"
        lines.append(f"span {s['span_id']}: surveys {dates}; last judged {s['last_judged'] or 'never'}")
        for o in s["obstacles"]:
            per = "  ".join(f"{p['date']} {p['min_clearance_m']:.2f} m" for p in o["surveys"])
            rate = ("" if o["change_per_year_m"] is None else
                    f"  change {o['change_m']:+.2f} m ({o['change_per_year_m']:+.2f} m/yr)")
            lines.append(f"  {o['id']:<22} {o['state']:<10} @ {o['chainage_m']:.1f} m  {per}{rate}")
    lines.append(f"new since the last survey: {', '.join(hist['new']) or 'none'}")
    lines.append(f"removed: {', '.join(hist['removed']) or 'none'}")
    nj = hist.get("not_judged_since")
    if nj is not None:
        items = ", ".join(f"{x['span_id']} ({x['last_judged'] or 'never'})" for x in nj["spans"]) or "none"
        lines.append(f"not judged since {nj['date']}: {items}")
    return "\n".join(lines)


def report_section(store) -> dict | None:
    """The inspection report's "Survey history" section as view data (plain
    formatted strings; the audit report's history template draws it) for a
    store that is a line archive (has archive_sources); None for a flight's store."""
    reader = _StoreReader(store)
    if not reader.has_table("archive_sources"):
        return None
    hist = history_from(reader, str(store.path))

    def s(v):
        return "" if v is None else str(v)

    spans = []
    for sp in hist["spans"]:
        obstacles = [{"id": s(o["id"]), "ground_class": s(o["ground_class"]), "state": s(o["state"]),
                      "chainage_m": f"{o['chainage_m']:.1f}" if math.isfinite(o["chainage_m"]) else "",
                      "surveys": [{"date": s(p["date"]), "min_clearance_m": f"{p['min_clearance_m']:.2f}"}
                                  for p in o["surveys"]],
                      "change_m": "" if o["change_m"] is None else f"{o['change_m']:+.2f}",
                      "change_per_year_m": "" if o["change_per_year_m"] is None
                      else f"{o['change_per_year_m']:+.2f}"}
                     for o in sp["obstacles"]]
        spans.append({"span_id": s(sp["span_id"]),
                      "dates": ", ".join(x["date"] for x in sp["surveys"]) or "none",
                      "last_judged": s(sp["last_judged"] or "never"), "obstacles": obstacles})
    return {"match_radius_m": f"{hist['match_radius_m']:g}", "spans": spans,
            "new": ", ".join(hist["new"]) or "none", "removed": ", ".join(hist["removed"]) or "none"}


def dumps(hist: dict) -> str:
    return json.dumps(hist, indent=2, allow_nan=False)


__all__ = ["survey_history", "history_from", "measured_growth", "report_section", "format_history", "open_reader",
           "SqliteReader", "SURFACE_CLASSES"]
