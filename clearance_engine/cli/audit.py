"""`clearance audit ...` commands."""
from __future__ import annotations

import click


@click.group(name="audit")
def command():
    """audit commands."""
