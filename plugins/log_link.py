"""Default flight-controller link: logs each command and keeps it in memory.

Useful for replays, the simulator and tests; a real autopilot link (e.g.
MAVLink) is a third-party plugin of kind ``flight_link``.
"""
from __future__ import annotations

import logging

import numpy as np

from clearance_engine.arrays import check_shape
from clearance_engine.backends import FLIGHT_LINK, BackendSpec, Target
from clearance_engine.errors import PluginError
from clearance_engine.hookspecs import hookimpl

log = logging.getLogger(__name__)


class LogLink:
    """A FlightLink that only records: ``commands`` holds every Target sent."""

    def __init__(self, max_commands: int | None = None):
        if max_commands is not None and max_commands < 1:
            raise PluginError(f"log_link: max_commands must be >= 1, got {max_commands}")
        self.max_commands = max_commands
        self.commands: list[Target] = []
        self.closed = False

    def send(self, target: Target) -> None:
        """Log and keep ``target`` (oldest dropped beyond ``max_commands``)."""
        if self.closed:
            raise PluginError("log_link: send() after close()")
        if not isinstance(target, Target):
            raise PluginError(f"log_link: expected a Target, got {type(target).__name__}")
        pos = check_shape(target.position_world, [3], "target.position_world")
        if not np.all(np.isfinite(pos)) or not np.isfinite(target.yaw_rad):
            raise PluginError(f"log_link: target has non-finite position or yaw: {target}")
        self.commands.append(target)
        if self.max_commands is not None and len(self.commands) > self.max_commands:
            del self.commands[0]
        log.info("goto x=%.2f y=%.2f z=%.2f yaw=%.4f rad", pos[0], pos[1], pos[2],
                 target.yaw_rad)

    def close(self) -> None:
        if not self.closed:
            log.info("link closed after %d commands", len(self.commands))
        self.closed = True


@hookimpl
def clearance_register_flight_links() -> list[BackendSpec]:
    return [BackendSpec(FLIGHT_LINK, "log", LogLink,
                        "logs commands and keeps them in memory (no autopilot)")]
