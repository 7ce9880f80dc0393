"""`clearance plugins ...` commands."""
from __future__ import annotations

import click


@click.group(name="plugins")
def command():
    """plugins commands."""
