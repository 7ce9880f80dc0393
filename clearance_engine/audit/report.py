"""Inspection report of a findings store: one self-contained HTML file.

Everything is inline (CSS, plots as base64 PNG): the file opens offline, with
no CDN and no external URL. Plots are drawn with matplotlib, imported only
inside the functions that draw (the core stays importable without it);
printing to PDF goes through headless Chromium where it is installed. The
HTML comes from the Jinja2 templates in ``templates/`` (autoescaped; jinja2
imported on first use): this module builds only their view data, plain
strings of formatted numbers and the base64 plots, and holds no markup.

Data functions (no matplotlib): ``span_summary`` (per span: measurements,
minimum clearance per class, violations) and ``coverage`` (judged versus
unverified chainage per span and conductor, with the re-fly list).
"""
from __future__ import annotations

import base64
import datetime as _dt
import functools
import io
import json
import math
import os
import shutil
import subprocess
import tempfile
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..arrays import json_value
from ..errors import ClearanceError, OutputError
from ..records import SAFE, STATUSES, UNVERIFIED, VIOLATION, WARNING
from .export import check_output_path, output_failed, temp_path_for, write_atomic
from .photos import track_photo
from .store import FindingsStore

NO_SPAN = "(none)"            # measurements outside every span
NO_CONDUCTOR = "(unknown)"    # measurements without a conductor id
STATUS_COLORS = {VIOLATION: "#d62728", WARNING: "#ff8c00", SAFE: "#2ca02c", UNVERIFIED: "#9e9e9e"}
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")
# Profile plots draw at most this many non-finding points per span (findings always).
_MAX_PLOT_POINTS = 20000


def _nan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _resolve(store: FindingsStore, judgement_set: int | None) -> int | None:
    if judgement_set is None:
        return store.latest_judgement_set()
    store.judgement_set_rules(judgement_set)  # StoreError for an unknown set
    return int(judgement_set)


# --------------------------------------------------------------------------
# data: summary per span, coverage and re-fly list
# --------------------------------------------------------------------------

def span_summary(store: FindingsStore, judgement_set: int | None = None, *,
                 measurements: list[dict] | None = None) -> dict:
    """Per span of one judgement set (default: the latest).

    Returns {"judgement_set", "rules", "spans": [{"span_id" (NO_SPAN for
    measurements outside every span), "measurements", "counts" {status: n},
    "min_clearance" {class: {"clearance_m", "threshold_m", "chainage_m",
    "measurement_id", "status"}} (measured clearances only), "violations"
    (violating measurements), "tracks" (violation track ids)}]}.
    """
    jset = _resolve(store, judgement_set)
    out = {"judgement_set": jset, "rules": None if jset is None else store.judgement_set_rules(jset),
           "spans": []}
    if jset is None:
        return out
    rows = store.measurements(judgement_set=jset) if measurements is None else measurements
    spans: dict[str, dict] = {}

    def entry(span):
        key = NO_SPAN if span is None else str(span)
        if key not in spans:
            spans[key] = {"span_id": key, "measurements": 0, "counts": dict.fromkeys(STATUSES, 0),
                          "min_clearance": {}, "violations": 0, "tracks": []}
        return spans[key]

    for m in rows:
        e = entry(m["span_id"])
        e["measurements"] += 1
        e["counts"][m["status"]] += 1
        if m["status"] == VIOLATION:
            e["violations"] += 1
        c = m["clearance_m"]
        if not _nan(c) and m["ground_class"] is not None:
            best = e["min_clearance"].get(m["ground_class"])
            if best is None or c < best["clearance_m"]:
                e["min_clearance"][m["ground_class"]] = {
                    "clearance_m": c, "threshold_m": None if _nan(m["threshold_m"]) else m["threshold_m"],
                    "chainage_m": None if _nan(m["chainage_m"]) else m["chainage_m"],
                    "measurement_id": m["measurement_id"], "status": m["status"]}
    for t in store.tracks(judgement_set=jset):
        entry(t["span_id"])["tracks"].append(t["id"])
    out["spans"] = sorted(spans.values(), key=lambda e: (e["span_id"] == NO_SPAN, e["span_id"]))
    for e in out["spans"]:
        e["min_clearance"] = dict(sorted(e["min_clearance"].items()))
    return out


def health_warnings(store: FindingsStore) -> list[str]:
    """Why the store's findings cannot be read as "nothing there": one line
    per run that judged nothing (no judged frame set or no measurement) and
    per run whose frame sets were degraded for a corridor mismatch (the
    conductors were far from the corridor model's). Any ``--fail-on`` gate
    fails on these."""
    out = []
    for r in store.run_health():
        name = f"run {r['id']} ({r['run_key']})"
        if r["judged_frames"] == 0 or r["measurements"] == 0:
            out.append(f"{name} judged nothing: {r['frames']} frame sets, {r['judged_frames']} "
                       f"judged, {r['measurements']} measurements; nothing found is not nothing there")
        if r["corridor_mismatch_frames"]:
            out.append(f"{name}: {r['corridor_mismatch_frames']} of {r['frames']} frame sets degraded "
                       "for a corridor mismatch (conductors far from the corridor model: is it "
                       "this line's?)")
    return out


def _runs(bins: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs [first, last] of sorted unique int bins."""
    if bins.size == 0:
        return []
    cut = np.flatnonzero(np.diff(bins) > 1) + 1
    return [(int(p[0]), int(p[-1])) for p in np.split(bins, cut)]


def coverage(store: FindingsStore, judgement_set: int | None = None, *, bin_m: float = 1.0,
             corridor=None, measurements: list[dict] | None = None) -> list[dict]:
    """Judged versus unverified chainage per span and conductor, and the re-fly list.

    Chainage is cut into ``bin_m`` bins. A bin is *judged* when at least one
    measurement in it (any frame) has a status other than unverified,
    *unverified* when it was measured but never judged, *unobserved* when no
    measurement fell in it. The extent of a span is [0, length] from the
    corridor model when one is given, else the measured chainage range;
    with a corridor, a span that was not measured at all is one unobserved
    row (conductor None). Measurements without span or chainage are left
    out (they are in ``span_summary``).

    Returns one dict per (span, conductor): span_id, conductor_id, extent_m
    (lo, hi), judged_m, unverified_m, unobserved_m, judged_fraction, and
    refly: [{"from_m", "to_m", "length_m", "unverified_m", "unobserved_m"}],
    the maximal stretches of bins that are not judged.
    """
    if not bin_m > 0:
        raise ClearanceError(f"coverage bin must be > 0 m, got {bin_m}")
    jset = _resolve(store, judgement_set)
    rows = [] if jset is None else (store.measurements(judgement_set=jset)
                                   if measurements is None else measurements)
    groups: dict[tuple[str, str], list[tuple[float, bool]]] = defaultdict(list)
    for m in rows:
        ch = m["chainage_m"]
        if m["span_id"] is None or _nan(ch):
            continue
        key = (str(m["span_id"]), NO_CONDUCTOR if m["conductor_id"] is None else str(m["conductor_id"]))
        groups[key].append((float(ch), m["status"] != UNVERIFIED))
    lengths = {} if corridor is None else {s.id: float(s.length_m) for s in corridor.spans}
    out = []
    for (span, cond), items in sorted(groups.items()):
        ch = np.array([c for c, _ in items])
        judged = np.array([j for _, j in items])
        if span in lengths:
            lo_m, hi_m = 0.0, lengths[span]
        else:
            lo_m, hi_m = float(np.floor(ch.min() / bin_m) * bin_m), float(np.ceil(ch.max() / bin_m) * bin_m)
            hi_m = max(hi_m, lo_m + bin_m)
        nb = max(1, int(math.ceil((hi_m - lo_m) / bin_m - 1e-9)))
        b = np.clip(np.floor((ch - lo_m) / bin_m).astype(np.int64), 0, nb - 1)
        seen = np.zeros(nb, dtype=bool)
        ok = np.zeros(nb, dtype=bool)
        seen[b] = True
        ok[b[judged]] = True
        out.append(_coverage_row(span, cond, lo_m, hi_m, bin_m, seen, ok))
    flown = {s for s, _ in groups}
    for span, length in lengths.items():
        if span not in flown:
            nb = max(1, int(math.ceil(length / bin_m - 1e-9)))
            out.append(_coverage_row(span, None, 0.0, length, bin_m, np.zeros(nb, bool),
                                     np.zeros(nb, bool)))
    return out


def _coverage_row(span, cond, lo_m, hi_m, bin_m, seen, ok) -> dict:
    nb = len(seen)
    widths = np.full(nb, bin_m)
    widths[-1] = (hi_m - lo_m) - bin_m * (nb - 1)  # the last bin ends at the span's end
    refly = []
    for a, z in _runs(np.flatnonzero(~ok)):
        part = slice(a, z + 1)
        refly.append({"from_m": lo_m + a * bin_m, "to_m": min(hi_m, lo_m + (z + 1) * bin_m),
                      "length_m": float(widths[part].sum()),
                      "unverified_m": float(widths[part][seen[part]].sum()),
                      "unobserved_m": float(widths[part][~seen[part]].sum())})
    total = float(widths.sum())
    judged_m = float(widths[ok].sum())
    return {"span_id": span, "conductor_id": cond, "extent_m": (lo_m, hi_m), "judged_m": judged_m,
            "unverified_m": float(widths[seen & ~ok].sum()), "unobserved_m": float(widths[~seen].sum()),
            "judged_fraction": judged_m / total if total > 0 else 0.0, "refly": refly}


def grade_order_of(analysis: dict) -> list[str]:
    """Grades, most severe first, as the store's runs recorded them (else the default)."""
    from ..analysis.grading import DEFAULT_GRADING

    for ra in analysis.get("design", []):
        order = (ra.get("design") or {}).get("grading_order")
        if order:
            return list(order)
    return DEFAULT_GRADING.order


def severity(track: dict) -> tuple[int, float]:
    """Sort key, worst first: deficit (threshold - min clearance, m) descending;
    tracks with an unknown minimum (top unseen) after the measured ones."""
    mc, thr = track["min_clearance_m"], track["threshold_m"]
    if _nan(mc) or _nan(thr):
        return (1, 0.0)
    return (0, -(thr - mc))


def load_corridor_of(store: FindingsStore):
    """The corridor model the first run was judged against (its copy kept in
    the store, else the file its manifest names), or None (the report then
    draws without it)."""
    from .corridors import corridor_of_store

    try:
        return corridor_of_store(store)[0]
    except ClearanceError:
        return None


# --------------------------------------------------------------------------
# plots (matplotlib, imported here only)
# --------------------------------------------------------------------------

def _figure(w_in: float, h_in: float):
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    fig = Figure(figsize=(w_in, h_in), dpi=100)
    return fig, fig.add_subplot(1, 1, 1)


def _png(fig, dpi: int = 100) -> str:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def profile_plot(span_id: str, rows: list[dict]) -> str:
    """Chainage vs clearance per conductor of one span; threshold lines per class;
    violations marked; no-surface columns as observed-depth lower bounds.
    Returns a base64 PNG."""
    fig, ax = _figure(10, 3.6)
    rng = np.random.default_rng(0)
    conductors = sorted({NO_CONDUCTOR if m["conductor_id"] is None else m["conductor_id"] for m in rows})
    cmap = {c: f"C{i % 10}" for i, c in enumerate(conductors)}
    plain = [m for m in rows if m["status"] in (SAFE, UNVERIFIED)]
    if len(plain) > _MAX_PLOT_POINTS:
        keep = set(rng.choice(len(plain), _MAX_PLOT_POINTS, replace=False).tolist())
        plain = [m for i, m in enumerate(plain) if i in keep]
    shown = plain + [m for m in rows if m["status"] in (VIOLATION, WARNING)]
    for c in conductors:
        pts = [(m["chainage_m"], m["clearance_m"]) for m in shown
               if (m["conductor_id"] or NO_CONDUCTOR) == c and not _nan(m["clearance_m"])
               and not _nan(m["chainage_m"])]
        if pts:
            x, y = np.array(pts).T
            ax.scatter(x, y, s=4, color=cmap[c], label=f"conductor {c}", alpha=0.7, linewidths=0)
    bound = [(m["chainage_m"], m["observed_depth_m"]) for m in shown
             if _nan(m["clearance_m"]) and not _nan(m["chainage_m"]) and not _nan(m["observed_depth_m"])]
    if bound:
        x, y = np.array(bound).T
        ax.scatter(x, y, s=8, marker="^", color="#9e9e9e", alpha=0.5, linewidths=0,
                   label="no surface seen: observed depth (lower bound)")
    for status, marker, size in ((WARNING, "o", 18), (VIOLATION, "x", 30)):
        pts = [(m["chainage_m"], m["clearance_m"]) for m in rows if m["status"] == status
               and not _nan(m["clearance_m"]) and not _nan(m["chainage_m"])]
        if pts:
            x, y = np.array(pts).T
            ax.scatter(x, y, s=size, marker=marker, color=STATUS_COLORS[status], label=status,
                       facecolors="none" if marker == "o" else None, linewidths=1.2)
    thresholds = sorted({(m["ground_class"], m["threshold_m"]) for m in rows
                         if m["ground_class"] is not None and not _nan(m["threshold_m"])},
                        key=lambda ct: (ct[1], ct[0]))
    for i, (cls, thr) in enumerate(thresholds):
        # Neutral colours: the conductors own the palette.
        ax.axhline(thr, color="#333", linestyle=("--", "-.", ":")[i % 3], linewidth=1)
        ax.annotate(f"{cls} {thr:g} m", xy=(1.0, thr), xycoords=("axes fraction", "data"),
                    xytext=(3, 0), textcoords="offset points", va="center", fontsize=7)
    ax.set_xlabel("chainage along the span [m]")
    ax.set_ylabel("vertical clearance [m]")
    ax.set_title(f"span {span_id}: clearance profile")
    ax.set_ylim(bottom=0)
    ax.grid(True, linewidth=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left", ncol=4, markerscale=2)
    return _png(fig)


def plan_plot(rows: list[dict], tracks: list[dict], corridor=None, flight_path=None) -> str:
    """Plan view (world x, y relative to the first tower or point): the flight
    path when given ((K, 2) float64 world m), the corridor's spans, towers and
    design conductors when given, conductor points by status, violation tracks.
    With a corridor, a second panel zooms on the measured stretch. Each panel
    has a north arrow (grid north: world +y) and a scale bar.
    Returns a base64 PNG."""
    return _png(plan_figure(rows, tracks, corridor, flight_path))


def plan_figure(rows: list[dict], tracks: list[dict], corridor=None, flight_path=None):
    """The matplotlib Figure of ``plan_plot``."""
    from matplotlib.figure import Figure

    xy = np.array([(m["x"], m["y"]) for m in rows if not (_nan(m["x"]) or _nan(m["y"]))]).reshape(-1, 2)
    if corridor is not None and corridor.towers:
        origin = np.array(corridor.towers[0].xy_world, dtype=np.float64)
    elif len(xy):
        origin = xy.min(axis=0)
    else:
        origin = np.zeros(2)
    zoom = corridor is not None and len(xy) > 0
    fig = Figure(figsize=(12, 5.2) if zoom else (10, 5.5), dpi=100)
    axes = [fig.add_subplot(1, 2, i + 1) for i in range(2)] if zoom else [fig.add_subplot(1, 1, 1)]
    for k, ax in enumerate(axes):
        _draw_plan(ax, rows, tracks, corridor, flight_path, origin)
        if k == 1:
            lo, hi = xy.min(axis=0) - origin - 10.0, xy.max(axis=0) - origin + 10.0
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_aspect("equal", adjustable="box")  # both limits fixed: the box adapts
            ax.set_title("measured stretch", fontsize=9)
        else:
            ax.set_title("plan view: " + ("flight path, " if flight_path is not None else "")
                         + ("corridor, " if corridor is not None else "")
                         + "conductor points and findings", fontsize=9)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7, loc="best", markerscale=2)
    for ax in axes:
        _north_arrow_and_scale(ax)
    return fig


def _nice_length(span_m: float) -> float:
    """A round scale-bar length (1, 2 or 5 x 10^k m) near a fifth of ``span_m``."""
    target = max(span_m / 5.0, 1e-3)
    k = 10.0 ** math.floor(math.log10(target))
    return max((f * k for f in (1.0, 2.0, 5.0, 10.0) if f * k <= target), default=k)


def _north_arrow_and_scale(ax) -> None:
    """Grid north arrow (world +y is up in every plan panel) at the top right,
    a scale bar in data metres at the bottom left, both in axes coordinates."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    ax.apply_aspect()      # the final limits of an equal-aspect panel
    lo, hi = ax.get_xlim()
    length = _nice_length(abs(hi - lo))
    ax.annotate("N", xy=(0.955, 0.97), xytext=(0.955, 0.80), xycoords="axes fraction",
                textcoords="axes fraction", ha="center", va="center", fontsize=9, fontweight="bold",
                arrowprops={"arrowstyle": "-|>", "color": "k", "linewidth": 1.2}, gid="north-arrow")
    bar = AnchoredSizeBar(ax.transData, length, f"{length:g} m", "lower left", pad=0.4, borderpad=0.6,
                          sep=3, frameon=True, size_vertical=0, fontproperties={"size": 7})
    bar.set_gid("scale-bar")
    bar.patch.set_alpha(0.8)
    ax.add_artist(bar)


def _draw_plan(ax, rows, tracks, corridor, flight_path, origin) -> None:
    if corridor is not None:
        for s in corridor.spans:
            (ax0, ay0), (bx, by) = s.line.coords
            ax.plot([ax0 - origin[0], bx - origin[0]], [ay0 - origin[1], by - origin[1]],
                    color="#444", linewidth=0.8, linestyle=":")
        for c in corridor.conductors:
            p = c.points_world(np.linspace(0, c.span_length_m, 50))
            ax.plot(p[:, 0] - origin[0], p[:, 1] - origin[1], color="#bbb", linewidth=0.6)
        for t in corridor.towers:
            ax.plot(t.xy_world[0] - origin[0], t.xy_world[1] - origin[1], marker="^", color="k")
            ax.annotate(t.id, (t.xy_world[0] - origin[0], t.xy_world[1] - origin[1]),
                        xytext=(4, 4), textcoords="offset points", fontsize=8)
    if flight_path is not None and len(flight_path):
        fp = np.asarray(flight_path, dtype=np.float64)
        ax.plot(fp[:, 0] - origin[0], fp[:, 1] - origin[1], color="#1f77b4", linewidth=1.2,
                label="flight path")
    for status in (SAFE, UNVERIFIED, WARNING, VIOLATION):
        pts = np.array([(m["x"], m["y"]) for m in rows if m["status"] == status
                        and not (_nan(m["x"]) or _nan(m["y"]))]).reshape(-1, 2)
        if len(pts):
            ax.scatter(pts[:, 0] - origin[0], pts[:, 1] - origin[1],
                       s=3 if status in (SAFE, UNVERIFIED) else 10, color=STATUS_COLORS[status],
                       label=f"{status} ({len(pts)})", linewidths=0)
    for t in tracks:
        p = t["point_world"]
        if np.isfinite(p[:2]).all():
            ax.scatter([p[0] - origin[0]], [p[1] - origin[1]], s=120, marker="X", color="#8b0000",
                       edgecolors="white", linewidths=0.8, zorder=5)
            ax.annotate(t["id"], (p[0] - origin[0], p[1] - origin[1]), xytext=(6, -10),
                        textcoords="offset points", fontsize=8, color="#8b0000")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"x - {origin[0]:.0f} [m]")
    ax.set_ylabel(f"y - {origin[1]:.0f} [m]")
    ax.grid(True, linewidth=0.3)


def _span_frame(span, rows: list[dict]):
    """(origin (2,), unit along (2,)) of a span's plan strip: the corridor's
    span axis, else the principal axis of the measured points (None: none)."""
    if span is not None:
        return np.asarray(span.line.coords[0], dtype=np.float64), span.direction
    xy = np.array([(m["x"], m["y"]) for m in rows if not (_nan(m["x"]) or _nan(m["y"]))]).reshape(-1, 2)
    ch = np.array([m["chainage_m"] for m in rows if not (_nan(m["x"]) or _nan(m["y"]))])
    if len(xy) < 2:
        return None
    c = xy.mean(axis=0)
    u = np.linalg.svd(xy - c, full_matrices=False)[2][0]
    if np.corrcoef((xy - c) @ u, ch)[0, 1] < 0:      # along the chainage, not against it
        u = -u
    # origin: where the fitted axis reads chainage 0
    return c - u * float(np.mean(ch - (xy - c) @ u)), u


def _lateral(xy, origin, u) -> np.ndarray:
    """Signed plan offset (m) of world xy points from a span axis, left of travel positive."""
    d = np.asarray(xy, dtype=np.float64).reshape(-1, 2) - origin
    return u[0] * d[:, 1] - u[1] * d[:, 0]


def span_sheet_figure(span_id: str, rows: list[dict], tracks: list[dict], corridor=None):
    """Plan-and-profile sheet of one span (one printed page): a plan strip on
    top (lateral offset from the span axis vs chainage: design conductors,
    towers, measured conductor points by status, violation tracks) and the
    profile below (height vs chainage: conductor, surface below, the highest
    surface the rule allows, violations). Both share one chainage axis."""
    from matplotlib.figure import Figure

    span = None if corridor is None else next((s for s in corridor.spans if s.id == span_id), None)
    pts = [m for m in rows if not (_nan(m["chainage_m"]) or _nan(m["x"]) or _nan(m["y"]))]
    fig = Figure(figsize=(10, 11), dpi=100)
    plan, prof = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1, 1.7], "hspace": 0.08})
    frame = _span_frame(span, pts)
    if span is not None:
        lo, hi = 0.0, float(span.length_m)
    elif pts:
        lo, hi = min(m["chainage_m"] for m in pts), max(m["chainage_m"] for m in pts)
    else:
        lo, hi = 0.0, 1.0
    _sheet_plan(plan, span, corridor, pts, tracks, frame)
    _sheet_profile(prof, span, corridor, pts, tracks)
    hi = hi if hi > lo else lo + 1.0
    plan.set_xlim(lo - 0.015 * (hi - lo), hi + 0.015 * (hi - lo))   # the towers not cut at the edges
    title = f"span {span_id}"
    if span is not None:
        title += f": tower {span.from_id} to {span.to_id}, {span.length_m:.1f} m, azimuth {span.azimuth_deg:.1f}° (grid)"
    plan.set_title(title, fontsize=10)
    prof.set_xlabel("chainage along the span [m]")
    return fig


def _sheet_plan(ax, span, corridor, pts, tracks, frame) -> None:
    if frame is None:
        ax.text(0.5, 0.5, "no plan position measured", transform=ax.transAxes, ha="center", color="#666")
        return
    origin, u = frame
    if span is not None:
        ch = np.linspace(0.0, span.length_m, 60)
        labels: dict[float, list[str]] = defaultdict(list)   # conductors stacked in plan share a label
        for c in (c for c in corridor.conductors if c.span_id == span.id):
            off = _lateral(c.points_world(ch)[:, :2], origin, u)
            ax.plot(ch, off, color="#bbb", linewidth=0.8)
            labels[round(float(off[len(off) // 2]) * 2) / 2].append(c.id)
        for off, ids in labels.items():
            ax.annotate(", ".join(ids), (span.length_m / 2, off), xytext=(0, 2), textcoords="offset points",
                        ha="center", fontsize=6, color="#777")
        for tid, ch in ((span.from_id, 0.0), (span.to_id, span.length_m)):
            ax.plot([ch], [0.0], marker="^", color="k", markersize=8)
            ax.annotate(tid, (ch, 0.0), xytext=(4, 4), textcoords="offset points", fontsize=8)
    for status in (SAFE, UNVERIFIED, WARNING, VIOLATION):
        sel = [m for m in pts if m["status"] == status]
        if sel:
            ax.scatter([m["chainage_m"] for m in sel], _lateral([(m["x"], m["y"]) for m in sel], origin, u),
                       s=3 if status in (SAFE, UNVERIFIED) else 10, color=STATUS_COLORS[status],
                       label=status, linewidths=0)
    for t in tracks:
        p = t["point_world"]
        if np.isfinite(p[:2]).all() and not _nan(t["chainage_m"]):
            ax.scatter([t["chainage_m"]], _lateral(p[:2], origin, u), s=90, marker="X", color="#8b0000",
                       edgecolors="white", linewidths=0.8, zorder=5)
            ax.annotate(t["id"], (t["chainage_m"], _lateral(p[:2], origin, u)[0]), xytext=(6, -10),
                        textcoords="offset points", fontsize=7, color="#8b0000")
    ax.set_ylabel("offset from the span axis [m]\n(left of travel +)", fontsize=8)
    ax.grid(True, linewidth=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper right", ncol=4, markerscale=2)


def _sheet_profile(ax, span, corridor, pts, tracks) -> None:
    if span is not None:
        ch = np.linspace(0.0, span.length_m, 120)
        for i, c in enumerate(c for c in corridor.conductors if c.span_id == span.id):
            ax.plot(ch, c.height_at(ch), color="#bbb", linewidth=0.8, label="design conductors" if i == 0 else None)
        towers = [corridor.tower(span.from_id), corridor.tower(span.to_id)]
        ax.plot([0.0, span.length_m], [t.ground_alt_m for t in towers], linestyle="none", marker="s",
                color="#6b4f2a", markersize=5, label="ground at the towers")
    if pts:
        ch = np.array([m["chainage_m"] for m in pts])
        z = np.array([m["z"] for m in pts], dtype=np.float64)
        g = np.array([np.nan if _nan(m["ground_alt_m"]) else m["ground_alt_m"] for m in pts])
        thr = np.array([np.nan if _nan(m["threshold_m"]) else m["threshold_m"] for m in pts])
        ax.scatter(ch, z, s=3, color="#1f77b4", linewidths=0, label="conductor (measured)")
        ax.scatter(ch[np.isfinite(g)], g[np.isfinite(g)], s=3, color="#8c6d31", linewidths=0,
                   label="surface below")
        allowed = _allowed_surface(ch, z - thr)
        if allowed is not None:
            ax.plot(*allowed, color="#d62728", linestyle="--", linewidth=1,
                    label="highest surface allowed (conductor - required distance)")
        viol = np.array([m["status"] == VIOLATION for m in pts]) & np.isfinite(g)
        if viol.any():
            ax.scatter(ch[viol], g[viol], s=14, marker="x", color=STATUS_COLORS[VIOLATION], linewidths=0.9,
                       label="violation")
    for t in tracks:
        p = t["point_world"]
        if np.isfinite(p[2]) and not _nan(t["chainage_m"]) and not _nan(t["min_clearance_m"]):
            ax.plot([t["chainage_m"]] * 2, [p[2], p[2] - t["min_clearance_m"]], color="#8b0000", linewidth=1.5)
            ax.annotate(t["id"], (t["chainage_m"], p[2]), xytext=(4, 4), textcoords="offset points",
                        fontsize=7, color="#8b0000")
    ax.set_ylabel("height [m]")
    ax.grid(True, linewidth=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower left", ncol=2, markerscale=2)


def _allowed_surface(ch: np.ndarray, allowed: np.ndarray, bin_m: float = 1.0):
    """(chainage, height) of the highest surface the rule allows, per 1 m bin:
    the lowest conductor point minus its required distance (None: no threshold)."""
    ok = np.isfinite(allowed) & np.isfinite(ch)
    if not ok.any():
        return None
    b = np.floor(ch[ok] / bin_m).astype(np.int64)
    order = np.argsort(b, kind="stable")
    b, a = b[order], allowed[ok][order]
    first = np.flatnonzero(np.r_[True, np.diff(b) > 0])
    return (b[first] + 0.5) * bin_m, np.minimum.reduceat(a, first)


def span_sheet_plot(span_id: str, rows: list[dict], tracks: list[dict], corridor=None) -> str:
    """``span_sheet_figure`` as a base64 PNG."""
    return _png(span_sheet_figure(span_id, rows, tracks, corridor))


def geometry_thumbnail(track: dict, rows: list[dict], *, pad_m: float = 6.0) -> str:
    """Side view (chainage vs height) of one track's evidence: the conductor
    points of the frames that saw it, the surface observed below (coloured by
    class), the plumb line of the minimum and the column observed under it.
    A sketch from the stored geometry, used while the store holds no images.
    Returns a base64 PNG."""
    fig, ax = _figure(3.4, 2.3)
    seen = set(int(x) for x in track["frame_ts_seen"])
    lo, hi = track["chainage_lo_m"], track["chainage_hi_m"]
    if _nan(lo) or _nan(hi):
        lo = hi = track["chainage_m"]
    near = [m for m in rows if m["frame_ts"] in seen and m["span_id"] == track["span_id"]
            and not _nan(m["chainage_m"]) and (_nan(lo) or lo - pad_m <= m["chainage_m"] <= hi + pad_m)]
    if near:
        ch = np.array([m["chainage_m"] for m in near])
        z = np.array([m["z"] for m in near])
        g = np.array([m["ground_alt_m"] for m in near])
        ax.scatter(ch, z, s=4, color="#1f77b4", label="conductor", linewidths=0)
        classes = sorted({m["ground_class"] for m in near if m["ground_class"] is not None})
        for i, cls in enumerate(classes):
            sel = np.array([m["ground_class"] == cls for m in near]) & np.isfinite(g)
            ax.scatter(ch[sel], g[sel], s=4, color=f"C{(i + 2) % 10}", label=f"{cls} below",
                       linewidths=0)
        viol = np.array([m["status"] == VIOLATION for m in near])
        if viol.any():
            ax.scatter(ch[viol], g[viol], s=10, marker="x", color=STATUS_COLORS[VIOLATION],
                       linewidths=0.8, label="violation")
    pw = track["point_world"]
    c0 = track["chainage_m"]
    if not _nan(c0) and np.isfinite(pw[2]) and near:
        # The minimum's measurement: same conductor point (chainage and height).
        best = min(near, key=lambda m: (abs(m["chainage_m"] - c0) + abs(m["z"] - pw[2]),
                                        0.0 if _nan(m["clearance_m"]) else m["clearance_m"]))
        if not _nan(best["ground_alt_m"]):
            ax.plot([c0, c0], [pw[2], best["ground_alt_m"]], color=STATUS_COLORS[VIOLATION],
                    linewidth=1.5, label=f"clearance {pw[2] - best['ground_alt_m']:.2f} m")
        if not _nan(best["observed_depth_m"]):
            ax.plot([c0 + 0.4, c0 + 0.4], [pw[2], pw[2] - best["observed_depth_m"]], color="#555",
                    linewidth=3, alpha=0.35, label="column observed")
    ax.set_title(f"{track['id']}", fontsize=8)
    ax.set_xlabel("chainage [m]", fontsize=7)
    ax.set_ylabel("height [m]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(True, linewidth=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=5, loc="best")
    return _png(fig, dpi=90)


# --------------------------------------------------------------------------
# HTML: Jinja2 templates (audit/templates/); the Python side builds view data
# (plain strings of formatted numbers, base64 PNGs), the templates all markup.
# --------------------------------------------------------------------------

PAPERS = {"a4": "A4", "letter": "letter"}         # CSS @page sizes for --paper
SECTIONS = ("summary", "flight", "violations", "evidence", "fall_in", "wind_swing", "plan", "spans", "sheets", "reviews", "history",
            "manifest", "signoff")
WORST_N = 5                                     # violations listed in the executive summary


def _is_number(text) -> bool:
    """A cell that reads as a number (right-aligned in tables)."""
    try:
        float(text)
        return True
    except (TypeError, ValueError):
        return False


@functools.lru_cache(maxsize=1)
def _templates():
    """The report's Jinja2 environment (autoescaped), built once."""
    try:
        import jinja2
    except ImportError:
        raise ClearanceError("the report needs jinja2: pip install 'clearance-engine[audit]'") from None
    env = jinja2.Environment(loader=jinja2.PackageLoader("clearance_engine.audit", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True)
    env.tests["numeric"] = _is_number
    return env


def _e(v) -> str:
    """A value as the report shows it ("-" for None); the template escapes it."""
    return "-" if v is None else str(v)


def _m(v, digits: int = 2) -> str:
    return "-" if _nan(v) else f"{v:.{digits}f}"


def _ts(ts_ns) -> str:
    if ts_ns is None:
        return "-"
    sec, ns = divmod(int(ts_ns), 1_000_000_000)
    t = _dt.datetime.fromtimestamp(sec, _dt.timezone.utc)
    return t.strftime("%Y-%m-%d %H:%M:%S") + f".{ns // 1_000_000:03d} UTC"


def _parse_rules_id(rules_id: str) -> tuple:
    """(standard, profile, voltage kV text, hash prefix) of a RuleSet.id such as
    ``gb50545/rs2022-220kv@220kV#sha256:245d4ddaa2b2``; None where absent."""
    head, _, tail = rules_id.partition("@")
    std, _, prof = head.partition("/")
    kv = tail.split("kV")[0] if "kV" in tail else None
    sha = tail.split("#sha256:")[-1] if "#sha256:" in tail else None
    return std or None, prof or None, kv, sha


@dataclass
class _Report:
    """What the report's sections share (build_report gathers it once)."""

    store: FindingsStore
    jset: int | None
    corridor: object
    runs: list
    manifests: list
    rows: list
    tracks: list
    summary: dict
    cover: list
    frames_all: list
    no_meas: str
    by_span: dict
    bin_m: float
    m0: object
    analysis: dict            # store.analysis_summary(jset)


def _gather(store: FindingsStore, jset: int | None, corridor, bin_m: float) -> _Report:
    from .register import coverage_rows     # register reads this module's coverage()

    runs = store.runs()
    manifests = [store.manifest(r["id"]) for r in runs]
    rows = [] if jset is None else store.measurements(judgement_set=jset)
    frames_all = [f for r in runs for f in store.frames(r["id"])]
    by_span: dict[str, list[dict]] = defaultdict(list)
    for m in rows:
        by_span[NO_SPAN if m["span_id"] is None else m["span_id"]].append(m)
    return _Report(
        store, jset, corridor, runs, manifests, rows,
        [] if jset is None else store.tracks(judgement_set=jset),
        span_summary(store, jset, measurements=rows),
        coverage_rows(store, corridor, jset, bin_m=bin_m, measurements=rows), frames_all,
        # A span without a measurement was not flown only when no frame set was
        # recorded at all; otherwise it may have been flown and judged nothing.
        "(not flown)" if not frames_all else "(no measurement)",
        by_span, bin_m, manifests[0] if manifests else None, store.analysis_summary(jset))


def build_report(store: FindingsStore, *, judgement_set: int | None = None, corridor="auto",
                 bin_m: float = 1.0, title: str | None = None, paper: str = "a4",
                 inspector: str | None = None, reviewer: str | None = None) -> str:
    """The report's HTML text (self-contained).

    corridor: a corridor.Corridor, None (draw without one) or "auto" (the
    one kept with the findings, see load_corridor_of). bin_m: coverage bin
    along the span, metres. paper: "a4" or "letter", the printed page size.
    inspector, reviewer: names printed in the sign-off block (None: a blank line).
    """
    if paper not in PAPERS:
        raise ClearanceError(f"paper '{paper}': one of {', '.join(PAPERS)}")
    jset = _resolve(store, judgement_set)
    if corridor == "auto":
        corridor = load_corridor_of(store)
    r = _gather(store, jset, corridor, bin_m)
    from ..fleet.history import report_section

    view = {"title": title or f"Clearance inspection report: {store.path.name}",
            "paper": PAPERS[paper], "store_path": str(store.path), "jset": _e(jset),
            "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "flight": _flight_view(r), "violations": _violations_view(r), "fall_in": _fall_in_view(r),
            "wind_swing": _wind_swing_view(r),
            "plan": _plan_view(r), "spans": _spans_view(r), "reviews": _reviews_view(r.store),
            "history": report_section(store), "manifest": _manifest_view(r), "summary": _summary_view(r),
            "sheets": _sheets_view(r), "signoff": {"inspector": inspector or "", "reviewer": reviewer or ""}}
    view["evidence"] = [t for t in view["violations"] if t["photo"] is not None]
    view["sections"] = [s for s in SECTIONS if view[s] is not None]
    return _templates().get_template("report.html.j2").render(view)


def _flight_view(r: _Report) -> dict:
    """Flight and rules: the flight table, warnings, rule tables, counts, design condition."""
    store, m0 = r.store, r.m0
    ts = [f["frame_ts"] for f in r.frames_all]
    live_rules = {m.rules_id: m for m in r.manifests}
    rule_sets = []
    for s in store.judgement_sets():
        std, prof, kv, sha = _parse_rules_id(s["rules_id"])
        man = live_rules.get(s["rules_id"])
        if man is not None:
            std, prof = man.rules_standard, man.rules_profile
            kv, sha = f"{man.voltage_kv:g}", man.rules_sha256
        rule_sets.append({"id": str(s["id"]), "current": s["id"] == r.jset, "source": _e(s["source"]),
                          "standard": _e(std), "profile": _e(prof), "voltage_kv": _e(kv),
                          "rules_id": _e(s["rules_id"]), "sha256": _e(sha), "created": _e(s["created_at"]),
                          "note": _e(s["note"])})
    analysis = r.analysis
    design = []
    for ra in analysis["design"]:
        d = ra["design"] or {}
        design.append({"run": str(ra["run_id"]), "available": bool(d.get("available")),
                       "survey_temp_c": f"{d['survey_temp_c']:.1f}" if d.get("available") else "",
                       "how": _e(d.get("how")), "reason": _e(d.get("reason")),
                       "grading": _e(ra.get("grading_source"))})
    return {
        "line": _e(m0.corridor_line_id) if m0 else "-",
        "corridor": None if m0 is None else {
            "path": _e(m0.corridor_path), "sha256_16": _e(m0.corridor_sha256[:16]),
            "kept": bool(store.corridor_copy(m0.corridor_sha256))},
        "local_crs": _e(m0.local_crs) if m0 else "-", "runs": str(len(r.runs)),
        "frames": str(len(r.frames_all)), "degraded_frames": str(store.summary()["degraded_frames"]),
        "first_frame": _ts(min(ts)) if ts else None, "last_frame": _ts(max(ts)) if ts else None,
        "measurements": str(len(r.rows)), "software": _e(m0.software_version) if m0 else "-",
        "warnings": health_warnings(store), "rule_sets": rule_sets,
        "counts": _count_columns(store, r.jset),
        "design": design or [{"run": "-", "available": None, "grading": "-"}],
        "grades": _grade_columns(analysis)}


def _count_columns(store: FindingsStore, jset) -> dict:
    """Measurements per status, then tracks per state: headers and one row of counts."""
    counts, track_counts = store.status_counts(jset)
    return {"headers": list(STATUSES) + list(track_counts),
            "row": [str(counts[s]) for s in STATUSES] + [str(v) for v in track_counts.values()]}


def _grade_columns(analysis: dict) -> dict:
    """Tracks per grade, most severe first (grades outside the order after)."""
    order, grades = grade_order_of(analysis), analysis["grades"]
    names = [g for g in order if g in grades] + [g for g in grades if g not in order]
    return {"names": names, "counts": [str(grades[g]) for g in names]}


def _ordered_tracks(r: _Report) -> list[dict]:
    """Violation tracks, worst grade first, then by deficit (``severity``)."""
    rank = {g: k for k, g in enumerate(grade_order_of(r.analysis))}
    return sorted(r.tracks, key=lambda t: (rank.get(t.get("grade"), len(rank)), *severity(t)))


def _violations_view(r: _Report) -> list[dict]:
    """Violation tracks in ``_ordered_tracks`` order, each with its evidence sketch."""
    out = []
    for i, t in enumerate(_ordered_tracks(r), 1):
        deficit = None if _nan(t["min_clearance_m"]) else t["threshold_m"] - t["min_clearance_m"]
        out.append({
            "rank": str(i), "id": _e(t["id"]), "status": _e(t["status"]), "grade": _e(t.get("grade") or "-"),
            "condition": _e(t.get("condition", "survey")), "ground_class": _e(t["ground_class"]),
            "span_id": _e(t["span_id"]), "chainage_m": _m(t["chainage_m"], 1),
            "min_clearance_m": "unknown (top unseen)" if _nan(t["min_clearance_m"]) else _m(t["min_clearance_m"]),
            "threshold_m": _m(t["threshold_m"]), "deficit_m": _m(deficit), "frames": str(t["frames"]),
            "first_seen": _ts(t["first_ts"]), "last_seen": _ts(t["last_ts"]),
            "review": _e(t["review"]) + (f": {t['review_note']}" if t["review_note"] else ""),
            "row_class": f"violation-row {t['review'] or ''}".strip(),
            "thumbnail_png": geometry_thumbnail(t, r.by_span[NO_SPAN if t["span_id"] is None else t["span_id"]]),
            "photo": _photo_view(r.store, t["id"])})
    return out


def _photo_view(store: FindingsStore, track_id) -> dict | None:
    """The track's photo (audit/photos.track_photo) as base64 JPEG with its caption."""
    photo = track_photo(store, track_id)
    if photo is None:
        return None
    return {"jpeg_b64": base64.b64encode(photo["jpeg"]).decode("ascii"),
            "caption": f"{photo['camera']}, {_ts(photo['frame_ts'])}, {photo['kept']}"}


def _fall_in_view(r: _Report) -> dict:
    """Fall-in findings (largest excess first) and the growth forecast (soonest first)."""
    store, jset = r.store, r.jset
    falls = [] if jset is None else store.fall_in(judgement_set=jset)
    fcs = [] if jset is None else store.tracks(judgement_set=jset, condition="forecast")
    return {
        "falls": [{"id": _e(f["id"]), "span_id": _e(f["span_id"]), "chainage_m": _m(f["chainage_m"], 1),
                   "conductor_id": _e(f["conductor_id"]), "tree_height_m": _m(f["tree_height_m"], 1),
                   "horizontal_distance_m": _m(f["horizontal_distance_m"], 1), "margin_m": _m(f["margin_m"], 1),
                   "excess_m": _m(f["excess_m"], 1), "frames": str(f["frames"])}
                  for f in sorted(falls, key=lambda f: -f["excess_m"])],
        "forecast": [{"id": _e(t["id"]), "span_id": _e(t["span_id"]), "chainage_m": _m(t["chainage_m"], 1),
                      "min_clearance_m": _m(t["min_clearance_m"]), "threshold_m": _m(t["threshold_m"]),
                      "years_to_violation": _m(t["years_to_violation"], 1),
                      "growth_m_per_year": _m(t["growth_m_per_year"]), "grade": _e(t["grade"] or "-")}
                     for t in sorted(fcs, key=lambda t: t["years_to_violation"])]}


def _wind_swing_view(r: _Report) -> dict:
    """Wind-swing findings (largest deficit first), each run's wind model or
    why it judged none, and how much of the swing band was seen."""
    store, jset = r.store, r.jset
    finds = [] if jset is None else store.wind_swing(judgement_set=jset)
    runs = []
    for ra in store.run_analysis():
        ws = (ra["design"] or {}).get("wind_swing")
        if ws is None:
            continue
        judged = ws.get("available") and not ws.get("reason")
        runs.append({"run_id": str(ra["run_id"]),
                     "text": (f"design wind {ws['design_wind_ms']:g} m/s ({ws.get('wind_source')})" if judged
                              else f"not judged: {ws.get('reason')}")})
    seen = store.wind_swing_observed()
    return {
        "runs": runs, "observed_m": f"{seen['observed_m']:.0f}", "swung_m": f"{seen['swung_m']:.0f}",
        "findings": [{"id": _e(f["id"]), "status": _e(f["status"]), "grade": _e(f["grade"] or "-"),
                      "span_id": _e(f["span_id"]), "chainage_m": _m(f["chainage_m"], 1),
                      "conductor_id": _e(f["conductor_id"]), "ground_class": _e(f["ground_class"]),
                      "clearance_3d_m": _m(f["clearance_3d_m"]),
                      "horizontal_clearance_m": _m(f["horizontal_clearance_m"]), "required_m": _m(f["required_m"]),
                      "deficit_m": _m(f["deficit_m"]), "blowout_deg": _m(f["blowout_deg"], 1),
                      "design_wind_ms": _m(f["design_wind_ms"], 1), "frames": str(f["frames"])}
                     for f in sorted(finds, key=lambda f: -(f["deficit_m"] if not _nan(f["deficit_m"]) else -1e9))]}


def _plan_view(r: _Report) -> dict:
    flight_path = r.m0.extra.get("flight_path_world") if r.m0 is not None else None
    return {"flight_path": flight_path is not None, "corridor": r.corridor is not None,
            "png": plan_plot(r.rows, r.tracks, r.corridor, flight_path)}


def _spans_view(r: _Report) -> dict:
    """Per span: counts, minimum clearances, profile, coverage of every
    conductor (measured or not inspected) and the re-fly list."""
    from .register import refly_rows

    cover_by_span: dict[str, list[dict]] = defaultdict(list)
    for c in r.cover:
        cover_by_span[c["span_id"]].append(c)
    span_ids = [e["span_id"] for e in r.summary["spans"]]
    span_ids += [sid for sid in cover_by_span if sid not in span_ids]
    sums = {e["span_id"]: e for e in r.summary["spans"]}
    spans = []
    for sid in span_ids:
        e = sums.get(sid)
        cov = cover_by_span.get(sid, [])
        spans.append({
            "span_id": sid,
            "summary": None if e is None else [str(e["measurements"])] + [str(e["counts"][s]) for s in STATUSES]
            + [", ".join(e["tracks"]) or "-"],
            "min_clearance": [] if e is None else [
                {"ground_class": k, "clearance_m": _m(v["clearance_m"]), "threshold_m": _m(v["threshold_m"]),
                 "chainage_m": _m(v["chainage_m"], 1), "status": _e(v["status"])}
                for k, v in e["min_clearance"].items()],
            "profile_png": profile_plot(sid, r.by_span[sid]) if r.by_span.get(sid) and sid != NO_SPAN else None,
            "coverage": [{"conductor_id": _e(c["conductor_id"] or r.no_meas), "phase": _e(c["phase"]),
                          "extent_m": f"{c['extent_from_m']:.1f} - {c['extent_to_m']:.1f}",
                          "judged_m": _m(c["judged_m"], 1), "unverified_m": _m(c["unverified_m"], 1),
                          "unobserved_m": _m(c["unobserved_m"], 1),
                          "bar_px": f"{c['judged_fraction'] * 120:.0f}", "judged_pct": f"{c['judged_fraction']:.0%}",
                          "state": "measured" if c["measured"] else "not inspected"}
                         for c in cov],
            "refly": [{"conductor_id": _e(c["conductor_id"] or r.no_meas), "from_m": _m(x["from_m"], 1),
                       "to_m": _m(x["to_m"], 1), "length_m": _m(x["length_m"], 1),
                       "unverified_m": _m(x["unverified_m"], 1), "unobserved_m": _m(x["unobserved_m"], 1),
                       "reason": x["reason"]}
                      for c in cov for x in refly_rows([c])]})
    return {"spans": spans, "statuses": list(STATUSES), "bin_m": f"{r.bin_m:g}", "no_meas": r.no_meas}


def _reviews_view(store: FindingsStore) -> list[dict]:
    """Review states, current and superseded."""
    hist = store.review_history()
    latest = {(h["target_kind"], h["target_id"]): h["id"] for h in hist}
    return [{"reviewed_at": _e(h["reviewed_at"]), "target_kind": _e(h["target_kind"]),
             "target_id": _e(h["target_id"]), "review": _e(h["review"]), "note": _e(h["note"]),
             "state": "current" if latest[(h["target_kind"], h["target_id"])] == h["id"] else "superseded"}
            for h in hist]


def _manifest_rows(value, prefix: str = "") -> list[dict]:
    """(key, value) rows of a manifest: nested mappings as dotted keys, short
    lists joined, long numeric lists (a flight path) summarised."""
    if isinstance(value, dict):
        return [row for k in sorted(value)
                for row in _manifest_rows(value[k], f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(value, (list, tuple)):
        if len(value) > 12:
            return [{"key": prefix, "kind": "list", "n": str(len(value)), "first": json.dumps(value[0]),
                     "last": json.dumps(value[-1])}]
        return [{"key": prefix, "kind": "text", "value": ", ".join(
            json.dumps(v) if isinstance(v, (list, dict)) else str(v) for v in value) or "-"}]
    if isinstance(value, str) and len(value) >= 40:
        return [{"key": prefix, "kind": "code", "value": value}]
    return [{"key": prefix, "kind": "text", "value": _e("-" if value is None or value == "" else value)}]


def _manifest_view(r: _Report) -> list[dict]:
    """The run manifests, one table per run (key, value)."""
    return [{"id": str(run["id"]), "run_key": _e(run["run_key"]), "rows": _manifest_rows(man.to_dict())}
            for run, man in zip(r.runs, r.manifests)]


def _summary_view(r: _Report) -> dict:
    """The executive summary (one printed page): the line, the flight dates,
    spans inspected, counts by grade and status, the worst violations with
    their nearest tower, judged coverage of the corridor's conductors, re-flies."""
    from .register import refly_rows, register_rows

    store, corridor = r.store, r.corridor
    dates = sorted({_dt.datetime.fromtimestamp(f["frame_ts"] // 1_000_000_000, _dt.timezone.utc).date().isoformat()
                    for f in r.frames_all})
    measured = {m["span_id"] for m in r.rows if m["span_id"] is not None}
    judged = {m["span_id"] for m in r.rows if m["span_id"] is not None and m["status"] != UNVERIFIED}
    all_spans = [s.id for s in corridor.spans] if corridor is not None else sorted(measured)
    modelled = set() if corridor is None else {(c.span_id, c.id) for c in corridor.conductors}
    cov = [c for c in r.cover if corridor is None or (c["span_id"], c["conductor_id"]) in modelled]
    total_m = sum(c["extent_to_m"] - c["extent_from_m"] for c in cov)
    judged_m = sum(c["judged_m"] for c in cov)
    register = {row["track_id"]: row for row in register_rows(store, corridor, r.jset)}
    worst = []
    for t in _ordered_tracks(r)[:WORST_N]:
        g = register.get(t["id"], {})
        worst.append({"id": _e(t["id"]), "span_id": _e(t["span_id"]), "nearest_tower": _e(g.get("nearest_tower")),
                      "tower_distance_m": _m(g.get("tower_distance_m"), 1),
                      "clearance_m": "unknown (top unseen)" if g.get("clearance_m") is None
                      else _m(g["clearance_m"]), "required_m": _m(g.get("required_m")),
                      "deficit_m": _m(g.get("deficit_m")), "grade": _e(t.get("grade") or "-")})
    return {
        "line": _e(r.m0.corridor_line_id if r.m0 else (corridor.line_id if corridor is not None else None)),
        "dates": ", ".join(dates) or "-", "corridor": corridor is not None,
        "line_km": f"{corridor.total_length_m / 1000:.2f}" if corridor is not None else "-",
        "spans_total": str(len(all_spans)), "spans_measured": str(len(measured & set(all_spans))),
        "spans_judged": str(len(judged & set(all_spans))),
        "spans_not_inspected": ", ".join(s for s in all_spans if s not in judged) or "none",
        "counts": _count_columns(store, r.jset), "grades": _grade_columns(r.analysis),
        "tracks": str(len(r.tracks)), "worst": worst, "worst_n": str(WORST_N),
        "conductors": str(len(cov)), "conductors_not_inspected": str(sum(not c["measured"] for c in cov)),
        "judged_m": f"{judged_m:.1f}", "total_m": f"{total_m:.1f}",
        "judged_pct": f"{judged_m / total_m:.1%}" if total_m > 0 else "0.0%",
        "refly": str(len(refly_rows(r.cover))), **_line_km(r.rows, r.bin_m)}


def _line_km(rows: list[dict], bin_m: float) -> dict:
    """Length of line flown (a chainage bin of a span with any measurement)
    and judged (a bin with a status other than unverified on any conductor), km."""
    flown, judged = set(), set()
    for m in rows:
        if m["span_id"] is None or _nan(m["chainage_m"]):
            continue
        key = (m["span_id"], int(math.floor(m["chainage_m"] / bin_m)))
        flown.add(key)
        if m["status"] != UNVERIFIED:
            judged.add(key)
    return {"line_flown_km": f"{len(flown) * bin_m / 1000:.3f}", "line_judged_km": f"{len(judged) * bin_m / 1000:.3f}",
            "bin_m": f"{bin_m:g}"}


def _sheets_view(r: _Report) -> list[dict]:
    """One plan-and-profile sheet per span that was measured (corridor order first)."""
    order = [] if r.corridor is None else [s.id for s in r.corridor.spans]
    sids = [s for s in order if r.by_span.get(s)] + sorted(s for s in r.by_span if s not in order and s != NO_SPAN)
    sums = {e["span_id"]: e for e in r.summary["spans"]}
    out = []
    for sid in sids:
        span = None if r.corridor is None else next((s for s in r.corridor.spans if s.id == sid), None)
        tracks = [t for t in r.tracks if t["span_id"] == sid]
        clear = [m["clearance_m"] for m in r.by_span[sid] if not _nan(m["clearance_m"])]
        out.append({"span_id": sid, "from_tower": _e(span.from_id if span else None),
                    "to_tower": _e(span.to_id if span else None),
                    "length_m": _m(span.length_m, 1) if span else "-",
                    "measurements": str(sums[sid]["measurements"]), "tracks": ", ".join(t["id"] for t in tracks) or "-",
                    "min_clearance_m": _m(min(clear)) if clear else "-",
                    "png": span_sheet_plot(sid, r.by_span[sid], tracks, r.corridor)})
    return out


def write_report(store: FindingsStore, out_path, **kwargs) -> Path:
    """Write ``build_report`` to ``out_path`` (UTF-8) and return the path.

    Refused (OutputError) when ``out_path`` is the store or its folder is
    missing; written whole or not at all (temporary file, then os.replace).
    """
    out = check_output_path(out_path, store.path)
    text = build_report(store, **kwargs)
    return write_atomic(out, text)


# --------------------------------------------------------------------------
# headless Chromium (PDF; the tests' browser)
# --------------------------------------------------------------------------

def find_chromium() -> str | None:
    """Path of a Chromium / Chrome executable on PATH (CLEARANCE_CHROMIUM overrides)."""
    env = os.environ.get("CLEARANCE_CHROMIUM")
    if env:
        return env if shutil.which(env) else None
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def run_chromium(args, *, chromium: str | None = None,
                 timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """Run headless Chromium with the project's flags, a throw-away profile and
    ``args`` (e.g. ``--screenshot=PNG``, ``--print-to-pdf=PDF``, ``--dump-dom``, URL)."""
    exe = chromium or find_chromium()
    if exe is None:
        raise ClearanceError("Chromium not found (install the Debian package 'chromium', or set "
                             "CLEARANCE_CHROMIUM to a Chrome/Chromium executable)")
    with tempfile.TemporaryDirectory(prefix="clearance-chromium-") as profile:
        cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *map(str, args)]
        try:
            return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                                  stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise ClearanceError(f"Chromium did not finish within {timeout_s:g} s") from None


def print_pdf(html_path, pdf_path, *, chromium: str | None = None, timeout_s: float = 120.0) -> Path:
    """Print an HTML file to PDF with headless Chromium; ClearanceError when
    Chromium is missing or fails."""
    src, out = Path(html_path).resolve(), Path(pdf_path).resolve()
    if not out.parent.is_dir():
        raise OutputError(f"{out}: output folder {out.parent} does not exist")
    # Printed next to the target and moved into place: never a part of a PDF.
    tmp = temp_path_for(out)
    try:
        res = run_chromium(["--no-pdf-header-footer", f"--print-to-pdf={tmp}", src.as_uri()],
                           chromium=chromium, timeout_s=timeout_s)
        if res.returncode != 0 or not tmp.is_file() or tmp.stat().st_size == 0:
            raise ClearanceError(f"Chromium could not print {src} to PDF (exit {res.returncode}): "
                                 f"{res.stderr.strip()[-500:]}")
        try:
            os.replace(tmp, out)
        except OSError as exc:
            raise output_failed(out, exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return out


# --------------------------------------------------------------------------
# one finding in detail (``clearance audit show``)
# --------------------------------------------------------------------------

def describe(store: FindingsStore, target_id, *, kind: str | None = None,
             judgement_set: int | None = None, associate_m: float = 1.0) -> dict:
    """One measurement or violation track in detail.

    A measurement: {"kind": "measurement", "measurement": row (as
    FindingsStore.measurements, in the set), "frame": its frame,
    "judgements": its judgement in every set, "reviews": review history}.
    A track: {"kind": "violation", "track": the track in the set (None if the
    set lacks it), "frames": evidence frames [{frame_ts, time, measurements,
    violations, min_clearance_m}], "measurements": the violating measurements
    of those frames on the same span and class within the track's chainage
    extent widened by ``associate_m``, "reviews", "sets": set ids holding it}.
    """
    jset = _resolve(store, judgement_set)
    kind = store.target_kind(target_id, kind)
    if kind == "measurement":
        mid = int(target_id)
        rows = store.measurements(judgement_set=jset, measurement_id=mid)
        if not rows:  # measured, but not judged in this set
            rows = store.measurements(judgement_set=store.judgement_history(mid)[-1]["judgement_set"],
                                      measurement_id=mid)
        m = rows[0]
        frame = next((f for f in store.frames(m["run_id"]) if f["frame_ts"] == m["frame_ts"]), None)
        return {"kind": kind, "measurement": m, "frame": frame,
                "judgements": store.judgement_history(mid),
                "reviews": store.review_history("measurement", mid)}
    tid = store.track_key_of(target_id)
    sets = [s["id"] for s in store.judgement_sets()
            if any(t["id"] == tid for t in store.tracks(judgement_set=s["id"]))]
    track = next((t for t in store.tracks(judgement_set=jset) if t["id"] == tid), None)
    if track is None:  # not in this set: describe it from the newest set holding it
        track = next(t for t in store.tracks(judgement_set=sets[-1]) if t["id"] == tid)
        jset_t = sets[-1]
    else:
        jset_t = jset
    seen = [int(x) for x in track["frame_ts_seen"]]
    lo, hi = track["chainage_lo_m"], track["chainage_hi_m"]
    rows = store.measurements(judgement_set=jset_t, frame_ts=seen, span=track["span_id"],
                              ground_class=track["ground_class"]) if track["span_id"] is not None else [
        m for m in store.measurements(judgement_set=jset_t, frame_ts=seen,
                                      ground_class=track["ground_class"]) if m["span_id"] is None]
    evidence = []
    for m in rows:
        if m["status"] != VIOLATION or m["run_id"] != track["run_id"]:
            continue
        ch = m["chainage_m"]
        if _nan(lo) or _nan(hi):
            p = track["point_world"]
            if math.hypot(m["x"] - p[0], m["y"] - p[1]) > 10.0 + associate_m:
                continue
        elif _nan(ch) or not (lo - associate_m <= ch <= hi + associate_m):
            continue
        evidence.append(m)
    frames = []
    for ts in sorted(seen):
        ms = [m for m in evidence if m["frame_ts"] == ts]
        cl = [m["clearance_m"] for m in ms if not _nan(m["clearance_m"])]
        frames.append({"frame_ts": ts, "time": _ts(ts), "violations": len(ms),
                       "min_clearance_m": min(cl) if cl else math.nan})
    return {"kind": kind, "judgement_set": jset_t, "track": track, "frames": frames,
            "measurements": evidence, "reviews": store.review_history("violation", tid), "sets": sets}


def jsonable(value):
    """NaN and inf -> None, numpy -> Python, recursively (for --json output):
    arrays.json_value, the one JSON helper."""
    return json_value(value)


__all__ = ["span_summary", "coverage", "health_warnings", "severity", "describe", "jsonable", "build_report",
           "write_report", "profile_plot", "plan_plot", "plan_figure", "span_sheet_plot", "span_sheet_figure",
           "geometry_thumbnail", "find_chromium", "run_chromium", "print_pdf", "load_corridor_of"]
