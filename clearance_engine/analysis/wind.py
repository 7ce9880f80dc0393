"""Wind swing of a suspension span: blowout angle of the insulator string plus
conductor, the swung edge-conductor position, and clearances from it.

Blowout angle of a suspension string (the classic GB 50545 / DL/T 5092 form):
    phi = atan((P_i/2 + P * L_h) / (G_i/2 + W * L_v))
P_i, G_i: wind load and weight of the string (N); P, W: wind load and vertical
load per metre of conductor (N/m); L_h, L_v: wind span and weight span (m).
At a point x along the span the conductor swings further, about the chord, by
the angle eta = atan(P / W) of its own sag plane.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import CorridorError
from .sag import SagResult, mu_z_terrain_b, wind_pressure_kn_m2

# Default suspension I-strings per nominal kV: disc count of GB 50545-2010
# Table 7.0.2 (146 mm discs, up to 1000 m altitude; recalled, unverified),
# length = discs x 0.146 m + 0.5 m fittings, weight = discs x 60 N + 100 N fittings,
# shielded wind area 0.03 m^2 per disc. Fittings, disc weight and area are
# engineering assumptions, not from a standard: set insulator_length_m /
# insulator_weight_n in corridor.yaml where the real string is known.
_DISCS = {35.0: 3, 66.0: 5, 110.0: 7, 220.0: 13, 330.0: 17, 500.0: 25, 750.0: 32}
DISC_PITCH_M = 0.146
FITTINGS_LENGTH_M = 0.5
DISC_WEIGHT_N = 60.0
FITTINGS_WEIGHT_N = 100.0
DISC_WIND_AREA_M2 = 0.03


@dataclass(frozen=True)
class InsulatorString:
    length_m: float
    weight_n: float
    wind_area_m2: float
    source: str


def default_insulator(voltage_kv: float) -> InsulatorString:
    """The documented default string of the nearest voltage class at or above ``voltage_kv``."""
    classes = sorted(_DISCS)
    kv = next((k for k in classes if voltage_kv <= k * 1.0001), None)
    if kv is None:
        raise CorridorError(f"voltage_kv: no default insulator string above {classes[-1]:g} kV; "
                            "set insulator_length_m and insulator_weight_n")
    n = _DISCS[kv]
    return InsulatorString(n * DISC_PITCH_M + FITTINGS_LENGTH_M, n * DISC_WEIGHT_N + FITTINGS_WEIGHT_N,
                           n * DISC_WIND_AREA_M2, f"default for {kv:g} kV: {n} discs (docs/ANALYSIS.md)")


def insulator_wind_load_n(insulator: InsulatorString, wind_ms: float, *, height_m: float = 10.0,
                          ice_factor: float = 1.0) -> float:
    """P_i = W0 * mu_z * B * A_i (GB 50545-2010 10.1.18, insulator string)."""
    return wind_pressure_kn_m2(wind_ms) * 1000.0 * mu_z_terrain_b(height_m) * ice_factor * insulator.wind_area_m2


def blowout_angle_rad(insulator_wind_n: float, insulator_weight_n: float, wind_n_per_m: float,
                      vertical_n_per_m: float, wind_span_m: float, weight_span_m: float) -> float:
    """phi = atan((P_i/2 + P L_h) / (G_i/2 + W L_v)) of a suspension string."""
    num = insulator_wind_n / 2.0 + wind_n_per_m * wind_span_m
    den = insulator_weight_n / 2.0 + vertical_n_per_m * weight_span_m
    if den <= 0:
        raise CorridorError("weight span: the string carries no vertical load (uplift); blowout undefined")
    return math.atan2(num, den)


@dataclass(frozen=True)
class Swing:
    phi_rad: float            # insulator string blowout
    eta_rad: float            # conductor sag plane tilt
    insulator_length_m: float

    def offset_from_chord_m(self, sag_at_x_m):
        """(sideways, up) of a conductor point with in-plane sag ``sag_at_x_m``
        (a number or an array),
        relative to where the chord lies when still: the clamp swings on the
        string (radius L_i, angle phi) and the sag plane tilts by eta.
        Sideways is downwind."""
        li = self.insulator_length_m
        lateral = li * math.sin(self.phi_rad) + sag_at_x_m * math.sin(self.eta_rad)
        up = li * (1.0 - math.cos(self.phi_rad)) - sag_at_x_m * math.cos(self.eta_rad)
        return lateral, up


def span_swing(design: SagResult, insulator: InsulatorString, *, wind_span_m: float | None = None,
               weight_span_m: float | None = None, height_m: float = 10.0) -> Swing:
    """Swing of a suspension span at the design condition of ``design`` (its wind and ice)."""
    lh = design.span_m if wind_span_m is None else float(wind_span_m)
    lv = design.span_m if weight_span_m is None else float(weight_span_m)
    pi = insulator_wind_load_n(insulator, design.wind_ms, height_m=height_m)
    phi = blowout_angle_rad(pi, insulator.weight_n, design.load.horizontal_n_per_m, design.load.vertical_n_per_m,
                            lh, lv)
    return Swing(phi, design.load.swing_angle_rad, insulator.length_m)


def swung_point_world(point_world, line_dir_xy, toward_xy, swing: Swing, still_sag_at_x_m: float,
                      design_sag_at_x_m: float | None = None) -> np.ndarray:
    """The conductor point ``point_world`` (x, y, z; z up) moved by the swing,
    wind blowing square to the line toward the side of ``toward_xy`` (worst case
    for an obstacle there). ``still_sag_at_x_m`` is the point's sag below the
    chord as it hangs (vertical); ``design_sag_at_x_m`` its in-plane sag at the
    design condition (default: the same)."""
    p = np.asarray(point_world, dtype=np.float64).reshape(3)
    d = np.asarray(line_dir_xy, dtype=np.float64).reshape(2)
    norm = float(np.hypot(*d))
    if norm == 0:
        raise CorridorError("line direction: zero length")
    d = d / norm
    n = np.array([-d[1], d[0]])
    side = float(np.dot(np.asarray(toward_xy, dtype=np.float64).reshape(2) - p[:2], n))
    n = n if side >= 0 else -n
    s = still_sag_at_x_m if design_sag_at_x_m is None else design_sag_at_x_m
    return swung_points_world(p[None, :], n, swing, np.array([still_sag_at_x_m]), np.array([s]))[0]


def swung_points_world(points_world, away_xy, swing: Swing, still_sag_m, design_sag_m) -> np.ndarray:
    """(N, 3) conductor points swung toward the unit plan direction ``away_xy``
    (2,): each point goes up to its chord by its still (vertical) sag, then
    takes the swing's (sideways, up) offset of its in-plane design sag."""
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    still = np.asarray(still_sag_m, dtype=np.float64).reshape(-1)
    sag = np.asarray(design_sag_m, dtype=np.float64).reshape(-1)
    lateral, up = swing.offset_from_chord_m(sag)
    out = p.copy()
    out[:, :2] += lateral[:, None] * np.asarray(away_xy, dtype=np.float64).reshape(1, 2)
    out[:, 2] += still + up
    return out


def horizontal_clearance_m(conductor_point_world, obstacle_point_world) -> float:
    a = np.asarray(conductor_point_world, dtype=np.float64).reshape(3)
    b = np.asarray(obstacle_point_world, dtype=np.float64).reshape(3)
    return float(np.hypot(*(a[:2] - b[:2])))


def clearance_3d_m(conductor_point_world, obstacle_point_world) -> float:
    a = np.asarray(conductor_point_world, dtype=np.float64).reshape(3)
    b = np.asarray(obstacle_point_world, dtype=np.float64).reshape(3)
    return float(np.linalg.norm(a - b))
