"""`clearance demo`: the main job on the embedded default scene."""
from __future__ import annotations

import json
import tempfile
from dataclasses import asdict
from pathlib import Path

import click


@click.command(name="demo")
@click.option("--db", "db_path", type=click.Path(dir_okay=False), default=None,
              help="Findings store to write (default: a new file in a temporary folder).")
@click.option("--seed", type=int, default=0, show_default=True, help="Scene seed.")
@click.option("--frames", "n_frames", type=click.IntRange(1, 200), default=8, show_default=True,
              help="Key frames along the span.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def command(db_path, seed, n_frames, as_json):
    """Judge the built-in synthetic scene through the engine and print the findings.

    The scene lies under the first span of the shipped demo corridor (220 kV,
    GB 50545 with the published system's rs2022-220kv profile): a row of
    trees with one growing into the clearance zone, a building, a road and a
    river. Part of every frame's view leaves the band under the conductors
    unobserved; those points come out `unverified`, never `safe`.
    """
    from ..fixtures.demo_run import format_report, run_demo

    if db_path is None:
        db_path = str(Path(tempfile.mkdtemp(prefix="clearance-demo-")) / "findings.db")
    report = run_demo(db_path, seed=seed, n_frames=n_frames)
    if as_json:
        click.echo(json.dumps(asdict(report), indent=2, default=str))
    else:
        click.echo(format_report(report))
