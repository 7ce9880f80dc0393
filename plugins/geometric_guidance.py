r"""Default flight guidance: follow the line at a standoff, pure numpy.

Derivation
----------
Let the valid conductor points be :math:`p_i = (x_i, y_i, z_i)`, world frame,
metres, and :math:`q_i = (x_i, y_i)` their plan positions.

1. **Line direction in plan (principal axis).** With the centroid
   :math:`c = \frac1N \sum q_i` and :math:`X_i = q_i - c`, the unit vector
   :math:`d` minimising the sum of squared perpendicular distances
   :math:`\sum |X_i - (X_i \cdot d) d|^2 = \sum |X_i|^2 - d^T S d` (total
   least squares) maximises :math:`d^T S d`, where
   :math:`S = \frac1N \sum X_i X_i^T`; so :math:`d` is the eigenvector of the
   largest eigenvalue of the 2x2 covariance :math:`S`. Conductor sag is
   vertical, so a sagging or sloped span still projects onto a straight plan
   line, and several parallel phases share the same axis (through their
   middle).

2. **Sign of d** (an eigenvector has none): the plan part of
   ``direction_hint_world`` if given, else the previous call's direction
   (so the UAV keeps going the same way), else towards the observed points
   (:math:`d \cdot (c - u) \ge 0`, the points are ahead of the UAV), else
   the one with :math:`d_x > 0`.

3. **Along-line coordinate.** :math:`s = (q - c) \cdot d`. The UAV's foot
   point on the axis is at :math:`s_u = (u_{xy} - c) \cdot d`; the target's
   is at :math:`s_t = s_u + L`, so the plan step along the line is exactly
   :math:`L` (``step_m``, default 4 m, the published key-frame spacing),
   whatever the UAV's lateral offset.

4. **Side and standoff.** :math:`n_0 = (-d_y, d_x)` is the plan normal (left
   of travel). The UAV's side is :math:`\sigma = \operatorname{sign}((u_{xy}
   - c) \cdot n_0)` (previous side, else +1, when it is on the axis) and
   :math:`n = \sigma n_0` points from the line towards the UAV. Each point's
   lateral offset towards the UAV is :math:`e_i = X_i \cdot n`. Placing the
   target at lateral offset :math:`o = D + \max(0, \max_i e_i)` (``D`` =
   ``standoff_m``, default 20 m) gives, for every point,
   :math:`|q_t - q_i| \ge (q_t - c)\cdot n - e_i = o - e_i \ge D`: the
   target is never closer than ``D`` in plan to any conductor point (the
   outer phase of a bundle included), and is exactly ``D`` from the axis of
   a single conductor. :math:`q_t = c + s_t d + o n`.

5. **Height.** :math:`z(s)` is fitted by least squares with a polynomial of
   degree :math:`\min(2, k-1)` (``k`` distinct abscissae; a parabola is the
   small-sag approximation of the catenary, a line covers a slope) and
   evaluated at :math:`s_t`; beyond the observed range it is continued along
   its end tangent (no parabola blow-up). Target height =
   :math:`z(s_t)` + ``vertical_offset_m``.

6. **Heading.** Facing the line: :math:`h = -n` (horizontal, so
   :math:`h \cdot d = 0` exactly); yaw from north clockwise
   :math:`\psi = \operatorname{atan2}(h_x, h_y)`.

None is returned when fewer than ``min_points`` valid (finite) points remain
or their plan extent along the axis is below ``min_extent_m`` (no direction).
"""
from __future__ import annotations

import math

import numpy as np

from clearance_engine.arrays import check_shape
from clearance_engine.backends import GUIDANCE, BackendSpec, Target
from clearance_engine.errors import PluginError
from clearance_engine.hookspecs import hookimpl

KEYFRAME_SPACING_M = 4.0     # published key-frame spacing of the survey flights
DEFAULT_STANDOFF_M = 20.0


class GeometricGuidance:
    """Next target a step along the fitted line at a horizontal standoff.

    step_m:            float, m, > 0, plan step along the line per target.
    standoff_m:        float, m, > 0, minimum horizontal distance to any
                       conductor point (exact distance to a single line).
    vertical_offset_m: float, m, target height above the fitted conductor
                       height at the target's chainage.
    min_points:        int, >= 2, fewer valid points give None.
    min_extent_m:      float, m, plan extent along the axis below which the
                       direction is undefined (None).

    Stateful only in the remembered direction of travel and side.
    """

    def __init__(self, step_m: float = KEYFRAME_SPACING_M, standoff_m: float = DEFAULT_STANDOFF_M,
                 vertical_offset_m: float = 0.0, min_points: int = 2,
                 min_extent_m: float = 0.5):
        if not (step_m > 0 and math.isfinite(step_m)):
            raise PluginError(f"geometric guidance: step_m must be > 0, got {step_m}")
        if not (standoff_m > 0 and math.isfinite(standoff_m)):
            raise PluginError(f"geometric guidance: standoff_m must be > 0, got {standoff_m}")
        if not math.isfinite(vertical_offset_m):
            raise PluginError("geometric guidance: vertical_offset_m must be finite")
        if int(min_points) < 2:
            raise PluginError(f"geometric guidance: min_points must be >= 2, got {min_points}")
        self.step_m = float(step_m)
        self.standoff_m = float(standoff_m)
        self.vertical_offset_m = float(vertical_offset_m)
        self.min_points = int(min_points)
        self.min_extent_m = float(min_extent_m)
        self._direction: np.ndarray | None = None     # (2,) last travel direction
        self._side = 1.0

    def reset(self) -> None:
        """Forget the remembered direction and side (a new span or run)."""
        self._direction, self._side = None, 1.0

    def next_target(self, conductor_points_world: np.ndarray, uav_position_world: np.ndarray,
                    direction_hint_world: np.ndarray | None = None) -> Target | None:
        """See the module docstring for the derivation.

        :param conductor_points_world: (N, 3) float64, m, world frame; rows
            with a NaN are ignored.
        :param uav_position_world: (3,) float64, m, world frame.
        :param direction_hint_world: (3,) float64 or None, world frame; its
            plan part picks the way to travel.
        :returns: Target or None (too few points / no plan extent).
        """
        pts = check_shape(conductor_points_world, ["N", 3], "conductor_points_world")
        uav = check_shape(uav_position_world, [3], "uav_position_world")
        if not np.all(np.isfinite(uav)):
            raise PluginError(f"geometric guidance: uav_position_world is not finite: {uav}")
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) < self.min_points:
            return None

        q = pts[:, :2]
        c = q.mean(axis=0)
        X = q - c
        _, vecs = np.linalg.eigh(X.T @ X / len(X))
        d = vecs[:, -1]                              # eigh sorts eigenvalues ascending
        s = X @ d
        if s.max() - s.min() < self.min_extent_m:
            return None
        d = d * self._sign(d, c, uav[:2], direction_hint_world)
        s = X @ d
        self._direction = d

        u = uav[:2] - c
        s_t = float(u @ d) + self.step_m
        n0 = np.array([-d[1], d[0]])
        lateral_u = float(u @ n0)
        if lateral_u != 0.0:
            self._side = math.copysign(1.0, lateral_u)
        n = self._side * n0
        offset = self.standoff_m + max(0.0, float((X @ n).max()))
        target_xy = c + s_t * d + offset * n

        z = self._height(s, pts[:, 2], s_t) + self.vertical_offset_m
        heading = -n
        position = np.array([target_xy[0], target_xy[1], z])
        return Target(
            position_world=position,
            yaw_rad=math.atan2(heading[0], heading[1]),
            heading_world=np.array([heading[0], heading[1], 0.0]),
            line_direction_world=np.array([d[0], d[1], 0.0]),
            standoff_m=offset,
            step_m=self.step_m,
            extra={"min_point_distance_m": float(np.min(np.linalg.norm(q - target_xy, axis=1))),
                   "points_used": int(len(pts))},
        )

    def _sign(self, d, c, uav_xy, hint) -> float:
        if hint is not None:
            h = check_shape(hint, [3], "direction_hint_world")[:2]
            if np.all(np.isfinite(h)) and abs(float(h @ d)) > 1e-12:
                return math.copysign(1.0, float(h @ d))
        if self._direction is not None and abs(float(self._direction @ d)) > 1e-12:
            return math.copysign(1.0, float(self._direction @ d))
        ahead = float((c - uav_xy) @ d)
        if abs(ahead) > 1e-9:
            return math.copysign(1.0, ahead)
        return 1.0 if (d[0], d[1]) > (0.0, 0.0) else -1.0

    @staticmethod
    def _height(s: np.ndarray, z: np.ndarray, s_t: float) -> float:
        """Fitted conductor height at chainage ``s_t`` (tangent beyond the data)."""
        k = len(np.unique(np.round(s, 6)))
        degree = min(2, k - 1)
        if degree == 0:
            return float(z.mean())
        # Scale the abscissa so polyfit stays well conditioned over long spans.
        lo, hi = float(s.min()), float(s.max())
        poly = np.polynomial.Polynomial.fit(s, z, degree, domain=[lo, hi], window=[-1, 1])
        if lo <= s_t <= hi:
            return float(poly(s_t))
        edge = hi if s_t > hi else lo
        slope = float(poly.deriv()(edge))
        return float(poly(edge)) + slope * (s_t - edge)


@hookimpl
def clearance_register_guidance() -> list[BackendSpec]:
    return [BackendSpec(GUIDANCE, "geometric", GeometricGuidance,
                        "next waypoint a step along the fitted line at a horizontal standoff")]
