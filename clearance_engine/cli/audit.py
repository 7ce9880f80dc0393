"""`clearance audit ...`: read, review, re-judge, export and report a findings
store (a thin layer over store / export / rejudge / report).

Exit statuses (docs/AUDIT.md): 0 success; 1 only with ``--fail-on`` when
findings at that level exist, or when the store cannot vouch for "nothing
found" (no run, a run that judged nothing, a corridor mismatch); 2 user errors (missing or invalid store, bad
option, unknown id, missing optional tool), printed as "error: ..." without
a traceback.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from ..audit.export import (
    check_output_path,
    dumps_csv,
    dumps_geojson,
    export_csv,
    export_geojson,
    export_gpkg,
    export_kml,
    export_split,
    grade_order,
    list_findings,
    write_atomic,
    write_csv_file,
    write_geojson_file,
)
from ..audit.store import FindingsStore
from ..errors import ClearanceError, StoreError
from ..records import AREAS, STATUSES, VIOLATION, WARNING

_DB = click.Path(dir_okay=False)  # existence is checked by the store (exit 2, no file created)
EXIT_FINDINGS = 1
FAIL_LEVELS = {VIOLATION: (VIOLATION,), WARNING: (VIOLATION, WARNING)}

_fail_on = click.option(
    "--fail-on", "fail_on", metavar="LEVEL|GRADE",
    help="Exit 1 when a measurement at this level or worse (violation, or warning which includes "
         "violation), or a violation track, is in the judgement set (restricted by the filters); "
         "or a GRADE (critical, serious, general, forecast, or the rule file's own): exit 1 when a "
         "track of that grade or worse is.")
_judgement = click.option("--judgement", "judgement_set", type=int,
                          help="Judgement set id (default: the latest).")


@click.group(name="audit")
def command():
    """Read findings stores: list, show, summary, review, rejudge, export, report.

    Exit status: 0 ok; 1 with --fail-on when such findings exist; 2 user error.
    """


def _open_reader(db) -> FindingsStore:
    # Readers never write to what they only read (no migration, no WAL switch).
    if str(db).startswith(("postgresql://", "postgres://")):
        from ..fleet.postgis import snapshot
        db = snapshot(str(db))     # a PostGIS line archive: read from a local copy
    return FindingsStore(db, readonly=True)


def _open_writer(db):
    """The store file a writing command (review, rejudge) opens: the store
    itself, or for a PostGIS line archive a locked local copy whose added
    rows go into the archive in one transaction when the command succeeds."""
    import contextlib

    if str(db).startswith(("postgresql://", "postgres://")):
        from ..fleet.postgis import edit

        @contextlib.contextmanager
        def copy():
            with edit(str(db)) as edited:
                yield edited.path
        return copy()
    return contextlib.nullcontext(db)


def _same_rejudges(store, result, base) -> list[int]:
    """Earlier re-judge sets of the same base under the same rules (a re-run
    adds a set, as on any store: said, not silent)."""
    marker = f"re-judge of set {base} "
    return [s["id"] for s in store.judgement_sets()
            if s["id"] != result.judgement_set and s["source"] == "rejudge" and s["rules_id"] == result.rules_id
            and (s["note"] or "").startswith(marker)]


def _health(store) -> list[str]:
    """The store's reasons that "nothing found" may not mean "nothing there"."""
    from ..audit.report import health_warnings

    if not store.runs():
        return ["no run recorded: nothing was judged"]
    return health_warnings(store)


def _warn(warnings: list[str]) -> None:
    for w in warnings:
        click.echo(f"warning: {w}", err=True)


def _exit_if(ctx, fail_on, measurements: int, tracks: int, health: list[str] = ()) -> None:
    if fail_on and (measurements or tracks):
        ctx.exit(EXIT_FINDINGS)
    if fail_on and health:
        # The gate cannot pass on a store that could not have found anything.
        click.echo(f"fail: --fail-on {fail_on}: {health[0]}", err=True)
        ctx.exit(EXIT_FINDINGS)



def _count_failing(store, fail_on, judgement_set, span=None, ground_class=None) -> tuple[int, int]:
    if not fail_on:
        return 0, 0
    if fail_on not in FAIL_LEVELS:
        order = grade_order(store)
        if fail_on not in order:
            raise click.BadParameter(f"'{fail_on}' is neither a level ({', '.join(FAIL_LEVELS)}) nor a grade "
                                     f"({', '.join(order)})", param_hint="--fail-on")
        worst = set(order[:order.index(fail_on) + 1])
        tracks = [t for t in store.tracks(judgement_set=judgement_set, condition=None)
                  if t["grade"] in worst and (span is None or t["span_id"] in span)
                  and (ground_class is None or t["ground_class"] in ground_class)]
        return 0, len(tracks)
    n = len(store.measurements(judgement_set=judgement_set, status=FAIL_LEVELS[fail_on],
                               span=span, ground_class=ground_class))
    tracks = [t for t in store.tracks(judgement_set=judgement_set)
              if (span is None or t["span_id"] in span)
              and (ground_class is None or t["ground_class"] in ground_class)]
    return n, len(tracks)


# --------------------------------------------------------------------------
# export
# --------------------------------------------------------------------------

@command.command("export")
@click.argument("db", type=_DB)
@click.option("--format", "fmt", type=click.Choice(["geojson", "csv", "kml", "gpkg", "xlsx", "las"]),
              required=True,
              help="geojson: one RFC 7946 FeatureCollection; csv: one row per feature; kml: Google "
                   "Earth (clamped to ground); gpkg: GeoPackage for QGIS; xlsx: the violation "
                   "register, spans, coverage and re-fly sheets; las: LAS 1.4 point cloud of the "
                   "judged conductor points and the surface below (gpkg, xlsx, las need --out).")
@click.option("--out", "out_path", type=click.Path(writable=True),
              help="Write to FILE instead of standard output (a FOLDER with --split). geojson and csv "
                   "files get a typed sidecar beside them: FILE.ogr_schema.json (GDAL >= 3.11: "
                   "-oo OGR_SCHEMA=...) or FILE.csvt.")
@click.option("--split", is_flag=True,
              help="geojson, csv: one file per kind in the folder --out (measurements, violations, "
                   "fall_in, forecast, wind_swing; towers, spans, conductors, violation_extents from the "
                   "corridor model), so no layer mixes kinds (default --kind: all).")
@click.option("--kind", type=click.Choice(["measurement", "violation", "fall_in", "forecast", "wind_swing",
                                           "all"]),
              help="Only measurements, violation tracks, fall-in findings, growth-forecast trees or "
                   "wind-swing findings, or all five (default: measurements and violations; geojson, csv, "
                   "kml, gpkg).")
@click.option("--status", "statuses", type=click.Choice(STATUSES), multiple=True,
              help="Only measurements of this status (repeatable; tracks are always exported).")
@click.option("--corridor", "corridor_path", type=click.Path(dir_okay=False),
              help="corridor model for towers, spans, conductors and violation extents (gpkg, kml, "
                   "--split; xlsx: nearest towers and coverage). Default: the one kept with the "
                   "findings; this overrides it and says so.")
@_judgement
def export_cmd(db, fmt, out_path, split, kind, statuses, corridor_path, judgement_set):
    """Export the findings of DB (contract: findings-export.md).

    Coordinates are longitude, latitude (WGS 84) and ellipsoidal height; KML
    placemarks are clamped to the ground (see docs/AUDIT.md). xlsx and las
    are the deliverables of docs/AUDIT.md (register columns, LAS classes).
    """
    status = list(statuses) or None
    if fmt in ("gpkg", "xlsx", "las") and not out_path:
        raise click.UsageError(f"--format {fmt} needs --out FILE (a binary file)")
    if split and (fmt not in ("geojson", "csv") or not out_path):
        raise click.UsageError("--split writes --format geojson or csv into the folder --out DIR")
    corridor = None
    if corridor_path:
        from ..geo.corridor import load_corridor
        corridor = load_corridor(corridor_path)
        click.echo(f"note: --corridor {corridor_path} overrides the corridor model kept with the findings", err=True)
    with _open_reader(db) as store:
        if out_path and not split:
            check_output_path(out_path, db)
        if fmt in ("gpkg", "kml") or split:
            corridor = corridor if corridor_path else _line_corridor(store)
        if split:
            counts = export_split(store, out_path, fmt, kind=kind, judgement_set=judgement_set,
                                  status=status, corridor=corridor)
        elif fmt == "gpkg":
            counts = export_gpkg(store, out_path, kind=kind, judgement_set=judgement_set, status=status,
                                 corridor=corridor)
        elif fmt == "xlsx":
            from ..audit.export_xlsx import write_xlsx
            from ..audit.report import load_corridor_of
            counts = write_xlsx(store, out_path, corridor or load_corridor_of(store),
                                judgement_set=judgement_set)
        elif fmt == "las":
            from ..audit.export_las import write_las
            counts = {f"class {c}": n for c, n in
                      write_las(store, out_path, judgement_set=judgement_set).items()}
        else:
            counts = None
        if counts is not None:
            click.echo(", ".join(f"{layer}: {n}" for layer, n in counts.items()) + f" -> {out_path}",
                       err=True)
            return
        # Built fully before the file is opened: an error leaves no half file.
        if fmt == "geojson":
            collection = export_geojson(store, kind=kind, judgement_set=judgement_set, status=status)
            if out_path:
                write_geojson_file(out_path, collection, store_path=db)
            else:
                click.echo(dumps_geojson(collection), nl=False)
        elif fmt == "kml":
            text = export_kml(store, kind=kind, judgement_set=judgement_set, status=status, corridor=corridor)
            if out_path:
                write_atomic(out_path, text)
            else:
                click.echo(text, nl=False)
        elif out_path:
            write_csv_file(out_path, dumps_csv(store, kind=kind, judgement_set=judgement_set,
                                               status=status), kind, store_path=db)
        else:
            export_csv(store, sys.stdout, kind=kind, judgement_set=judgement_set, status=status)


def _line_corridor(store):
    """The corridor model kept with the findings for the line layers, or None
    (saying so: those layers are then left out)."""
    from ..audit.corridors import corridor_of_store

    try:
        corridor, source = corridor_of_store(store)
    except ClearanceError as exc:
        corridor, source = None, str(exc)
    if corridor is None:
        click.echo(f"note: no corridor model with the findings ({source}): no towers, spans, conductors "
                   "or violation_extents layers (give --corridor FILE)", err=True)
    else:
        click.echo(f"note: towers, spans, conductors and violation_extents from the {source}", err=True)
    return corridor


# --------------------------------------------------------------------------
# list, show, summary
# --------------------------------------------------------------------------

@command.command("list")
@click.argument("db", type=_DB)
@click.option("--status", "statuses", type=click.Choice(STATUSES), multiple=True,
              help="Measurement status to list (repeatable; default: violation and warning).")
@click.option("--all", "all_", is_flag=True, help="List measurements of every status.")
@click.option("--span", "spans", multiple=True, help="Only this span (repeatable).")
@click.option("--class", "classes", multiple=True, help="Only this ground class (repeatable).")
@_judgement
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of lines.")
@_fail_on
@click.pass_context
def list_cmd(ctx, db, statuses, all_, spans, classes, judgement_set, as_json, fail_on):
    """List the findings of DB.

    By default: one line per violation track ("track ..."), then one line per
    measurement whose status is violation or warning ("measurement ..."),
    then the number of measurements per status and of tracks per status over
    the whole judgement set. --status / --all choose other measurements;
    --span / --class filter the tracks and measurements listed.
    """
    chosen = STATUSES if all_ else (statuses or (VIOLATION, WARNING))
    span, cls = (list(spans) or None), (list(classes) or None)
    with _open_reader(db) as store:
        found = list_findings(store, statuses=chosen, judgement_set=judgement_set, span=span,
                              ground_class=cls)
        failing = _count_failing(store, fail_on, found["judgement_set"], span, cls) \
            if found["judgement_set"] is not None else (0, 0)
        health = _health(store)
    _warn(health)
    if as_json:
        click.echo(json.dumps(found, allow_nan=False, indent=2))
        _exit_if(ctx, fail_on, *failing, health)
        return
    if found["judgement_set"] is None:
        click.echo("no findings (no run recorded)")
        _exit_if(ctx, fail_on, 0, 0, health)
        return
    click.echo(f"judgement set {found['judgement_set']}: rules {found['rules']}")
    for t in found["tracks"]:
        click.echo(
            f"track {t['id']}  {t['status']}  {t['ground_class']}  span {_s(t['span_id'])} "
            f"@ {_m(t['chainage_m'])}  min clearance {_m(t['min_clearance_m'])} "
            f"< threshold {_m(t['threshold_m'])}  frames {t['frames']}  "
            f"ts {t['first_ts']}..{t['last_ts']}  review {_s(t['review'])}"
            + (f"  seen in part: {t['suspected_reason']}, seen top {_m(t['seen_top_alt_m'])}, "
               f"plan {_m(t['plan_distance_m'])}" if t.get("suspected_reason") else ""))
    for m in found["measurements"]:
        click.echo(
            f"measurement {m['measurement_id']}  {m['status']}  {_s(m['ground_class'])}  "
            f"span {_s(m['span_id'])} @ {_m(m['chainage_m'])}  clearance {_m(m['clearance_m'])}  "
            f"threshold {_m(m['threshold_m'])}  observed depth {_m(m['observed_depth_m'])}  "
            f"ts {m['frame_ts']}  review {_s(m['review'])}")
    counts = "  ".join(f"{k} {v}" for k, v in found["counts"].items())
    tracks = "  ".join(f"{k} {v}" for k, v in found["track_counts"].items())
    click.echo(f"measurements: {counts}")
    click.echo(f"tracks: {tracks}")
    _exit_if(ctx, fail_on, *failing, health)


@command.command("show")
@click.argument("db", type=_DB)
@click.argument("target_id", metavar="ID")
@click.option("--kind", type=click.Choice(["measurement", "violation"]),
              help="What ID names, when it could be both (default: found in the store).")
@_judgement
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of lines.")
def show_cmd(db, target_id, kind, judgement_set, as_json):
    """Show one violation track (ID: track id) or measurement (ID: measurement id):
    its judgement in every set, its evidence frames and measurements, its reviews."""
    from ..audit.report import describe, jsonable

    with _open_reader(db) as store:
        d = describe(store, target_id, kind=kind, judgement_set=judgement_set)
    if as_json:
        click.echo(json.dumps(jsonable(d), allow_nan=False, indent=2))
        return
    if d["kind"] == "measurement":
        m = d["measurement"]
        click.echo(f"measurement {m['measurement_id']}  run {m['run_id']}  frame {m['frame_ts']}  "
                   f"point {m['idx']}")
        click.echo(f"  conductor {_s(m['conductor_id'])}  span {_s(m['span_id'])} @ {_m(m['chainage_m'])}")
        click.echo(f"  lon {m['lon']:.9f}  lat {m['lat']:.9f}  h {_m(m['h'])} (ellipsoidal)")
        click.echo(f"  ground {_s(m['ground_class'])} at {_m(m['ground_alt_m'])}  clearance "
                   f"{_m(m['clearance_m'])}  observed depth {_m(m['observed_depth_m'])}")
        if d["frame"] and d["frame"]["degraded_reason"]:
            click.echo(f"  frame degraded: {d['frame']['degraded_reason']}")
        click.echo("judgements:")
        for j in d["judgements"]:
            click.echo(f"  set {j['judgement_set']} ({j['source']}, {j['rules_id']}): {j['status']}  "
                       f"threshold {_m(j['threshold_m'])}  margin {_m(j['margin_m'])}")
    else:
        t = d["track"]
        click.echo(f"track {t['id']}  {t['status']}  {t['ground_class']}  run {t['run_id']}  "
                   f"judgement set {d['judgement_set']} (in sets {', '.join(map(str, d['sets']))})")
        click.echo(f"  span {_s(t['span_id'])} @ {_m(t['chainage_m'])} (extent {_m(t['chainage_lo_m'])}"
                   f" .. {_m(t['chainage_hi_m'])})  min clearance {_m(t['min_clearance_m'])} < "
                   f"threshold {_m(t['threshold_m'])}  frames {t['frames']}")
        click.echo(f"  lon {t['lon']:.9f}  lat {t['lat']:.9f}  h {_m(t['h'])} (ellipsoidal)")
        if t.get("evidence"):
            click.echo("  seen only in part: " + ", ".join(f"{k} {v}" for k, v in t["evidence"].items()))
        click.echo("evidence frames:")
        for f in d["frames"]:
            click.echo(f"  frame {f['frame_ts']}  {f['time']}  violating measurements "
                       f"{f['violations']}  min clearance {_m(f['min_clearance_m'])}")
        click.echo(f"measurements ({len(d['measurements'])}):")
        for m in d["measurements"]:
            click.echo(f"  measurement {m['measurement_id']}  frame {m['frame_ts']}  conductor "
                       f"{_s(m['conductor_id'])} @ {_m(m['chainage_m'])}  clearance {_m(m['clearance_m'])}")
    click.echo("reviews:" + ("" if d["reviews"] else " none"))
    for r in d["reviews"]:
        click.echo(f"  {r['reviewed_at']}  {r['review']}" + (f"  {r['note']}" if r["note"] else ""))


@command.command("summary")
@click.argument("db", type=_DB)
@_judgement
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of lines.")
@_fail_on
@click.pass_context
def summary_cmd(ctx, db, judgement_set, as_json, fail_on):
    """Per span: measurements per status, minimum clearance per class, violations,
    and coverage (judged versus measured chainage per conductor, 1 m bins)."""
    from ..audit.report import coverage, jsonable, span_summary

    with _open_reader(db) as store:
        s = span_summary(store, judgement_set)
        cov = coverage(store, judgement_set) if s["judgement_set"] is not None else []
        s["coverage"] = [{k: c[k] for k in ("span_id", "conductor_id", "judged_m", "unverified_m",
                                            "judged_fraction")} for c in cov]
        failing = _count_failing(store, fail_on, s["judgement_set"]) \
            if s["judgement_set"] is not None else (0, 0)
        health = _health(store)
        s["runs"] = store.run_health()
        s["warnings"] = health
        s["analysis"] = store.analysis_summary(s["judgement_set"])
        order = grade_order(store)
    _warn(health)
    if as_json:
        click.echo(json.dumps(jsonable(s), allow_nan=False, indent=2))
        _exit_if(ctx, fail_on, *failing, health)
        return
    if s["judgement_set"] is None:
        click.echo("no findings (no run recorded)")
        _exit_if(ctx, fail_on, 0, 0, health)
        return
    click.echo(f"judgement set {s['judgement_set']}: rules {s['rules']}")
    for e in s["spans"]:
        counts = "  ".join(f"{k} {v}" for k, v in e["counts"].items())
        click.echo(f"span {e['span_id']}: measurements {e['measurements']}  {counts}  "
                   f"tracks {len(e['tracks'])}" + (f" ({', '.join(e['tracks'])})" if e["tracks"] else ""))
        for cls, v in e["min_clearance"].items():
            click.echo(f"  {cls}: min clearance {_m(v['clearance_m'])} (threshold {_m(v['threshold_m'])}, "
                       f"{v['status']}) @ {_m(v['chainage_m'])}  measurement {v['measurement_id']}")
        for c in s["coverage"]:
            if c["span_id"] == e["span_id"]:
                click.echo(f"  coverage {c['conductor_id']}: judged {c['judged_m']:.0f} m, unverified "
                           f"{c['unverified_m']:.0f} m ({100 * c['judged_fraction']:.0f} % of the measured "
                           "stretch judged)")
    a = s["analysis"]
    graded = [g for g in order if g in a["grades"]] + [g for g in a["grades"] if g not in order]
    click.echo("grades: " + ("  ".join(f"{g} {a['grades'][g]}" for g in graded) or "none")
               + f"  (tracks found at the design condition only: {a['tracks_by_condition']['design']}; "
                 f"fall-in risks: {a['fall_in']})")
    for ra in a["design"]:
        d = ra["design"] or {}
        click.echo(f"run {ra['run_id']} design: " + (
            f"survey conductor {d['survey_temp_c']:.1f} degC ({d.get('how')})" if d.get("available")
            else f"design_clearance_m null: {d.get('reason')}"))
        ws = d.get("wind_swing")
        if ws is not None:
            click.echo(f"run {ra['run_id']} wind swing: " + (
                f"design wind {ws['design_wind_ms']:g} m/s ({ws['wind_source']})" if ws.get("available")
                and not ws.get("reason") else f"not judged: {ws.get('reason')}"))
    ws_status = "  ".join(f"{k} {v}" for k, v in sorted(a.get("wind_swing_by_status", {}).items()))
    click.echo(f"wind-swing findings: {a.get('wind_swing', 0)}" + (f" ({ws_status})" if ws_status else "")
               + f"; side band seen along {a.get('wind_swing_observed_m', 0):.0f} m of the "
                 f"{a.get('wind_swing_swung_m', 0):.0f} m of edge conductor swung (elsewhere no finding is "
                 "not 'safe')")
    for r in s["runs"]:
        click.echo(f"run {r['id']} ({r['run_key']}): frame sets {r['frames']}  judged "
                   f"{r['judged_frames']}  degraded {r['degraded_frames']}  measurements "
                   f"{r['measurements']}")
    _exit_if(ctx, fail_on, *failing, health)


# --------------------------------------------------------------------------
# review, rejudge
# --------------------------------------------------------------------------

@command.command("review")
@click.argument("db", type=_DB)
@click.argument("target_id", metavar="ID")
@click.option("--accept", is_flag=True, help="A person confirmed the violation.")
@click.option("--reject", is_flag=True, help="A false positive.")
@click.option("--note", help="Why (kept with the review and its time).")
@click.option("--kind", type=click.Choice(["measurement", "violation"]),
              help="What ID names, when it could be both (default: found in the store).")
def review_cmd(db, target_id, accept, reject, note, kind):
    """Record a review of a violation track (ID: its store id R<run>:..., or
    the tracker's id when one run only has it) or a measurement (ID:
    measurement id). Every review is kept with its time; the latest wins.
    DB may be a postgresql:// line archive (written in one transaction)."""
    if accept and reject:
        raise ClearanceError("--accept and --reject exclude each other: say one (nothing recorded)")
    if not (accept or reject):
        raise ClearanceError("say --accept or --reject")
    decision = "accepted" if accept else "rejected"
    with _open_writer(db) as path, FindingsStore(path, create=False) as store:
        k = store.target_kind(target_id, kind)
        key = store.track_key_of(target_id) if k == "violation" else target_id
        store.set_review(k, key, decision, note)
        last = store.review_history(k, key)[-1]
    click.echo(f"{k} {key}: {last['review']} at {last['reviewed_at']}"
               + (f" ({last['note']})" if last["note"] else ""))


@command.command("rejudge")
@click.argument("db", type=_DB)
@click.option("--rules", "rules", required=True, metavar="FILE_OR_ID",
              help="Rule table: a shipped standard id (gb50545, ...) or a rule file.")
@click.option("--rule-profile", "profile", help="Rule profile id or file over the table.")
@click.option("--voltage", "voltage_kv", type=float,
              help="Nominal voltage, kV (default: the first run manifest's).")
@click.option("--corridor", "corridor_path", type=click.Path(dir_okay=False),
              help="Corridor model for the span areas (default: each run's, kept with the findings; "
                   "this overrides it and says so).")
@click.option("--area", type=click.Choice(AREAS), help="One area type for every span instead.")
@click.option("--base", "base_set", type=int, help="Judgement set to re-judge (default: the latest).")
@click.option("--confirm-frames", type=int, default=2, show_default=True,
              help="Frames needed to confirm a rebuilt violation track.")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of lines.")
@_fail_on
@click.pass_context
def rejudge_cmd(ctx, db, rules, profile, voltage_kv, corridor_path, area, base_set, confirm_frames,
                as_json, fail_on):
    """Apply another rule table to the stored measurements: writes a new
    judgement set (tracks rebuilt; trees forecast at their measured growth
    where the store holds two surveys of them) and prints what changed. DB
    may be a postgresql:// line archive (written in one transaction)."""
    from ..audit.rejudge import format_result, rejudge
    from ..audit.report import jsonable
    from ..judging.tracker import SpanTracker
    from ..rules import load_ruleset

    with _open_writer(db) as path, FindingsStore(path, create=False) as store:
        runs = store.runs()
        if not runs:
            raise StoreError(f"{db}: no run recorded, nothing to re-judge")
        if voltage_kv is None:
            voltage_kv = store.manifest(runs[0]["id"]).voltage_kv
        ruleset = load_ruleset(rules, voltage_kv, profile)
        if corridor_path:
            click.echo(f"note: --corridor {corridor_path} overrides the corridor model kept with the findings", err=True)
        base = store.latest_judgement_set() if base_set is None else base_set
        result = rejudge(store, ruleset, base_set=base_set, corridor_path=corridor_path, area=area,
                         tracker_factory=lambda: SpanTracker(confirm_frames=confirm_frames))
        for same in _same_rejudges(store, result, base):
            click.echo(f"note: judgement set {same} already re-judged set {base} with rules {result.rules_id}; "
                       f"this adds set {result.judgement_set}", err=True)
        failing = _count_failing(store, fail_on, result.judgement_set)
        health = _health(store)
    _warn(health)
    if as_json:
        click.echo(json.dumps(jsonable(result.to_dict()), allow_nan=False, indent=2))
    else:
        click.echo(format_result(result))
    _exit_if(ctx, fail_on, *failing, health)


# --------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------

@command.command("report")
@click.argument("db", type=_DB)
@click.option("--out", "out_path", type=click.Path(dir_okay=False, writable=True), required=True,
              help="The HTML file to write (self-contained: opens offline).")
@click.option("--pdf", "pdf", is_flag=True,
              help="Also print it to PDF (same name, .pdf) with headless Chromium.")
@_judgement
@click.option("--corridor", "corridor_path", type=click.Path(dir_okay=False),
              help="Corridor model to draw (default: the one kept with the findings; this overrides it "
                   "and says so).")
@click.option("--bin", "bin_m", type=float, default=1.0, show_default=True,
              help="Coverage bin along the span, m.")
@click.option("--paper", type=click.Choice(["a4", "letter"]), default="a4", show_default=True,
              help="Printed page size (the PDF's, and the HTML's when printed).")
@click.option("--inspector", help="Inspector's name for the sign-off block (default: a blank line).")
@click.option("--reviewer", help="Reviewer's name for the sign-off block (default: a blank line).")
def report_cmd(db, out_path, pdf, judgement_set, corridor_path, bin_m, paper, inspector, reviewer):
    """Write the inspection report of DB: executive summary, flight and rules,
    violations by severity with evidence, plan view, clearance profiles,
    coverage of every conductor and re-fly list, a plan-and-profile sheet per
    span, reviews, run manifest and a sign-off block."""
    from ..audit.report import find_chromium, print_pdf, write_report

    if pdf and find_chromium() is None:
        raise ClearanceError("--pdf needs Chromium (Debian package 'chromium', or set "
                             "CLEARANCE_CHROMIUM); the HTML report needs nothing")
    try:
        import jinja2  # noqa: F401
        import matplotlib  # noqa: F401
    except ImportError as exc:
        raise ClearanceError(f"the report needs {exc.name}: pip install 'clearance-engine[audit]'") \
            from None
    corridor = "auto"
    if corridor_path:
        from ..geo.corridor import load_corridor
        corridor = load_corridor(corridor_path)
        click.echo(f"note: --corridor {corridor_path} overrides the corridor model kept with the findings", err=True)
    with _open_reader(db) as store:
        check_output_path(out_path, db)
        if pdf:
            check_output_path(Path(out_path).with_suffix(".pdf"), db)
        out = write_report(store, out_path, judgement_set=judgement_set, corridor=corridor, bin_m=bin_m, paper=paper,
                           inspector=inspector, reviewer=reviewer)
    click.echo(f"report -> {out}", err=True)
    if pdf:
        pdf_path = print_pdf(out, Path(out).with_suffix(".pdf"))
        click.echo(f"pdf -> {pdf_path}", err=True)


@command.command("evidence")
@click.argument("db", type=_DB)
@click.argument("track_id", metavar="TRACK_ID")
@click.option("--out", "out_dir", type=click.Path(file_okay=False),
              help="Write the track's photos (JPEG) into this existing folder, named by track id, "
                   "frame time (UTC, ISO 8601 basic) and camera.")
@click.option("--json", "as_json", is_flag=True, help="List the photos as one JSON array.")
def evidence_cmd(db, track_id, out_dir, as_json):
    """The photos kept of violation track TRACK_ID (its first sighting and its
    minimum, per camera; see docs/AUDIT.md): list them, or write them with --out."""
    from ..audit.export import _utc_iso

    with _open_reader(db) as store:
        photos = store.evidence(track_id=track_id, jpeg=out_dir is not None)   # names an unknown track
        if out_dir is not None:
            folder = Path(out_dir)
            if not folder.is_dir():
                raise ClearanceError(f"track {track_id}: output folder {folder} does not exist")
            for ph in photos:
                # ISO 8601 basic (no ':' for other file systems), to the ns: names never collide
                stamp = _utc_iso(ph["frame_ts"])[:19].replace("-", "").replace(":", "") + \
                    f".{int(ph['frame_ts']) % 1_000_000_000:09d}Z"
                name = f"{ph['track_id']}_{stamp}_{ph['camera']}.jpg"
                ph["file"] = str(folder / "".join(c if c.isalnum() or c in "._-" else "_" for c in name))
            for ph in photos:
                check_output_path(ph["file"], db)
                write_atomic(ph["file"], ph.pop("jpeg"))
    for ph in photos:
        ph["time"] = _utc_iso(ph["frame_ts"])
    if as_json:
        rows = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in ph.items()}
                for ph in photos]
        click.echo(json.dumps(rows, allow_nan=False, indent=2))
        return
    if not photos:
        click.echo(f"track {track_id}: no photos kept", err=True)
    for ph in photos:
        click.echo(f"photo {ph['id']}  {ph['track_id']}  {ph['time']}  {ph['camera']}  {ph['subject']}  "
                   f"{ph['width_px']}x{ph['height_px']} px  {ph['kept']}  clearance {_m(ph['clearance_m'])}  "
                   f"{ph['jpeg_bytes']} B" + (f"  -> {ph['file']}" if "file" in ph else ""))


def _s(value) -> str:
    return "-" if value is None else str(value)


def _m(value) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.2f} m"
