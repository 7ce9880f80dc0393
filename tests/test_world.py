"""The synthetic world: exact catenaries, line layout, scenes and ground truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from clearance_engine.errors import ClearanceError
from clearance_engine.fixtures import world as W


@pytest.fixture(scope="module")
def worlds():
    return {(scene, seed): W.build_world(scene, seed) for scene in W.SCENES for seed in (0, 1, 2)}


@pytest.mark.parametrize("L,z0,z1,sag", [(350.0, 30.0, 30.0, 10.0), (310.0, 25.0, 31.5, 8.2),
                                         (398.0, 40.0, 33.0, 11.9)])
def test_catenary_passes_attachments_with_the_given_midspan_sag(L, z0, z1, sag):
    c = W.Catenary(L, z0, z1, sag)
    assert c.z(0.0) == pytest.approx(z0, abs=1e-9)
    assert c.z(L) == pytest.approx(z1, abs=1e-9)
    assert (z0 + z1) / 2 - c.z(L / 2) == pytest.approx(sag, abs=1e-9)
    x = np.linspace(0, L, 101)
    np.testing.assert_allclose(c.x_at_arc(c.arc(x)), x, atol=1e-9)
    # arc length really is the integral of sqrt(1 + z'^2)
    xs = np.linspace(0, L, 200001)
    seg = np.hypot(np.diff(xs), np.diff(c.z(xs))).sum()
    assert float(c.arc(L)) == pytest.approx(seg, abs=1e-6)


def test_line_is_a_220kv_double_circuit(worlds):
    w = worlds[("farmland", 0)]
    assert len(w.towers) == 3 and len(w.spans) == 2
    for sp in w.spans:
        assert 300.0 <= sp.length_m <= 400.0
        conds = w.conductors_of(sp.id)
        phases = [c for c in conds if c.phase in "ABC"]
        ground = [c for c in conds if c.phase == "G"]
        assert len(phases) == 12 and len(ground) == 2          # 3 phases x 2 sides x 2-bundle
        assert {c.diameter_m for c in phases} == {0.0268}
        left = sorted({round(c.offset_m, 3) for c in phases if c.offset_m < 0})
        right = sorted({round(c.offset_m, 3) for c in phases if c.offset_m > 0})
        assert np.mean(right) - np.mean(left) == pytest.approx(8.0)
        for c in conds:
            assert 8.0 <= c.sag_m <= 12.0
        # A above B above C on each side, ground wires on top
        mid = sp.length_m / 2
        z = {c.id: float(c.curve.z(mid)) for c in conds}
        assert z["1A1"] > z["1B1"] > z["1C1"] and z["G1"] > z["1A1"]


def test_conductor_samples_are_a_quarter_metre_of_arc_apart(worlds):
    w = worlds[("village", 0)]
    for c, pts in w.conductor_samples(step_m=0.25)[:3]:
        steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        np.testing.assert_allclose(steps, 0.25, atol=1e-5)   # chord ~ arc at this curvature
        np.testing.assert_allclose(pts[0, 2], c.span.tower_from.ground_z + c.height_from_m, atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_farmland_has_exactly_one_violating_tree(worlds, seed):
    w = worlds[("farmland", seed)]
    obs = {o["id"]: o for o in w.obstacle_clearances()}
    trees = [o for o in obs.values() if o["cls"] == "tree"]
    assert len(trees) >= 7                                  # the row under the line
    bad = [o["id"] for o in trees if o["min_clearance_m"] < W.RULE_M["tree"]]
    assert bad == list(w.violating)
    for o in trees:
        if o["id"] not in bad:
            assert o["min_clearance_m"] >= W.RULE_M["tree"] + W.WARNING_MARGIN_M


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_village_has_one_violating_building_and_a_road_under_the_line(worlds, seed):
    w = worlds[("village", seed)]
    obs = w.obstacle_clearances()
    blds = [o for o in obs if o["cls"] == "building"]
    bad = [o["id"] for o in blds if o["min_clearance_m"] < W.RULE_M["building"]]
    assert bad == list(w.violating) and len(blds) >= 2
    roads = [o for o in obs if o["cls"] == "road"]
    assert len(roads) == 1 and roads[0]["min_clearance_m"] >= W.RULE_M["road"] + W.WARNING_MARGIN_M
    b = next(b for b in w.buildings if b.id == bad[0])
    assert b.roof in ("flat", "pitched")
    assert {b.roof for b in w.buildings} == {"flat", "pitched"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_riverhill_slopes_across_the_corridor_and_is_safe(worlds, seed):
    w = worlds[("riverhill", seed)]
    obs = w.obstacle_clearances()
    assert not w.violating
    assert any(o["cls"] == "river" for o in obs) and any(o["cls"] == "tree" for o in obs)
    for o in obs:
        assert o["min_clearance_m"] >= W.RULE_M[o["cls"]] + W.WARNING_MARGIN_M, o
    xy = w.line_to_xy([w.flight_s_m, w.flight_s_m], [-40.0, 40.0])
    z = w.terrain_height(xy[:, 0], xy[:, 1])
    assert abs(z[1] - z[0]) > 3.0                           # >= 6 % over 80 m, across the line


def test_seed_changes_heights_and_placements_deterministically(worlds):
    a, b = worlds[("farmland", 0)], worlds[("farmland", 1)]
    again = W.build_world("farmland", 0)
    assert [(t.x, t.y, t.top_z) for t in a.trees] == [(t.x, t.y, t.top_z) for t in again.trees]
    assert np.array_equal(a.terrain_z, again.terrain_z)
    assert a.trees[0].x != b.trees[0].x and a.spans[0].length_m != b.spans[0].length_m


def test_surface_height_and_class_are_the_objects_geometry(worlds):
    w = worlds[("village", 1)]
    b = next(b for b in w.buildings if b.roof == "pitched")
    h, cls, idx = w.surface([b.cx], [b.cy])
    assert h[0] == pytest.approx(b.ridge_z) and cls[0] == W.BUILDING
    c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
    edge = (b.cx - s * 0.999 * b.half_width_m, b.cy + c * 0.999 * b.half_width_m)
    assert w.surface_height([edge[0]], [edge[1]])[0] == pytest.approx(b.eave_z, abs=0.01)
    t = w.trees[0]
    h, cls, _ = w.surface([t.x], [t.y])
    assert h[0] == pytest.approx(t.top_z) and cls[0] == W.TREE
    road = next(x for x in w.bands if x.cls == W.ROAD)
    p = (road.x0 + 30 * road.direction[0], road.y0 + 30 * road.direction[1])
    h, cls, _ = w.surface([p[0]], [p[1]])
    if not any(np.isfinite(o.height_at(p[0], p[1])) for o in [*w.trees, *w.buildings]):
        assert cls[0] == W.ROAD and h[0] == pytest.approx(w.terrain_height(p[0], p[1]))
    r = worlds[("riverhill", 0)].bands[0]
    wr = worlds[("riverhill", 0)]
    along = np.array([-20.0, 0.0, 25.0])
    x = r.x0 + along * r.direction[0] - 0.5 * r.half_width_m * r.direction[1]
    y = r.y0 + along * r.direction[1] + 0.5 * r.half_width_m * r.direction[0]
    h, cls, _ = wr.surface(x, y)
    assert (cls == W.RIVER).all()
    np.testing.assert_allclose(h, r.level_z0 + r.level_grad * along, atol=1e-9)   # a flat water plane


def test_obstacle_minimum_matches_brute_force_over_the_surface(worlds):
    w = worlds[("farmland", 2)]
    obs = {o["id"]: o for o in w.obstacle_clearances()}
    tid = w.violating[0]
    k = [o.id for o in w.obstacles()].index(tid)
    best = np.inf
    for c in w.conductors_of("T1-T2"):
        x = np.arange(0.0, c.span.length_m, 0.01)
        pts = w.conductor_points(c, x)
        h, _, idx = w.surface(pts[:, 0], pts[:, 1])
        m = idx == k
        if m.any():
            best = min(best, float((pts[m, 2] - h[m]).min()))
    assert obs[tid]["min_clearance_m"] == pytest.approx(best, abs=0.01)
    assert obs[tid]["min_clearance_m"] <= best + 1e-9


def test_geodetic_conversion_round_trips_and_is_anchored_at_the_origin(worlds):
    w = worlds[("riverhill", 1)]
    p = np.array([[0.0, 0.0, 0.0], [250.0, -180.0, 35.0], [-500.0, 400.0, -3.0]])
    lat, lon, h = w.world_to_geodetic(p)
    assert (lat[0], lon[0], h[0]) == pytest.approx(w.origin, abs=1e-9)
    np.testing.assert_allclose(w.geodetic_to_world(lat, lon, h), p, atol=1e-6)
    # ENU: +x is east, +y north
    assert lon[1] > lon[0] and lat[1] < lat[0]


def test_corridor_dict_attachments_agree_with_the_world(worlds):
    w = worlds[("farmland", 1)]
    d = w.corridor_dict()
    assert d["line"]["profile"] == "rs2022-220kv" and d["line"]["voltage_kv"] == 220
    towers = {t["id"]: t for t in d["towers"]}
    for row, c in zip(d["conductors"], w.conductors):
        t = c.span.tower_from
        top = np.array([[*w.line_to_xy(t.s_m, c.offset_m)[0], t.ground_z + c.height_from_m]])
        _, _, h = w.world_to_geodetic(top)
        assert towers[t.id]["ground_alt"] + row["attach_from"][1] == pytest.approx(h[0], abs=2e-3)


def test_unknown_scene_is_a_clearance_error():
    with pytest.raises(ClearanceError, match="unknown scene"):
        W.build_world("moon")
