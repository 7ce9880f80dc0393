"""`clearance corridor ...` commands."""
from __future__ import annotations

import click


@click.group(name="corridor")
def command():
    """corridor commands."""
