"""Reference paths for the driver model, lateral deviation (truth) and cones.

Named paths:
- ``straight``: the x axis, 2 km.
- ``dlc-120``: double lane change for 120 km/h: 100 m straight lead-in, a 3.5 m shift to the
  left over 57 m as y = A/2 (1 - cos(pi s / 57)) (peak curvature A pi^2 / (2 L^2) =
  5.3e-3 1/m -> 0.60 g at 33.3 m/s, docs/vehicle.md), 40 m held in the left lane, the same
  transition back, then straight; 12 s at 120 km/h covers the first 400 m. The manoeuvre
  ends (``end_x_m``) 50 m after the return transition.
- ``iso3888-1``: ISO 3888-1 double lane change: sections 15, 30, 25, 25, 15, 15 m, lane
  widths 1.1 w + 0.25, 1.2 w + 0.25, 1.3 w + 0.25 (w = vehicle width), the middle lane
  offset by 3.5 m (centre to centre, a parameter); section 1 starts at x = 30 m (lead-in).
  Cones as gates: a pair of cones on the lane edges at both ends of every lane section
  (7 gates, 14 cones). The driving line is the max-clearance line through the gates (for the
  whole body passing each gate) at a design lateral acceleration of 0.6 g at 80 km/h (a small linear programme solved when the
  path is built, see `iso3888_path`), entering section 1 straight on its axis.
- points: ``[[x_m, y_m], ...]`` from a scenario, polyline.

`Path.project(x, y)` -> (s_m, lateral_deviation_m (left of the path positive), index);
a cursor makes successive look-ups O(1).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

NAMED_PATHS = ("straight", "dlc-120", "iso3888-1")


@dataclass(frozen=True)
class Cone:
    x_m: float
    y_m: float


@dataclass
class Path:
    name: str
    xs: list
    ys: list
    end_x_m: float                    # manoeuvre end: passing this x completes the manoeuvre
    cones: tuple = field(default_factory=tuple)
    description: str = ""

    def __post_init__(self):
        s = [0.0]
        for i in range(1, len(self.xs)):
            s.append(s[-1] + math.hypot(self.xs[i] - self.xs[i - 1], self.ys[i] - self.ys[i - 1]))
        self.ss = s
        self._cursor = 0
        # heading and curvature per vertex (for the driver's feed-forward)
        xs = np.asarray(self.xs, float)
        ys = np.asarray(self.ys, float)
        ss = np.asarray(s)
        if len(xs) >= 3:
            dx = np.gradient(xs, ss)
            dy = np.gradient(ys, ss)
            heading = np.unwrap(np.arctan2(dy, dx))
            kappa = np.gradient(heading, ss)
        else:
            heading = np.full(len(xs), math.atan2(ys[-1] - ys[0], xs[-1] - xs[0]))
            kappa = np.zeros(len(xs))
        self.headings = heading.tolist()
        self.curvatures = kappa.tolist()

    @property
    def length_m(self) -> float:
        return self.ss[-1]

    def reset(self) -> None:
        self._cursor = 0

    def project(self, x: float, y: float):
        """Nearest point on the polyline, searching forward/backward from the cursor.
        Returns (s_m, lateral_deviation_m, segment index); deviation > 0: left of the path."""
        xs, ys = self.xs, self.ys
        n = len(xs) - 1

        def seg(i):
            dx = xs[i + 1] - xs[i]
            dy = ys[i + 1] - ys[i]
            l2 = dx * dx + dy * dy
            t = ((x - xs[i]) * dx + (y - ys[i]) * dy) / l2 if l2 > 0 else 0.0
            t_c = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            px = xs[i] + t_c * dx
            py = ys[i] + t_c * dy
            d2 = (x - px) ** 2 + (y - py) ** 2
            return d2, t, dx, dy, px, py

        i = min(self._cursor, n - 1)
        best = seg(i)
        while i + 1 < n:                 # walk forward while it gets closer
            cand = seg(i + 1)
            if cand[0] <= best[0]:
                i, best = i + 1, cand
            else:
                break
        while i > 0:                     # and backward
            cand = seg(i - 1)
            if cand[0] < best[0]:
                i, best = i - 1, cand
            else:
                break
        self._cursor = i
        d2, t, dx, dy, px, py = best
        l = math.hypot(dx, dy) or 1.0
        cross = (dx * (y - ys[i]) - dy * (x - xs[i])) / l
        s = self.ss[i] + max(0.0, min(1.0, t)) * l
        return s, cross, i

    def point_at(self, s_m: float):
        """(x, y) at arc length s (clamped to the ends, extrapolated straight beyond the end)."""
        ss = self.ss
        if s_m >= ss[-1]:
            dx = self.xs[-1] - self.xs[-2]
            dy = self.ys[-1] - self.ys[-2]
            l = math.hypot(dx, dy) or 1.0
            e = s_m - ss[-1]
            return self.xs[-1] + e * dx / l, self.ys[-1] + e * dy / l
        if s_m <= 0.0:
            return self.xs[0], self.ys[0]
        i = min(self._cursor, len(ss) - 2)
        while i + 1 < len(ss) - 1 and ss[i + 1] < s_m:
            i += 1
        while i > 0 and ss[i] > s_m:
            i -= 1
        f = (s_m - ss[i]) / ((ss[i + 1] - ss[i]) or 1.0)
        return self.xs[i] + f * (self.xs[i + 1] - self.xs[i]), self.ys[i] + f * (self.ys[i + 1] - self.ys[i])

    def heading_curvature_at(self, s_m: float):
        """(heading [rad], curvature [1/m]) at arc length s (linear interpolation)."""
        return _interp(self.ss, self.headings, s_m), _interp(self.ss, self.curvatures, s_m)

    def y_at_x(self, x_m: float) -> float:
        """Path y at a given x (paths here are functions of x)."""
        return _interp(self.xs, self.ys, x_m)


def _interp(xs: list, ys: list, x: float) -> float:
    """np.interp for one scalar on Python lists (bisect; no array conversion)."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x) - 1
    x0, x1 = xs[i], xs[i + 1]
    return ys[i] + (ys[i + 1] - ys[i]) * ((x - x0) / (x1 - x0) if x1 > x0 else 0.0)


def _cos_shift(x, x0, length, y0, y1):
    f = np.clip((x - x0) / length, 0.0, 1.0)
    return y0 + (y1 - y0) * 0.5 * (1.0 - np.cos(np.pi * f))


def straight_path() -> Path:
    xs = [-50.0, 2000.0]
    return Path("straight", xs, [0.0, 0.0], end_x_m=2000.0, description="straight line along x")


def dlc120_path(offset_m: float = 3.5, lead_m: float = 100.0, transition_m: float = 57.0,
                hold_m: float = 40.0, exit_m: float = 50.0) -> Path:
    x = np.arange(-50.0, 1000.0 + 1e-9, 0.5)
    x1 = lead_m
    x2 = x1 + transition_m
    x3 = x2 + hold_m
    y = _cos_shift(x, x1, transition_m, 0.0, offset_m) - _cos_shift(x, x3, transition_m, 0.0, offset_m)
    return Path("dlc-120", x.tolist(), y.tolist(), end_x_m=x3 + transition_m + exit_m,
                description=f"120 km/h double lane change, {offset_m} m over {transition_m} m (~0.6 g)")


ISO_START_X_M = 30.0     # section 1 starts 30 m ahead of the car's start (x = 0): lead-in


def iso3888_sections(width_m: float, offset_m: float = 3.5, start_x_m: float = ISO_START_X_M):
    """(x_start, x_end, lane centre y, lane width) of the lane sections 1, 3, 5, 6."""
    x0 = start_x_m
    return ((x0 + 0.0, x0 + 15.0, 0.0, 1.1 * width_m + 0.25),
            (x0 + 45.0, x0 + 70.0, offset_m, 1.2 * width_m + 0.25),
            (x0 + 95.0, x0 + 110.0, 0.0, 1.3 * width_m + 0.25),
            (x0 + 110.0, x0 + 125.0, 0.0, 1.3 * width_m + 0.25))


def iso3888_gates(width_m: float, offset_m: float = 3.5):
    """(x, lane centre y, lane width) of the cone gates: both ends of every lane section (the
    boundary between sections 5 and 6 is one gate)."""
    out = []
    for xa, xb, yc, lw in iso3888_sections(width_m, offset_m):
        for xg in (xa, xb):
            if not any(abs(g[0] - xg) < 1e-9 for g in out):
                out.append((xg, yc, lw))
    return out


def iso3888_path(width_m: float = 1.85, offset_m: float = 3.5, design_ay_m_s2: float = 0.6 * 9.81,
                 design_speed_m_s: float = 80.0 / 3.6, curvature_rate_per_m2: float = 0.003,
                 front_m: float = 2.25, rear_m: float = 2.53) -> Path:
    """The max-clearance line through the gates for a design lateral acceleration.

    LP over y on a 1 m grid: maximise the smallest clearance c left to the cones, and with a
    lower weight the clearance at every gate, for the car's body (width w, front_m ahead of and
    rear_m behind the CG, along the path tangent) at every CG position that spans a gate,
    subject to |d2y/dx2| <= design_ay / design_speed^2 (0.6 g
    at 80 km/h) and |d3y/dx3| <= curvature_rate (a steering rate a driver manages), straight on
    the lane axis before section 1 and after section 6. A line that uses every centimetre of the
    lanes (minimum curvature) leaves a following driver no room for its tracking error; this
    one centres the car in the gates as far as the curvature budget allows."""
    from scipy.optimize import linprog

    dx = 1.0
    x0 = ISO_START_X_M
    x = np.arange(-40.0, x0 + 170.0 + 1e-9, dx)
    n = len(x)
    k_max = design_ay_m_s2 / design_speed_m_s ** 2
    gates = iso3888_gates(width_m, offset_m)
    ng = len(gates)
    nv = n + 1 + ng                                # y_0..y_n-1, smallest clearance c, c_g per gate
    rows, rhs = [], []
    bounds = [(None, None)] * n + [(0.0, None)] * (1 + ng)
    for g, (xg, yc, lw) in enumerate(gates):
        room = 0.5 * (lw - width_m)                # free lateral room per side for the body
        # every CG position whose body spans the gate: the car's centreline at the gate is
        # y_i + (xg - x_i) y'_i (a rigid body along the path tangent), linear in y
        for i in np.nonzero((x >= xg - front_m - 1e-9) & (x <= xg + rear_m + 1e-9))[0]:
            arm = (xg - x[i]) / (2.0 * dx)
            for sign in (1.0, -1.0):               # sign (y_gate - yc) + c_g <= room
                r = np.zeros(nv)
                r[i] = sign
                r[i + 1] += sign * arm
                r[i - 1] -= sign * arm
                r[n + 1 + g] = 1.0
                rows.append(r)
                rhs.append(room + sign * yc)
        r = np.zeros(nv)                           # c <= c_g
        r[n] = 1.0
        r[n + 1 + g] = -1.0
        rows.append(r)
        rhs.append(0.0)
    for i in range(n):
        if x[i] <= x0 or x[i] >= x0 + 135.0:       # straight on the axis before/after
            bounds[i] = (0.0, 0.0)
    for i in range(1, n - 1):
        for sign in (1.0, -1.0):
            r = np.zeros(nv)
            r[i - 1], r[i], r[i + 1] = sign, -2.0 * sign, sign
            rows.append(r)
            rhs.append(k_max * dx * dx)
    for i in range(1, n - 2):
        for sign in (1.0, -1.0):
            r = np.zeros(nv)
            r[i - 1], r[i], r[i + 1], r[i + 2] = -sign, 3.0 * sign, -3.0 * sign, sign
            rows.append(r)
            rhs.append(curvature_rate_per_m2 * dx ** 3)
    c = np.zeros(nv)
    c[n] = -10.0 * ng                              # maximise the smallest clearance first,
    c[n + 1:] = -1.0                               # then the clearance at every gate
    res = linprog(c, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=bounds, method="highs")
    if not res.success:
        raise ValueError(f"iso3888-1 path: no line through the gates at {design_ay_m_s2 / 9.81:.2f} g "
                         f"({res.message})")
    ys = res.x[:n]
    clearance = float(res.x[n])
    xf = np.arange(-40.0, 1000.0 + 1e-9, 0.5)
    yf = np.interp(xf, x, ys)
    cones = []
    for xg, yc, lw in iso3888_gates(width_m, offset_m):
        for side in (1.0, -1.0):
            cones.append(Cone(float(xg), float(yc + side * 0.5 * lw)))
    path = Path("iso3888-1", xf.tolist(), yf.tolist(), end_x_m=x0 + 125.0, cones=tuple(cones),
                description=f"ISO 3888-1 double lane change, offset {offset_m} m, cones for w = {width_m} m, "
                            f"line with {clearance:.2f} m clearance at {design_ay_m_s2 / 9.81:.2f} g")
    path.clearance_m = clearance
    return path


def points_path(points, name: str = "points") -> Path:
    pts = [(float(a), float(b)) for a, b in points]
    xs = [pt[0] for pt in pts]
    ys = [pt[1] for pt in pts]
    return Path(name, xs, ys, end_x_m=xs[-1], description=f"polyline of {len(pts)} points")


def make_path(name: str | None = None, points=None, width_m: float = 1.85, front_m: float = 2.25,
              rear_m: float = 2.53) -> Path:
    """A named path or a polyline; ValueError for an unknown name."""
    if points is not None:
        return points_path(points)
    if name == "straight":
        return straight_path()
    if name == "dlc-120":
        return dlc120_path()
    if name == "iso3888-1":
        return iso3888_path(width_m, front_m=front_m, rear_m=rear_m)
    raise ValueError(f"unknown path {name!r} (expected one of {', '.join(NAMED_PATHS)} or points)")


def path_curvature_max(path: Path, x_from: float = -1e9, x_to: float = 1e9) -> float:
    """Largest |y''| / (1 + y'^2)^1.5 of the polyline between x_from and x_to [1/m]."""
    x = np.asarray(path.xs)
    y = np.asarray(path.ys)
    d1 = np.gradient(y, x)
    d2 = np.gradient(d1, x)
    k = np.abs(d2) / (1 + d1 ** 2) ** 1.5
    sel = (x >= x_from) & (x <= x_to)
    return float(k[sel].max())


def cone_hits(cones, x_m: float, y_m: float, yaw_rad: float, front_m: float, rear_m: float, half_width_m: float):
    """Indices of the cones inside the car's rectangle (front_m ahead of the CG, rear_m behind)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    hit = []
    for i, cone in enumerate(cones):
        ex = cone.x_m - x_m
        ey = cone.y_m - y_m
        lx = c * ex + s * ey
        if -rear_m <= lx <= front_m:
            ly = -s * ex + c * ey
            if -half_width_m <= ly <= half_width_m:
                hit.append(i)
    return hit
