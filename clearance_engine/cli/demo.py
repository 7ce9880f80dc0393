"""`clearance demo`: the main job on the embedded default scene."""
from __future__ import annotations

import click


@click.command(name="demo")
def command():
    """Judge the built-in synthetic scene and print the findings."""
