"""`clearance eval ...`: measurements against real data and ground truth.

Each subcommand lives beside the command it measures (``detect``,
``stereo``, ...) and is added to this group in ``cli/__init__.py``.
"""
from __future__ import annotations

import click


@click.group(name="eval")
def command():
    """Measure a stage against real data or ground truth (side by side with baselines)."""
