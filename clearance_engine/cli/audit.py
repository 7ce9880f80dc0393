"""`clearance audit ...`: read a findings store (thin layer over store/export)."""
from __future__ import annotations

import json
import math
import sys

import click

from ..export import dumps_geojson, export_csv, export_geojson, list_findings
from ..records import STATUSES, VIOLATION, WARNING
from ..store import FindingsStore

_DB = click.Path(dir_okay=False)  # existence is checked by the store (exit 2, no file created)


@click.group(name="audit")
def command():
    """Read findings stores: export, list."""


@command.command("export")
@click.argument("db", type=_DB)
@click.option("--format", "fmt", type=click.Choice(["geojson", "csv"]), required=True,
              help="geojson: one RFC 7946 FeatureCollection; csv: one row per feature.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, writable=True),
              help="Write to FILE instead of standard output.")
@click.option("--kind", type=click.Choice(["measurement", "violation"]),
              help="Only measurements or only violation tracks (default: both).")
@click.option("--judgement", "judgement_set", type=int,
              help="Judgement set id (default: the latest).")
def export_cmd(db, fmt, out_path, kind, judgement_set):
    """Export the findings of DB as GeoJSON or CSV (contract: findings-export.md).

    Coordinates are longitude, latitude (WGS 84) and ellipsoidal height.
    """
    with FindingsStore(db, create=False) as store:
        if fmt == "geojson":
            # Built fully before the file is opened: an error leaves no half file.
            text = dumps_geojson(export_geojson(store, kind=kind, judgement_set=judgement_set))
            if out_path:
                with open(out_path, "w", encoding="utf-8") as fh:
                    fh.write(text)
            else:
                click.echo(text, nl=False)
        elif out_path:
            with open(out_path, "w", encoding="utf-8", newline="") as fh:
                export_csv(store, fh, kind=kind, judgement_set=judgement_set)
        else:
            export_csv(store, sys.stdout, kind=kind,
                       judgement_set=judgement_set)


@command.command("list")
@click.argument("db", type=_DB)
@click.option("--status", "statuses", type=click.Choice(STATUSES), multiple=True,
              help="Measurement status to list (repeatable; default: violation and warning).")
@click.option("--all", "all_", is_flag=True, help="List measurements of every status.")
@click.option("--judgement", "judgement_set", type=int,
              help="Judgement set id (default: the latest).")
@click.option("--json", "as_json", is_flag=True, help="One JSON object instead of lines.")
def list_cmd(db, statuses, all_, judgement_set, as_json):
    """List the findings of DB.

    By default: one line per violation track ("track ..."), then one line per
    measurement whose status is violation or warning ("measurement ..."),
    then the number of measurements per status and of tracks per status over
    the whole judgement set. --status / --all choose other measurements.
    """
    chosen = STATUSES if all_ else (statuses or (VIOLATION, WARNING))
    with FindingsStore(db, create=False) as store:
        found = list_findings(store, statuses=chosen, judgement_set=judgement_set)
    if as_json:
        click.echo(json.dumps(found, allow_nan=False, indent=2))
        return
    if found["judgement_set"] is None:
        click.echo("no findings (no run recorded)")
        return
    click.echo(f"judgement set {found['judgement_set']}: rules {found['rules']}")
    for t in found["tracks"]:
        click.echo(
            f"track {t['id']}  {t['status']}  {t['ground_class']}  span {_s(t['span_id'])} "
            f"@ {_m(t['chainage_m'])}  min clearance {_m(t['min_clearance_m'])} "
            f"< threshold {_m(t['threshold_m'])}  frames {t['frames']}  "
            f"ts {t['first_ts']}..{t['last_ts']}  review {_s(t['review'])}")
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


def _s(value) -> str:
    return "-" if value is None else str(value)


def _m(value) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.2f} m"
