"""The plan of the limited-preview Prev-CBF for one preview grid: everything about the
per-step evaluation that does not depend on the state (``docs/limited_preview.md`` sections 2,
5 and 6).

A plan holds the prediction knots from ``tau_d`` to ``S``, the chunked matrices that map
``[state; inputs in flight; preview samples]`` to the centre output and its first two
derivatives at the knots, the constant rows of the held input, of the braking input and of the
centre beyond the window, the radius ``R`` (:mod:`prevlane._limited_response`) laid out the
same way, each cell's Taylor polynomials and the tail rows (:mod:`prevlane._limited_tail`).
Plans are shared in the process by barriers with the same parameters (:data:`SHARED_PLANS`).
The per-step evaluation on a plan is :mod:`prevlane._limited_step` (pure Python, the reference)
and :mod:`prevlane._limited_kernel` (compiled).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy.linalg import expm

from prevlane.errors import ConfigurationError
from prevlane.prediction import MAX_NORM_STEP, _taylor_order, augmented_matrix
from prevlane.preview import PreviewGrid

if TYPE_CHECKING:
    from prevlane._limited_response import _AbsResponse
    from prevlane._limited_tail import _Modes
    from prevlane.limited import LimitedPreviewCBF

#: Knots closer than this (relative to the horizon) are merged.
KNOT_RTOL = 1e-11
#: Preview cells per chunk of the per-step product: a knot's centre output depends on the
#: samples before it only, so the product runs chunk by chunk from the state at each start.
#: Long chunks suit numpy (few products, each over whole rows, zeros included).
CHUNK_SAMPLES = 50
#: Preview cells per chunk of a plan evaluated by the compiled kernel, which multiplies only
#: the entries a sample reaches: a chunk of ``c`` cells costs about ``5 c (n + c / 2)``
#: products (``n`` states), so short chunks cost less per cell.
KERNEL_CHUNK_SAMPLES = 10


def _merge(knots: np.ndarray, tol: float) -> np.ndarray:
    """Sorted knots with those closer than ``tol`` to the previous one dropped."""
    knots = np.sort(knots)
    keep = [float(knots[0])]
    for k in knots[1:].tolist():
        if k - keep[-1] > tol:
            keep.append(k)
    return np.array(keep)


class _Chunk(NamedTuple):
    """A run of internal cells computed from the state at its start: ``matrix`` maps ``[state
    at its start; inputs in flight; its preview samples]`` to its rows (the layout's five rows
    over ``count`` cells from ``first``, type by type) and the state at its end;
    ``samples`` is the slice of the flattened preview samples it reads."""

    matrix: np.ndarray
    sample_start: int
    sample_stop: int
    first: int
    count: int


class _Plan:
    """Everything about one preview grid that does not depend on the state (cached per grid).

    Knots ``sigma_k`` from ``tau_d`` to ``S``; ``cells`` = their number minus one. The chunks'
    matrices give, from ``[x; inputs in flight; preview samples]``, the centre output with zero
    candidate input and no braking: ``y`` at the knots and ``y'``, ``y''`` at each cell's start
    (right limit) and end (left limit), and the state at ``S``. The candidate input, the
    braking input of the upper bound and the centre beyond the window add the constant rows
    ``b u``, ``m`` and ``c``; ``R`` and its derivatives are laid out the same way. Layout
    ``(5, cells + 1)``: 0 ``y`` at the knots, 1 ``y'`` start, 2 ``y'`` end, 3 ``y''`` start,
    4 ``y''`` end (rows 1-4 padded with a 0 at index ``cells``). Per cell, the polynomial of the
    centre output (``taylor_core``, on its chunk's variables) and of the constant parts.
    ``chunk_samples``: preview cells per chunk (:data:`CHUNK_SAMPLES` for the pure-Python
    evaluation, :data:`KERNEL_CHUNK_SAMPLES` for the compiled one; the same numbers to rounding).
    """

    def __init__(
        self, barrier: LimitedPreviewCBF, grid: PreviewGrid, chunk_samples: int = CHUNK_SAMPLES
    ) -> None:
        system = barrier.system
        A, B, Bd, C = system.A, system.B, system.Bd, system.C[0]
        n, nd = system.n_states, system.n_disturbances
        tau, q = barrier.period, barrier._q
        theta = grid.times
        Tp = float(theta[-1])
        e0, e1, dr = barrier._e0, barrier._e1, barrier._d_radius
        worst = e0 + e1 * Tp
        if np.any(worst > dr * (1.0 + 1e-12)):
            j = int(np.argmax(worst - dr))
            raise ConfigurationError(
                f"preview_error e0 + e1 T_p = {worst[j]:g} at the preview horizon T_p = {Tp:g} s "
                f"exceeds the half-width {dr[j]:g} of disturbance_bounds: the error band must "
                f"lie within the disturbance bound (shorten the preview or lower the error)",
                field="preview_error",
            )
        self.grid = grid
        #: the compiled per-step evaluation of this plan (``prevlane._limited_kernel``), built
        #: at its first use
        self.kernel = None
        hold_start, hold_end = q * tau, (q + 1) * tau
        S = max(Tp, hold_end) + barrier.tail_horizon
        response = barrier._response_for(S)
        zeros = response.all_zeros()
        zeros = zeros[zeros < S]
        span = max(1.0, S)
        knots = np.concatenate(
            [theta, np.arange(q + 2) * tau, [S], zeros, Tp + zeros[Tp + zeros < S]]
        )
        knots = _merge(knots[knots <= S + KNOT_RTOL * span], KNOT_RTOL * span)
        knots[-1] = S
        norm_a = float(np.linalg.norm(A, 2))
        pieces = [knots[:1]]
        for a, b in zip(knots[:-1].tolist(), knots[1:].tolist(), strict=True):
            parts = max(1, math.ceil(norm_a * (b - a) / MAX_NORM_STEP - 1e-12))
            pieces.append(a + (b - a) * np.arange(1, parts + 1) / parts)
        knots = np.concatenate(pieces)
        knots[-1] = S
        k0 = int(np.argmin(np.abs(knots - hold_start)))
        k1 = int(np.argmin(np.abs(knots - hold_end)))
        self.knots = knots[k0:].copy()
        self.lengths = np.diff(self.knots)
        self.cells = self.lengths.size
        self.after_start = k1 - k0
        self.S, self.Tp = S, Tp
        M_aug = augmented_matrix(system)
        J = _taylor_order(M_aug, float(np.max(np.diff(knots))))
        self.order = J
        ub = float(barrier.braking_input[0])
        taylor_rows = [np.zeros(M_aug.shape[0])]
        taylor_rows[0][:n] = C
        for j in range(1, J + 1):
            taylor_rows.append(taylor_rows[-1] @ M_aug / j)
        taylor_rows = np.array(taylor_rows)
        CA = system.CA[0]
        CA2, CAB, CABd, CBd = CA @ A, float(CA @ B[:, 0]), CA @ Bd, C @ Bd
        steps: dict[float, np.ndarray] = {}
        N1 = theta.size
        # the preview cell of each internal cell (-1 beyond the window) and the chunks: runs of
        # cells that start at every chunk_samples-th preview sample, at T_p and at the end
        mids = 0.5 * (knots[:-1] + knots[1:])
        preview_cell = np.where(
            mids < Tp, np.minimum(np.searchsorted(theta, mids, side="right") - 1, N1 - 2), -1
        )
        chunk_edges = set(np.flatnonzero(np.diff(preview_cell // chunk_samples) != 0) + 1)
        chunk_edges |= {0, int(np.count_nonzero(preview_cell >= 0)), knots.size - 1}
        chunk_edges = sorted(chunk_edges)
        # columns of a chunk: its start state | in flight | its preview samples | then the
        # constants u, brake (upper bound), centre beyond (carried from chunk to chunk)
        n_const = 2 + nd
        rows_const = np.zeros((5, self.cells + 1, n_const))
        taylor_const = np.zeros((self.cells, J + 1, n_const))
        self.chunks: list[_Chunk] = []
        self.taylor_core: list[np.ndarray] = [np.zeros(0)] * self.cells
        self.chunk_of = np.zeros(self.cells, dtype=int)
        x_const = np.zeros((n, n_const))
        for first, last in zip(chunk_edges[:-1], chunk_edges[1:], strict=True):
            cells_here = preview_cell[first:last]
            inside = cells_here[cells_here >= 0]
            s0, s1 = (int(inside.min()), int(inside.max()) + 2) if inside.size else (0, 0)
            local = n + q + (s1 - s0) * nd
            w = local + n_const
            col_u, col_brake, col_dc = local, local + 1, local + 2
            x_sym = np.zeros((n, w))
            x_sym[:, :n] = np.eye(n)
            x_sym[:, local:] = x_const
            k_first = max(first - k0, 0)
            count = max(last - k0, 0) - k_first
            chunk_rows = np.zeros((5, count, local))
            for c in range(first, last):
                lo, hi = float(knots[c]), float(knots[c + 1])
                h = hi - lo
                u_sym = np.zeros((1, w))
                period_index = int(mids[c] // tau)
                if period_index < q:
                    u_sym[0, n + period_index] = 1.0
                elif period_index == q:
                    u_sym[0, col_u] = 1.0
                else:
                    u_sym[0, col_brake] = ub
                d_start, d_end, slope = (np.zeros((nd, w)) for _ in range(3))
                i = int(preview_cell[c])
                if i >= 0:
                    width = theta[i + 1] - theta[i]
                    for j in range(nd):
                        a_col = n + q + (i - s0) * nd + j
                        b_col = a_col + nd
                        for d_sym, sigma in ((d_start, lo), (d_end, hi)):
                            lam = (sigma - theta[i]) / width
                            d_sym[j, a_col] += 1.0 - lam
                            d_sym[j, b_col] += lam
                        slope[j, a_col] -= 1.0 / width
                        slope[j, b_col] += 1.0 / width
                else:
                    d_start[:, col_dc:] = d_end[:, col_dc:] = np.eye(nd)
                z_aug = np.vstack([x_sym, u_sym, d_start, slope])
                step = steps.get(h)
                if step is None:
                    step = steps[h] = expm(M_aug * h)[:n, :]
                x_end = step @ z_aug
                k = c - k0
                if k >= 0:
                    cell_rows = (
                        C @ x_sym,
                        CA @ x_sym + CBd @ d_start,
                        CA @ x_end + CBd @ d_end,
                        CA2 @ x_sym + CAB * u_sym[0] + CABd @ d_start + CBd @ slope,
                        CA2 @ x_end + CAB * u_sym[0] + CABd @ d_end + CBd @ slope,
                    )
                    for t, row in enumerate(cell_rows):
                        chunk_rows[t, k - k_first] = row[:local]
                        rows_const[t, k] = row[local:]
                    taylor = taylor_rows @ z_aug
                    padded = np.zeros((J + 3, local))
                    padded[: J + 1] = taylor[:, :local]
                    self.taylor_core[k] = padded
                    taylor_const[k] = taylor[:, local:]
                    self.chunk_of[k] = len(self.chunks)
                x_sym = x_end
            x_const = x_sym[:, local:]
            matrix = np.vstack([chunk_rows.reshape(5 * count, local), x_sym[:, :local]])
            self.chunks.append(
                _Chunk(np.ascontiguousarray(matrix), s0 * nd, s1 * nd, k_first, count)
            )
        rows_const[0, self.cells] = C @ x_const
        dc = barrier._d_centre
        self.layout = (5, self.cells + 1)
        self.b = rows_const[:, :, 0].copy()
        self.m = rows_const[:, :, 1].copy()
        self.c = rows_const[:, :, 2:] @ dc
        x_b, x_m, x_c = x_const[:, 0], x_const[:, 1], x_const[:, 2:] @ dc
        self._build_r(barrier, response, J)
        # per cell polynomials (J + 3 coefficients) of the constant parts:
        # V_i = s (y_core + c + b u) + m + R, and with u the braking input for the barrier now
        width = J + 3
        t_const = np.zeros((self.cells, width, n_const))
        t_const[:, : J + 1] = taylor_const
        t_b = t_const[:, :, 0]
        t_c = t_const[:, :, 2:] @ dc
        t_after = t_const[:, :, 1] + self.t_r
        self.signs = (1.0, -1.0)
        signs = np.array(self.signs)
        self.signs2, self.signs3 = signs[:, None], signs[:, None, None]
        self.t_b = signs[:, None, None] * t_b
        self.t_after = signs[:, None, None] * t_c + t_after
        self.t_now = self.t_after + ub * t_b
        self.k_after = self.m + self.r
        self.k_now = self.k_after + ub * self.b
        self.ub = ub
        #: each bound's braking input (1,), read-only (shared by the evaluations)
        self.brakes = (np.array((ub,)), np.array((-ub,)))
        for brake in self.brakes:
            brake.setflags(write=False)
        # knot conditions after the hold: a_i + s b u <= top_i
        slope = signs[:, None] * self.b[0, self.after_start :]
        self.rising, self.falling = slope > 0.0, slope < 0.0
        self.any_falling = bool(self.falling.any())
        flat = ~(self.rising | self.falling)
        self.flat_knots = flat if flat.any() else None
        with np.errstate(divide="ignore"):
            self.inv_slope = np.where(flat, 0.0, 1.0 / np.where(flat, 1.0, slope))
        self.c_row, self.ca_row, self.cbd_row = C.copy(), CA.copy(), CBd.copy()
        # the tail beyond S: P-coordinates of the Hurwitz modes' distance from steady state
        modes = barrier._modes
        w_brake = B[:, 0] * ub  # the upper bound's braking input as a constant input
        w_centre = Bd @ dc
        self.tail_gain = modes.to_p  # applied to x(S) of the core columns
        self.tail_shift = modes.to_p @ x_c - modes.steady_p @ w_centre
        self.tail_beta = modes.to_p @ x_b
        self.tail_gamma = modes.to_p @ x_m - modes.steady_p @ w_brake
        beta, gamma = self.tail_beta, self.tail_gamma
        self.tail_products = (float(beta @ beta), float(gamma @ gamma), float(beta @ gamma))
        r_bar = self._tail_r_bar(barrier, modes, response)
        steady_brake, steady_centre = float(modes.steady @ w_brake), float(modes.steady @ w_centre)
        #: ``c_p + Rbar_p`` for each bound: the steady p-th derivative of ``V_i`` under the centre
        #: disturbance plus the bound on the radius's part (``R^(p)``) beyond ``S``
        self.tail_level = (
            steady_brake + steady_centre + r_bar,
            steady_brake - steady_centre + r_bar,
        )

    def __getstate__(self) -> dict:
        """The plan without its compiled kernel (which holds C buffers; rebuilt at first use),
        so that a barrier can be pickled or deep-copied after it has evaluated."""
        state = self.__dict__.copy()
        state["kernel"] = None
        return state

    def _build_r(self, barrier: LimitedPreviewCBF, response: _AbsResponse, J: int) -> None:
        """``R`` and its derivatives on the layout, and its polynomial on each cell."""
        e0, e1, dr = barrier._e0, barrier._e1, barrier._d_radius
        Tp = self.Tp
        Bd = barrier.system.Bd
        C = barrier.system.C[0]
        A = barrier.system.A
        powers = [C]
        for _ in range(J):
            powers.append(powers[-1] @ A)
        powers = np.array(powers)  # (J + 1, n): rows C A^j
        width = J + 3
        fact = np.array([math.factorial(k) for k in range(width + 1)], dtype=float)

        starts = self.knots[:-1]
        mids = starts + 0.5 * self.lengths
        beyond = mids >= Tp
        shifted = np.maximum(starts[beyond] - Tp, 0.0)
        G0, G1, E = response.evaluate(starts)
        G0s, G1s, Es = response.evaluate(shifted)

        def expansions(G0k, G1k, Ek, sign) -> tuple[np.ndarray, np.ndarray]:
            """Taylor coefficients (width, nd) of ``G0`` and ``G1`` from their values, ``e^{A r}``
            and the sign of ``g`` on the cell."""
            g = powers @ Ek @ Bd  # (J + 1, nd): g^(k)(r)
            c0 = np.zeros((width, G0k.size))
            c1 = np.zeros((width, G0k.size))
            c0[0], c1[0], c1[1] = G0k, G1k, G0k
            c0[1 : J + 2] += sign * g / fact[1 : J + 2, None]
            c1[2 : J + 3] += sign * g / fact[2 : J + 3, None]
            return c0, c1

        t_r = np.zeros((self.cells, width))
        shift_index = 0
        for k in range(self.cells):
            A0, A1 = expansions(G0[k], G1[k], E[k], response.sign_after(float(mids[k])))
            if not beyond[k]:
                t_r[k] = A0 @ e0 + A1 @ e1
                continue
            sign = response.sign_after(float(mids[k]) - Tp)
            B0, B1 = expansions(G0s[shift_index], G1s[shift_index], Es[shift_index], sign)
            shift_index += 1
            t_r[k] = (A0 - B0) @ e0 + (A1 - B1 - Tp * B0) @ e1 + B0 @ dr
        self.t_r = t_r
        r = np.zeros(self.layout)
        powers_of = np.arange(width)
        for k in range(self.cells):
            co = t_r[k]
            h = float(self.lengths[k])
            hp = h**powers_of
            r[0, k] = co[0]
            r[1, k] = co[1]
            r[3, k] = 2.0 * co[2]
            r[2, k] = float(np.sum(powers_of[1:] * co[1:] * hp[:-1]))
            r[4, k] = float(np.sum(powers_of[2:] * (powers_of[2:] - 1) * co[2:] * hp[:-2]))
        last = t_r[-1]
        r[0, self.cells] = float(np.sum(last * float(self.lengths[-1]) ** powers_of))
        self.r = r

    def _tail_r_bar(self, barrier: LimitedPreviewCBF, modes: _Modes, response: _AbsResponse):
        """``Rbar_p >= sup_{sigma >= S} R^(p)(sigma)`` (see the module docstring)."""
        e0, e1, dr = barrier._e0, barrier._e1, barrier._d_radius
        p, S, Tp = modes.p, self.S, self.Tp
        if p == 0:
            G0_end = response.evaluate(np.array([S]))[0][0]
            beyond = modes.g_hurwitz_bound(0, S) / modes.rate if modes.nH else 0.0
            return float(np.sum(dr * (G0_end + beyond)))
        g0 = modes.g_hurwitz_bound(0, S - Tp)
        if p == 1:
            return float(np.sum(dr * (np.abs(modes.g_poly[0]) + g0)))
        g1 = modes.g_hurwitz_bound(1, S - Tp)
        delta = dr - e0 - e1 * Tp
        return float(np.sum(dr * np.abs(modes.g_poly[1]) + (e0 + delta) * g1 + 2.0 * e1 * g0))


#: Plans shared by every :class:`LimitedPreviewCBF` in the process, keyed on its parameters and
#: the preview grid (least recently used dropped first).
SHARED_PLANS: dict[tuple, _Plan] = {}
SHARED_SIZE = 16
