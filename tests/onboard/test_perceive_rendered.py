"""The default perception chain on one full-scale rendered survey frame set,
against the simulator's ground truth (the end-to-end figures of
docs/results/README.md come from whole flights: benchmarks/eval_flights.py)."""
from __future__ import annotations

import numpy as np
import pytest

from clearance_engine.evaluation.flights import _nearest, true_conductors
from clearance_engine.fixtures import sim
from clearance_engine.geo.corridor import load_corridor
from clearance_engine.onboard.flight import open_flight
from clearance_engine.onboard.pipeline import Pipeline, PipelineConfig
from clearance_engine.onboard.run import build_registry
from clearance_engine.onboard.sources import RecordedFlightSource

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def perceived(tmp_path_factory):
    """Farmland survey, seed 1, its first frame set: conductors over a crown."""
    flight = tmp_path_factory.mktemp("render") / "farmland-survey-s1"
    sim.write_flight(flight, "farmland", seed=1, profile="survey", keyframes=1, frames_per_keyframe=1,
                     scale=1.0, look=sim.FlightLook(masks=False))
    source = RecordedFlightSource(open_flight(flight))
    corridor = load_corridor(flight / "corridor.yaml")
    pipe = Pipeline(source.rig, corridor, PipelineConfig(), registry=build_registry())
    try:
        out = pipe.perceive(next(iter(source)))
    finally:
        pipe.close()
    _, true_pts, _, _ = true_conductors(flight, corridor.to_world)
    # the measured height off the design the next frame set's search band follows
    return out, true_pts, pipe._design_dz_m


def test_conductor_points_lie_on_the_true_conductors(perceived):
    p, true_pts, design_dz_m = perceived
    cond = p.conductor_points_world
    assert len(cond) >= 20
    nearest, dist = _nearest(cond, true_pts)
    assert np.mean(dist <= 0.5) >= 0.95
    dz = cond[:, 2] - true_pts[nearest, 2]
    # per-line height errors of 0.05-0.1 m (RESULTS); the median over the frame set
    assert np.median(np.abs(dz)) < 0.15
    # the rendered conductors hang as designed: the measured offset the next
    # search band follows is near 0 (a phase 6.5 m away would read -6.5)
    assert design_dz_m is not None and abs(design_dz_m) < 0.3


def test_ramp_points_and_sparse_cells_are_seen_but_measure_no_height(perceived):
    """Every matched ray is either a measuring ray end (the seen-in-part
    evidence) or an unmeasured ramp point, never both; the judge's cells come
    from cells holding enough measuring rays whose vertical stays in view,
    and the median of every sparser cell is handed over as unmeasured; the
    full cells whose rays came from one side go over as leaning."""
    p, _, _ = perceived
    cfg = PipelineConfig()
    ends, unmeasured, cells = p.ray_ends_world, p.unmeasured_points_world, p.ground_points_world
    assert len(ends) > 1000 and len(cells) > 100
    assert len(ends) == len(p.ray_labels)
    cell_of = np.floor(ends[:, :2] / cfg.ground_cell_m).astype(np.int64)
    keys, counts = np.unique(cell_of, axis=0, return_counts=True)
    count = {tuple(k): c for k, c in zip(keys.tolist(), counts.tolist())}

    def rays_in_cell(pts):
        return np.array([count[tuple(k)] for k in np.floor(pts[:, :2] / cfg.ground_cell_m).astype(np.int64).tolist()])

    # a cell's point stands where a measuring ray ended, at a height within its cell's rays
    plan_set = {tuple(r[:2]) for r in ends}
    assert all(tuple(r[:2]) in plan_set for r in cells)
    z_of = {}
    for k, z in zip(map(tuple, cell_of.tolist()), ends[:, 2]):
        lo, hi = z_of.get(k, (np.inf, -np.inf))
        z_of[k] = (min(lo, z), max(hi, z))
    ranges = np.array([z_of[tuple(k)] for k in np.floor(cells[:, :2] / cfg.ground_cell_m).astype(np.int64).tolist()])
    assert ((cells[:, 2] >= ranges[:, 0] - 1e-9) & (cells[:, 2] <= ranges[:, 1] + 1e-9)).all()
    assert (rays_in_cell(cells) >= cfg.ground_cell_min_points).all()
    reach = cfg.ground_edge_reach_m
    assert p.ground_view.vertical_in_view(cells, reach).all()

    # unmeasured: ramp points (not at a measuring ray's end) and the median
    # ray of each sparser cell
    at_end = np.array([tuple(r[:2]) in plan_set for r in unmeasured])
    assert (~at_end).sum() > 100
    sparse = unmeasured[at_end]
    as_set = {tuple(r) for r in ends}
    assert len(sparse) > 10 and all(tuple(r) in as_set for r in sparse)
    assert (rays_in_cell(sparse) < cfg.ground_cell_min_points).all()
    # leaning: full cells whose rays came from one side of their vertical, by
    # the image's edge or inside the view (test_pipeline's rays_on_both_sides);
    # the judge counts them as unmeasured and keeps only an alarm of theirs
    lean = p.leaning_points_world
    assert len(lean) > 0 and len(p.leaning_labels) == len(lean)
    assert all(tuple(r[:2]) in plan_set for r in lean)
    assert (rays_in_cell(lean) >= cfg.ground_cell_min_points).all()
    assert not {tuple(r) for r in lean} & {tuple(r) for r in cells}
    assert not p.ground_view.vertical_in_view(lean, reach).all()
