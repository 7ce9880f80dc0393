"""Fleet scale: many flights and surveys of one line.

    batch.py    every recorded flight of a batch through the onboard runner
                (the same code as ``clearance onboard run``), on Ray tasks or
                local processes; retried once, resumed on a second batch
    archive.py  many findings stores merged into one line archive (SQLite,
                itself a findings store), ids remapped, provenance kept
    postgis.py  the same archive in PostgreSQL/PostGIS (EPSG:4979 geometries);
                every audit command on it, the writers through a locked copy
    history.py  obstacles matched across the surveys of a span: minimum
                clearance per survey, change per year, new and removed ones
                (and the measured tree growth the re-judge forecasts with)

Nothing here imports torch or cv2 at module level: the per-flight work
imports the onboard runner inside the task, in the worker process.
"""
from ..errors import ClearanceError


class FleetError(ClearanceError):
    """A batch, merge or history request that cannot be carried out."""


__all__ = ["FleetError"]
