"""Road geometry: the reference line of a :class:`~roads.profile.CurvatureProfile` in the plane.

The reference line starts at ``(x0, y0)`` with heading ``heading0`` (rad, counter-clockwise from the
x axis) and follows ``heading(s) = heading0 + integral_0^s kappa``. Positions are the integrals of
``(cos heading, sin heading)``; inside a profile segment the heading is a quadratic in ``s``, so
the integrals are Fresnel-type and are evaluated by Gauss-Legendre quadrature:

* at construction, each segment is cut into cells on which the heading turns by at most
  :data:`MAX_CELL_TURN` rad and which are at most :data:`MAX_CELL_LENGTH` m long; the position at
  every cell boundary is integrated exactly (8-node Gauss-Legendre per cell, error far below
  1e-12 m per cell) and kept in a table;
* ``position(s)`` integrates from the table point just before ``s`` (same segment) with a
  5-node rule (error about 1e-20 m on a cell of that size).

Measured against closed forms (circle, Fresnel clothoid): about 1e-13 m.

Past both ends the road continues straight along the end headings. Lateral offsets are measured
along the left normal ``(-sin heading, cos heading)``: positive to the left of the direction of
travel.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any

import numpy as np
from prevlane.roads._checks import finite_float, positive_float, positive_int
from prevlane.roads.errors import RoadParameterError
from prevlane.roads.profile import CurvatureProfile

__all__ = ["MAX_CELL_LENGTH", "MAX_CELL_TURN", "Road"]

#: Largest heading change (rad) across one cell of the position table.
MAX_CELL_TURN = 0.02
#: Largest length (m) of one cell of the position table.
MAX_CELL_LENGTH = 2.0

# Gauss-Legendre rules: 8 nodes for the table (built once), 5 for evaluations inside a cell. On a
# cell the heading turns by at most MAX_CELL_TURN, and the n-node error scales like
# (turn)^(2n) / (2n)!: about 1e-20 m per cell with 5 nodes.
_GL_TABLE = np.polynomial.legendre.leggauss(8)
_GL_EVAL = np.polynomial.legendre.leggauss(5)
_GL_PAIRS = tuple(zip(_GL_EVAL[0].tolist(), _GL_EVAL[1].tolist(), strict=True))
_NEWTON_MAX_ITER = 40
_NEWTON_TOL = 1e-10  # m: stop when the Newton step is below this
_NEWTON_MAX_TURN = 0.25  # rad: a Newton step may turn the tangent by at most this much
_CHUNK = 1_000_000  # table cells x query points handled at once by the global search


_SCALARS = (float, int, np.floating, np.integer)


def _out(array: np.ndarray) -> Any:
    return array[()] if array.ndim == 0 else array


@dataclass(frozen=True)
class Road:
    """A road: reference line from a curvature profile, a start pose and lanes.

    Parameters
    ----------
    profile:
        Curvature of the reference line, :class:`~roads.profile.CurvatureProfile`.
    x0, y0:
        Start of the reference line (m).
    heading0:
        Heading at the start (rad, counter-clockwise from the x axis).
    lane_width:
        Width of one lane (m), > 0.
    n_lanes:
        Number of lanes, >= 1. The reference line is the centre line of lane 0; lane ``i`` has its
        centre at lateral offset ``i * lane_width`` (further lanes are added to the left).
    name:
        Optional label (for example the generator and seed), kept through file round trips.

    Arc length ``s`` (m) may be negative or beyond :attr:`length`: the road continues straight.
    """

    profile: CurvatureProfile
    x0: float = 0.0
    y0: float = 0.0
    heading0: float = 0.0
    lane_width: float = 3.5
    n_lanes: int = 1
    name: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.profile, CurvatureProfile):
            raise RoadParameterError(
                f"profile must be a CurvatureProfile, got {type(self.profile).__name__}",
                field="profile",
            )
        object.__setattr__(self, "x0", finite_float("x0", self.x0))
        object.__setattr__(self, "y0", finite_float("y0", self.y0))
        object.__setattr__(self, "heading0", finite_float("heading0", self.heading0))
        object.__setattr__(self, "lane_width", positive_float("lane_width", self.lane_width))
        object.__setattr__(self, "n_lanes", positive_int("n_lanes", self.n_lanes))
        if self.name is not None and not isinstance(self.name, str):
            raise RoadParameterError(
                f"name must be a string or None, got {type(self.name).__name__}",
                field="name",
            )
        # Derived cache (not a dataclass field: excluded from eq, hash, repr and asdict).
        object.__setattr__(self, "_table", self._build_table())

    # -- construction of the position table ---------------------------------------------------

    def _build_table(self) -> dict[str, np.ndarray]:
        prof = self.profile
        knots, kappa = prof.s, prof.kappa
        lengths = np.diff(knots)
        turn = np.maximum(np.abs(kappa[:-1]), np.abs(kappa[1:])) * lengths
        cells = np.maximum.reduce(
            [
                np.ones_like(lengths, dtype=int),
                np.ceil(turn / MAX_CELL_TURN).astype(int),
                np.ceil(lengths / MAX_CELL_LENGTH).astype(int),
            ]
        )
        starts, seg = [], []
        for i, n in enumerate(cells):
            starts.append(knots[i] + lengths[i] * (np.arange(n) / n))
            seg.append(np.full(n, i))
        ts = np.concatenate([*starts, knots[-1:]])
        tseg = np.concatenate([*seg, [prof.n_segments - 1]])
        a, b = ts[:-1], ts[1:]
        dx, dy = self._integrate(a, b, tseg[:-1], _GL_TABLE)
        tx = self.x0 + np.concatenate(([0.0], np.cumsum(dx)))
        ty = self.y0 + np.concatenate(([0.0], np.cumsum(dy)))
        th = self.heading(ts)
        table = {"s": ts, "seg": tseg, "x": tx, "y": ty, "heading": th}
        for array in table.values():
            array.setflags(write=False)
        # Plain-Python copies for the scalar fast path (numpy call overhead dominates there).
        object.__setattr__(
            self,
            "_lists",
            (
                ts.tolist(),
                tseg.tolist(),
                tx.tolist(),
                ty.tolist(),
                list(
                    zip(
                        prof.s[:-1].tolist(),
                        prof.kappa[:-1].tolist(),
                        prof.curvature_rate.tolist(),
                        (self.heading0 + prof.knot_heading_change[:-1]).tolist(),
                        strict=True,
                    )
                ),
            ),
        )
        return table

    def _heading_in_segment(self, u: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """Heading (rad) at ``u`` (m) using the quadratic of segment ``seg`` (broadcast)."""
        prof = self.profile
        d = u - prof.s[seg]
        return (
            self.heading0
            + prof.knot_heading_change[seg]
            + d * (prof.kappa[seg] + 0.5 * prof.curvature_rate[seg] * d)
        )

    def _integrate(
        self, a: np.ndarray, b: np.ndarray, seg: np.ndarray, rule: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``integral_a^b (cos, sin)(heading)``, ``[a, b]`` inside segment ``seg``; shape of a."""
        half = 0.5 * (b - a)
        nodes, weights = rule
        u = (a + half)[..., None] + half[..., None] * nodes
        th = self._heading_in_segment(u, seg[..., None])
        return half * (np.cos(th) @ weights), half * (np.sin(th) @ weights)

    # -- basic quantities ---------------------------------------------------------------------

    @property
    def length(self) -> float:
        """Length of the reference line described by the profile (m)."""
        return self.profile.length

    @property
    def end_pose(self) -> tuple[float, float, float]:
        """``(x, y, heading)`` at ``s = length`` (m, m, rad)."""
        t = self._table  # type: ignore[attr-defined]
        return float(t["x"][-1]), float(t["y"][-1]), float(t["heading"][-1])

    def lane_offset(self, lane: int) -> float:
        """Lateral offset (m) of the centre line of ``lane`` (0 .. n_lanes-1) from the reference."""
        if isinstance(lane, bool) or not isinstance(lane, int | np.integer):
            raise RoadParameterError(f"lane must be an integer, got {lane!r}", field="lane")
        if not 0 <= lane < self.n_lanes:
            raise RoadParameterError(
                f"lane must be in 0..{self.n_lanes - 1} (the road has {self.n_lanes} lane(s)), "
                f"got {lane}",
                field="lane",
            )
        return lane * self.lane_width

    @property
    def edge_offsets(self) -> tuple[float, float]:
        """Lateral offsets (m) of the right and left road edges: ``(-w/2, (n_lanes - 1/2) w)``."""
        return -0.5 * self.lane_width, (self.n_lanes - 0.5) * self.lane_width

    def curvature(self, s: Any) -> Any:
        """Curvature (1/m) at ``s`` (m), any shape; 0 past both ends."""
        return self.profile.curvature(s)

    def heading(self, s: Any) -> Any:
        """Exact heading (rad) at ``s`` (m), any shape; constant past both ends."""
        return self.heading0 + self.profile.heading_change(s)

    # -- positions ----------------------------------------------------------------------------

    def _frame(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, heading, kappa)`` of the reference line at ``s`` (float array, any shape).

        Branch free: ``s`` is clipped into ``[0, length]``, evaluated from the table point just
        before it (same segment), and the clipped-off part is added along the end tangent.
        """
        t = self._table  # type: ignore[attr-defined]
        prof = self.profile
        ts = t["s"]
        q = np.clip(s, 0.0, ts[-1])
        j = np.minimum(np.searchsorted(ts, q, side="right") - 1, ts.size - 2)
        seg = t["seg"][j]
        dx, dy = self._integrate(ts[j], q, seg, _GL_EVAL)
        d = q - prof.s[seg]
        heading = (
            self.heading0
            + prof.knot_heading_change[seg]
            + d * (prof.kappa[seg] + 0.5 * prof.curvature_rate[seg] * d)
        )
        kappa = prof.kappa[seg] + prof.curvature_rate[seg] * d
        beyond = s - q
        x = t["x"][j] + dx + beyond * np.cos(heading)
        y = t["y"][j] + dy + beyond * np.sin(heading)
        return x, y, heading, np.where(beyond == 0.0, kappa, 0.0)

    def _frame_scalar(self, s: float) -> tuple[float, float, float, float]:
        """Pure-Python :meth:`_frame` for one float ``s``."""
        ts, tseg, tx, ty, segs = self._lists  # type: ignore[attr-defined]
        q = min(max(s, 0.0), ts[-1])
        j = min(bisect_right(ts, q) - 1, len(ts) - 2)
        s_i, k_i, c_i, base = segs[tseg[j]]
        a = ts[j]
        half = 0.5 * (q - a)
        mid = a + half - s_i
        sx = sy = 0.0
        for node, weight in _GL_PAIRS:
            d = mid + half * node
            th = base + d * (k_i + 0.5 * c_i * d)
            sx += weight * math.cos(th)
            sy += weight * math.sin(th)
        d = q - s_i
        heading = base + d * (k_i + 0.5 * c_i * d)
        beyond = s - q
        x = tx[j] + half * sx + beyond * math.cos(heading)
        y = ty[j] + half * sy + beyond * math.sin(heading)
        return x, y, heading, (k_i + c_i * d) if beyond == 0.0 else 0.0

    def position(self, s: Any, lateral: Any = 0.0) -> tuple[Any, Any]:
        """Point at arc length ``s`` (m) and ``lateral`` offset (m, positive to the left).

        ``s`` and ``lateral`` broadcast together; returns ``(x, y)`` (m) of the broadcast shape
        (floats for scalar input).
        """
        if isinstance(s, _SCALARS) and isinstance(lateral, _SCALARS):
            x, y, th, _ = self._frame_scalar(float(s))
            lat = float(lateral)
            return x - lat * math.sin(th), y + lat * math.cos(th)
        s_arr, lat = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(lateral, float))
        x, y, th, _ = self._frame(s_arr)
        if np.any(lat != 0.0):
            x = x - lat * np.sin(th)
            y = y + lat * np.cos(th)
        return _out(x), _out(y)

    def pose(self, s: Any) -> tuple[Any, Any, Any]:
        """``(x, y, heading)`` (m, m, rad) of the reference line at ``s`` (m), any shape."""
        x, y = self.position(s)
        return x, y, self.heading(s)

    # -- projection ---------------------------------------------------------------------------

    def project(self, x: Any, y: Any, s_hint: Any = None) -> tuple[Any, Any]:
        """Foot point of ``(x, y)`` (m) on the reference line: returns ``(s, lateral)`` (m, m).

        ``s`` solves the tangency condition ``(p - position(s)) . tangent(s) = 0``; ``lateral`` is
        the signed distance along the left normal, so ``position(s, lateral) == (x, y)``. ``s`` may
        lie on the straight continuations (``s < 0`` or ``s > length``).

        With ``s_hint`` (m; for example the previous ``s`` of a tracked vehicle) the foot point is
        found by a local Newton iteration from the hint: it is the foot point reached along the
        road from the hint, which is what tracking needs on roads that come back near themselves.
        Without a hint (or where the local iteration fails) the nearest chord of the position
        table is searched globally and refined by Newton: the result is the nearest foot point,
        up to ties closer than the chord sagitta (below 1e-2 m).

        ``x``, ``y`` and ``s_hint`` broadcast together; the outputs have the broadcast shape.
        The result is unique while ``|lateral|`` is smaller than the local radius of curvature
        (on the inside of a curve) and no other part of the road is closer.
        """
        if isinstance(x, _SCALARS) and isinstance(y, _SCALARS):
            if s_hint is None:
                start = float(self._nearest_chord(np.array([float(x)]), np.array([float(y)]))[0])
            elif isinstance(s_hint, _SCALARS):
                start = float(s_hint)
            else:
                start = math.nan
            result = self._project_scalar(float(x), float(y), start)
            if result is not None:
                return result
        arrays = [np.asarray(x, dtype=float), np.asarray(y, dtype=float)]
        if s_hint is not None:
            arrays.append(np.asarray(s_hint, dtype=float))
        arrays = np.broadcast_arrays(*arrays)
        shape = arrays[0].shape
        px, py = arrays[0].ravel(), arrays[1].ravel()
        if s_hint is None:
            s, _ = self._global(px, py)
        else:
            s, ok = self._newton(px, py, arrays[2].ravel().copy())
            if not np.all(ok):
                bad = ~ok
                s[bad], _ = self._global(px[bad], py[bad])
        lat = self._lateral(px, py, s)
        return _out(s.reshape(shape)), _out(lat.reshape(shape))

    def _project_scalar(self, px: float, py: float, s: float) -> tuple[float, float] | None:
        """Scalar Newton from the hint; ``None`` if it does not converge (caller goes global)."""
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(s)):
            return None
        for _ in range(_NEWTON_MAX_ITER):
            cx, cy, th, k = self._frame_scalar(s)
            c, sn = math.cos(th), math.sin(th)
            dx, dy = px - cx, py - cy
            along = dx * c + dy * sn
            lat = -dx * sn + dy * c
            denom = 1.0 - k * lat
            step = along / denom if denom > 0.05 else along
            if k != 0.0:
                limit = _NEWTON_MAX_TURN / abs(k)
                step = min(max(step, -limit), limit)
            s += step
            if abs(step) <= _NEWTON_TOL:
                cx, cy, th, _ = self._frame_scalar(s)
                return s, -(px - cx) * math.sin(th) + (py - cy) * math.cos(th)
        return None

    def _lateral(self, px: np.ndarray, py: np.ndarray, s: np.ndarray) -> np.ndarray:
        cx, cy, th, _ = self._frame(s)
        return -(px - cx) * np.sin(th) + (py - cy) * np.cos(th)

    def _newton(
        self, px: np.ndarray, py: np.ndarray, s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Newton on ``f(s) = (p - c(s)) . t(s)``, ``f'(s) = -(1 - kappa lateral)``, from ``s``."""
        converged = np.zeros(s.shape, dtype=bool)
        active = np.flatnonzero(np.isfinite(s) & np.isfinite(px) & np.isfinite(py))
        for _ in range(_NEWTON_MAX_ITER):
            if active.size == 0:
                break
            si = s[active]
            cx, cy, th, k = self._frame(si)
            c, sn = np.cos(th), np.sin(th)
            dx, dy = px[active] - cx, py[active] - cy
            along = dx * c + dy * sn
            lat = -dx * sn + dy * c
            denom = 1.0 - k * lat
            # Near or past the centre of curvature the distance is not convex: gradient step.
            step = np.where(denom > 0.05, along / np.maximum(denom, 0.05), along)
            limit = _NEWTON_MAX_TURN / np.maximum(np.abs(k), 1e-300)
            step = np.clip(step, -limit, limit)
            s[active] = si + step
            done = np.abs(step) <= _NEWTON_TOL
            converged[active[done]] = True
            active = active[~done]
        return s, converged

    def _global(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest chord of the table (and the two end rays), then Newton."""
        s_init = self._nearest_chord(px, py)
        s, ok = self._newton(px, py, s_init.copy())
        # Keep the chord estimate where Newton failed (points near a centre of curvature).
        if not np.all(ok):
            s[~ok] = s_init[~ok]
        return s, ok

    def _nearest_chord(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Arc length of the nearest point on the table polyline or on the end rays; shape of px."""
        t = self._table  # type: ignore[attr-defined]
        ts, tx, ty = t["s"], t["x"], t["y"]
        ax, ay = tx[:-1], ty[:-1]
        ex, ey = tx[1:] - ax, ty[1:] - ay
        len2 = ex * ex + ey * ey
        s0 = np.empty_like(px)
        chunk = max(1, _CHUNK // ax.size)
        for lo in range(0, px.size, chunk):
            qx, qy = px[lo : lo + chunk, None], py[lo : lo + chunk, None]
            u = np.clip(((qx - ax) * ex + (qy - ay) * ey) / len2, 0.0, 1.0)
            d2 = (qx - ax - u * ex) ** 2 + (qy - ay - u * ey) ** 2
            j = np.argmin(d2, axis=1)
            rows = np.arange(j.size)
            best = d2[rows, j]
            cand = ts[j] + u[rows, j] * (ts[j + 1] - ts[j])
            # The straight continuations before the start and past the end.
            for s_end, x_end, y_end, h_end, sign in (
                (0.0, tx[0], ty[0], t["heading"][0], -1.0),
                (ts[-1], tx[-1], ty[-1], t["heading"][-1], 1.0),
            ):
                c, sn = np.cos(h_end), np.sin(h_end)
                rx, ry = qx[:, 0] - x_end, qy[:, 0] - y_end
                along = rx * c + ry * sn
                ray_d2 = (rx * sn - ry * c) ** 2
                use = (sign * along > 0.0) & (ray_d2 < best)
                cand[use] = s_end + along[use]
                best[use] = ray_d2[use]
            s0[lo : lo + chunk] = cand
        return s0
