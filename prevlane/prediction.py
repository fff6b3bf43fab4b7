"""Exact prediction of the output under the braking input, and the stopping time.

Paper Definition 6 and Lemma 2: from the current state ``x`` the braking input
``u_b = -s diag(sgn(C A B)) u_max`` (``s = sgn(ydot)``) is held, the disturbance follows the
preview (piecewise linear between samples), and the stopping time ``T_s`` is the first time at
which the predicted ``ydot`` vanishes. Lemma 2's equation (13) is this condition written as an
integral; here it is evaluated exactly instead of by ``fsolve``.

Method
------
Over a cell of length ``h`` in which ``d`` is linear, the augmented state
``z = [x; u; d; d']`` (``d'`` the cell's slope) obeys ``zdot = M z`` with
``M = [[A, B, Bd, 0], [0, 0, 0, 0], [0, 0, 0, I], [0, 0, 0, 0]]`` (Van Loan), so
``z(t_k + sigma) = expm(M sigma) z(t_k)`` exactly. Cells longer than ``0.5 / ||A||`` are split
into equal sub-cells (the *internal grid*), so that on every internal cell the Taylor series of
``expm(M sigma)`` converges fast; its truncation order ``J`` is chosen so that the dropped terms
are below 1e-17 of the largest.

Everything that does not depend on ``(x, d)`` is precomputed once per (system, preview grid,
u_max) in a :class:`BrakingPlan`. The internal grid is split into chunks of growing length
(16, 32, 64, ... knots); for each chunk one matrix maps ``[x(chunk start); d samples in the
chunk]`` to ``ydot`` at its knots, ``y`` at its start and ``x`` at its end, with the braking
input entering as ``s`` times a fixed column. A filter step therefore costs one small
matrix-vector product per chunk until ``s ydot`` changes sign, then safeguarded Halley steps
on the exact-to-rounding Taylor polynomial of ``y`` over the bracketing internal cell, refined
to 1e-13 s.

The per-step search runs in the compiled kernel ``prevlane._kernel`` when it is built
(:data:`KERNEL`), on the same precomputed matrices and with the same steps, evaluating rows
knot by knot instead of as one product; :meth:`BrakingPlan._predict_python` is the pure-Python
reference it is tested against (``tests/core/test_kernel.py``: they differ only in the order
of floating-point sums, so they agree to rounding). The outcome codes both use are in
:mod:`prevlane._kernel_types`. Where the kernel is not built (no C compiler at install) the
first plan warns once and the pure-Python path runs; ``PREVLANE_PURE_PYTHON=1`` chooses it on
purpose (:func:`pure_python_requested`).

A crossing can enter and leave inside one internal cell with ``s ydot > 0`` at both knots (a
shallow touch). The chunk products also give ``yddot`` at both ends of every cell; where
``s ydot`` decreases at the start and increases at the end, the cell's interior minimum is
found on its Taylor polynomial and, if it is ``<= 0``, brackets the first zero. A cell whose
``s ydot`` dips twice (decreasing, increasing, decreasing, increasing) would still hide a
touch; with internal cells of at most ``0.5 / ||A||`` seconds that needs a disturbance that
changes faster than the grid resolves.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping
from enum import Enum
from typing import NamedTuple

import numpy as np
from scipy.linalg import expm

from prevlane._kernel_types import PredictionCode
from prevlane.cell_roots import horner, interior_minimum, stop_in_cell
from prevlane.errors import ConfigurationError, NonFiniteError, ShapeError
from prevlane.preview import Preview, PreviewGrid
from prevlane.system import LinearSystem

#: The environment variable that forces the pure-Python path: ``1``, ``true`` or ``yes`` (any
#: case) force it; ``0``, ``false``, ``no`` or empty (or unset) leave the compiled kernel on.
PURE_PYTHON_VARIABLE = "PREVLANE_PURE_PYTHON"
_FORCE_VALUES = ("1", "true", "yes")
_NO_FORCE_VALUES = ("", "0", "false", "no")


def pure_python_requested(environ: Mapping[str, str] = os.environ) -> bool:
    """Whether :data:`PURE_PYTHON_VARIABLE` in ``environ`` forces the pure-Python path.

    Raises :class:`ConfigurationError` for a value that is neither a yes nor a no.
    """
    value = environ.get(PURE_PYTHON_VARIABLE, "")
    text = value.strip().lower()
    if text in _FORCE_VALUES or text in _NO_FORCE_VALUES:
        return text in _FORCE_VALUES
    raise ConfigurationError(
        f"{PURE_PYTHON_VARIABLE} must be 1, true or yes (force the pure-Python path) or 0, "
        f"false, no or empty (use the compiled kernel), in any case; got {value!r}"
    )


try:  # the compiled kernel (setup.py); optional, the pure-Python path below is the reference
    from prevlane import _kernel

    _missing: str | None = None
except ImportError as exc:  # a build without a C compiler (setup.py marks it optional)
    _kernel = None
    _missing = f"prevlane._kernel is not built: {exc}"
try:  # a bad value is reported where it can be one line (the first plan, --version), not here
    _forced, _environment_error = pure_python_requested(), None
except ConfigurationError as exc:
    _forced, _environment_error = False, exc
if _forced:
    _kernel = None
#: Why the pure-Python path is used, or None when the compiled kernel is.
KERNEL_REASON: str | None = (
    f"{PURE_PYTHON_VARIABLE}={os.environ[PURE_PYTHON_VARIABLE]}" if _forced else _missing
)
#: Which implementation :meth:`BrakingPlan.predict` uses: ``"compiled"`` (``prevlane._kernel``)
#: or ``"python"`` (no compiled kernel, or forced by :data:`PURE_PYTHON_VARIABLE`).
KERNEL = "python" if _kernel is None else "compiled"
#: :data:`KERNEL` for people: ``"compiled"`` or ``"pure-Python (<why>)"`` (``prevlane
#: --version`` and the benchmarks print it).
KERNEL_DESCRIPTION = "compiled" if _kernel is not None else f"pure-Python ({KERNEL_REASON})"
# the pure-Python path is announced at its first use when it was not asked for
_warn_pending = _missing is not None and not _forced


def check_environment() -> None:
    """Raise :class:`ConfigurationError` if :data:`PURE_PYTHON_VARIABLE` holds a value that is
    neither a yes nor a no. Importing prevlane never fails on it (a command line could not report
    it as one line then); the first braking plan and ``prevlane --version`` call this."""
    if _environment_error is not None:
        raise ConfigurationError(str(_environment_error))


def _warn_missing_kernel() -> None:
    """Warn, once per process, that the pure-Python path runs because the kernel is not built."""
    global _warn_pending
    if not _warn_pending:
        return
    _warn_pending = False
    warnings.warn(
        f"prevlane: {_missing}; the braking prediction runs on its pure-Python path (same "
        f"results, slower). Reinstall prevlane with a C compiler to build it, or set "
        f"{PURE_PYTHON_VARIABLE}=1 to choose the pure-Python path on purpose.",
        RuntimeWarning,
        stacklevel=3,
    )


#: Largest ``||A||_2 * h`` allowed on an internal cell (sub-cells are used beyond it).
MAX_NORM_STEP = 0.5
#: Knots per chunk of the internal grid; the last size repeats.
CHUNK_SIZES = (16, 32, 64, 128, 256)


class StopStatus(Enum):
    """Outcome of the stopping-time search."""

    AT_REST = "at_rest"
    """``ydot = 0``: ``T_s = 0`` and the braked extreme is ``y`` itself."""
    FOUND = "found"
    """The braked ``ydot`` reaches 0 inside the preview."""
    NOT_IN_PREVIEW = "not_in_preview"
    """The braking input cannot stop the output within the preview: no ``T_s``, no barrier."""


class BrakingPrediction(NamedTuple):
    """What the braking input does from the current state (all in SI units).

    ``direction`` is ``s = sgn(ydot)`` (-1, 0 or +1); ``stopping_time`` is ``T_s`` (s, NaN when
    ``status`` is NOT_IN_PREVIEW); ``y_stop`` the predicted output at ``T_s`` (the braked
    extreme); ``c_T = C expm(A T_s) R`` with shape (q,), ``R = B`` unless the plan was built
    with another ``response`` (NaN when not found); ``u_brake`` (m,) the braking input.
    """

    direction: int
    y: float
    ydot: float
    status: StopStatus
    stopping_time: float
    y_stop: float
    c_T: np.ndarray
    u_brake: np.ndarray


def augmented_matrix(system: LinearSystem) -> np.ndarray:
    """Van Loan matrix ``M`` of the first-order-hold augmented state ``[x; u; d; d']``."""
    n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
    dim = n + m + 2 * nd
    M = np.zeros((dim, dim))
    M[:n, :n] = system.A
    M[:n, n : n + m] = system.B
    M[:n, n + m : n + m + nd] = system.Bd
    M[n + m : n + m + nd, n + m + nd :] = np.eye(nd)
    return M


def _taylor_order(M: np.ndarray, h: float) -> int:
    """Smallest order ``J`` whose dropped Taylor terms of ``expm(M sigma)``, ``sigma <= h``, add
    up to less than 2e-17 of the largest term: the first dropped term is below 1e-17 of it and
    the terms at least halve from there on (``||M h|| / j <= 1/2``)."""
    term = np.eye(M.shape[0])
    norms = [1.0]
    for j in range(1, 80):
        term = term @ M * (h / j)
        norms.append(float(np.linalg.norm(term, 2)))
        biggest = max(norms)
        if (
            j >= 4
            and norms[-1] <= 1e-17 * biggest
            and norms[-1] <= 0.5 * norms[-2]
            and float(np.linalg.norm(M, 2)) * h / (j + 1) <= 0.5
        ):
            return j - 1
    raise RuntimeError("Taylor series did not converge; internal cells are too long")


class _Chunk(NamedTuple):
    first: int  # internal knot index where the chunk starts
    size: int  # internal cells in the chunk
    d_first: int  # first preview sample used
    d_count: int  # preview samples used
    rows: np.ndarray  # (size + 2 + n, w) rows: ydot at knots, y at start, x at end
    brake: list[float]  # ydot rows' coefficient of s (a Python list for the sign search)
    taylor: np.ndarray  # (size, J+1, w): Taylor coefficients of y on each cell


class BrakingPlan:
    """Precomputed exact braking prediction for one (system, preview grid, u_max).

    ``predict(x, d)`` gives the :class:`BrakingPrediction` for state ``x`` (n,) and preview
    samples ``d`` (N+1, l) on this grid. Building one costs far more than a prediction: get
    plans through a :class:`prevlane.plan_cache.PlanCache` (barriers keep one).
    """

    def __init__(
        self,
        system: LinearSystem,
        grid: PreviewGrid,
        u_max: np.ndarray,
        response: np.ndarray | None = None,
    ) -> None:
        self.system = system
        #: ``R`` (n, q) of the reported ``c_T = C expm(A T_s) R``; default ``B``.
        self.response = system.B if response is None else np.asarray(response, dtype=float)
        self.grid = grid
        self.u_max = np.array(u_max, dtype=float)
        n, m, nd = system.n_states, system.n_inputs, system.n_disturbances
        self._n, self._m, self._l = n, m, nd
        unit_brake = -system.braking_direction * self.u_max  # u_b for s = +1
        self.unit_brake = unit_brake
        self._brake = {1: unit_brake, -1: -unit_brake}
        times = grid.times
        cell = np.diff(times)
        norm_a = float(np.linalg.norm(system.A, 2))
        splits = np.maximum(1, np.ceil(norm_a * cell / MAX_NORM_STEP - 1e-12)).astype(int)
        parent = np.repeat(np.arange(cell.size), splits)
        offset = np.concatenate(
            [np.arange(q) * (h / q) for q, h in zip(splits.tolist(), cell.tolist(), strict=True)]
        )
        sub = cell[parent] / splits[parent]
        self.internal_times = np.append(times[parent] + offset, times[-1])
        self._parent, self._offset, self._sub = parent, offset, sub
        self._sub_list = sub.tolist()
        self._knot_list = self.internal_times.tolist()
        M = augmented_matrix(system)
        self.order = _taylor_order(M, float(sub.max()))
        J = self.order
        # rows of y(sigma) = sum_j coeff_j sigma^j: C_aug M^j / j!
        c_aug = np.zeros(M.shape[0])
        c_aug[:n] = system.C[0]
        rows = [c_aug]
        for j in range(1, J + 1):
            rows.append(rows[-1] @ M / j)
        self._taylor_rows = np.array(rows)  # (J+1, dim)
        # one matrix exponential per distinct internal step; steps that differ by rounding
        # only (uniform grids built by arange) share it
        self._step_cache: dict[float, np.ndarray] = {}
        shared: dict[float, np.ndarray] = {}
        for h in np.unique(sub).tolist():
            key = float(f"{h:.12e}")
            if key not in shared:
                shared[key] = expm(M * h)[:n, :]
            self._step_cache[h] = shared[key]
        self._chunks = self._build_chunks()
        first = self._chunks[0]
        self._first_taylor_start = first.rows.shape[0]
        self._first_rows = np.vstack([first.rows, first.taylor.reshape(-1, first.rows.shape[1])])
        self._build_response_table()
        self._c_response = self.system.C[0] @ self.response  # c_T at T_s = 0 (q,)
        check_environment()
        if _kernel is None:
            self._kernel = None
            _warn_missing_kernel()
        else:
            self._kernel = self._build_kernel()

    # -- precomputation ---------------------------------------------------------------------

    def _build_chunks(self) -> list[_Chunk]:
        n, nd = self._n, self._l
        system = self.system
        n_cells = self._parent.size
        chunks = []
        first = 0
        index = 0
        while first < n_cells:
            size = min(CHUNK_SIZES[min(index, len(CHUNK_SIZES) - 1)], n_cells - first)
            chunks.append(self._build_chunk(first, size, system, n, nd))
            first += size
            index += 1
        return chunks

    def _build_chunk(self, first: int, size: int, system: LinearSystem, n: int, nd: int) -> _Chunk:
        m = self._m
        times = self.grid.times
        cells = range(first, first + size)
        d_first = int(self._parent[first])
        d_last = int(self._parent[first + size - 1]) + 1
        d_count = d_last - d_first + 1
        w = n + nd * d_count + 1  # [x; d samples; s]

        def d_weights(j: int, tau_offset: float) -> np.ndarray:
            """Symbolic d at (cell start of preview cell j) + tau_offset: (l, w)."""
            h = times[j + 1] - times[j]
            lam = tau_offset / h
            out = np.zeros((nd, w))
            col = n + nd * (j - d_first)
            out[:, col : col + nd] = (1.0 - lam) * np.eye(nd)
            out[:, col + nd : col + 2 * nd] = lam * np.eye(nd)
            return out

        def slope_weights(j: int) -> np.ndarray:
            h = times[j + 1] - times[j]
            out = np.zeros((nd, w))
            col = n + nd * (j - d_first)
            out[:, col : col + nd] = -np.eye(nd) / h
            out[:, col + nd : col + 2 * nd] = np.eye(nd) / h
            return out

        u_sym = np.zeros((m, w))
        u_sym[:, -1] = self.unit_brake
        x_sym = np.zeros((n, w))
        x_sym[:, :n] = np.eye(n)
        ca = system.CA[0]
        cbd = system.C[0] @ system.Bd
        ca_a, ca_b, ca_bd = ca @ system.A, ca @ system.B, ca @ system.Bd
        ydot_rows = []
        accel_rows = []  # yddot at the start and at the end of each cell (the cell's slope of d)
        taylor = []
        y_start = system.C[0] @ x_sym
        for p in cells:
            j = int(self._parent[p])
            off = float(self._offset[p])
            h = float(self._sub[p])
            d_now = d_weights(j, off)
            slope = slope_weights(j)
            if p == first:
                ydot_rows.append(ca @ x_sym + cbd @ d_now)
            accel_rows.append(ca_a @ x_sym + ca_b @ u_sym + ca_bd @ d_now + cbd @ slope)
            z_sym = np.vstack([x_sym, u_sym, d_now, slope])
            taylor.append(self._taylor_rows @ z_sym)
            x_sym = self._step_cache[h] @ z_sym
            d_end = d_weights(j, off + h)
            ydot_rows.append(ca @ x_sym + cbd @ d_end)
            accel_rows.append(ca_a @ x_sym + ca_b @ u_sym + ca_bd @ d_end + cbd @ slope)
        ydot_block = np.array(ydot_rows)
        return _Chunk(
            first=first,
            size=size,
            d_first=d_first,
            d_count=d_count,
            rows=np.vstack([ydot_block, y_start[None, :], x_sym, np.array(accel_rows)]),
            brake=ydot_block[:, -1].tolist(),
            taylor=np.array(taylor),
        )

    def _build_response_table(self) -> None:
        """``C A^j expm(A tau_p) R / j!`` for every internal knot p: c_T by Taylor in the cell."""
        system = self.system
        n, J = self._n, self.order
        rows = [system.C[0]]
        for j in range(1, J + 1):
            rows.append(rows[-1] @ system.A / j)
        c_powers = np.array(rows)  # (J+1, n)
        e_b = self.response.copy()  # expm(A tau_p) R
        table = [c_powers @ e_b]
        for p in range(self._parent.size):
            step = self._step_cache[float(self._sub[p])][:, :n]
            e_b = step @ e_b
            table.append(c_powers @ e_b)
        self._response_table = np.array(table)  # (P+1, J+1, q)
        self._q = self.response.shape[1]
        single = self.response.shape[1] == 1
        self._response_lists = [row[:, 0].tolist() for row in table] if single else None

    def _build_kernel(self):
        chunks = self._chunks
        single = self._q == 1
        return _kernel.PredictionKernel(
            [c.rows for c in chunks],
            [c.taylor for c in chunks],
            [c.first for c in chunks],
            [c.d_first for c in chunks],
            [c.d_count for c in chunks],
            self._sub,
            self.internal_times,
            self._response_table[:, :, 0] if single else None,
            self._n,
            self._l,
            self.order,
        )

    # -- per step ------------------------------------------------------------------------------

    def predict(self, x: np.ndarray, d: np.ndarray) -> BrakingPrediction:
        """Braking prediction from state ``x`` (n,) with preview samples ``d`` (N+1, l).

        Uses the compiled kernel when it is built (:data:`KERNEL`), else
        :meth:`_predict_python`; both run the same algorithm on the same matrices and agree to
        rounding (``tests/core/test_kernel.py``). Raises :class:`NonFiniteError` if ``x`` is not
        finite.
        """
        kernel = self._kernel
        if kernel is None or not (_is_float_array(x) and _is_float_array(d)):
            return self._predict_python(x, d)
        return self._from_kernel(kernel.predict(x, d), x)

    def _from_kernel(self, result, x: np.ndarray) -> BrakingPrediction:
        """The :class:`BrakingPrediction` of the kernel's ``Prediction`` for state ``x``."""
        code = result.code
        if code is _FOUND:
            s = result.direction
            c_t = result.c_t  # NaN unless the response has one column (then the kernel has it)
            c_T = np.array((c_t,)) if c_t == c_t else self._c_T(result.cell, result.sigma)
            return self._found(s, result.y, result.ydot, result.stopping_time, result.y_stop, c_T)
        if code is _NOT_IN_PREVIEW:
            return self._not_in_preview(result.direction, result.y, result.ydot)
        if code is _AT_REST:
            return self._at_rest(result.y, result.ydot)
        raise NonFiniteError(f"x must be finite, got {np.asarray(x).tolist()}")

    def _predict_python(self, x: np.ndarray, d: np.ndarray) -> BrakingPrediction:
        """:meth:`predict` in pure Python and numpy: the reference for the compiled kernel."""
        n, nd = self._n, self._l
        d_flat = d.reshape(-1)
        chunk = self._chunks[0]
        size = chunk.size
        # ``.dot`` rather than ``@``: the same product, less call overhead on small arrays
        z = np.concatenate((x, d_flat[: nd * chunk.d_count], _ZERO))
        ydot = float(self._first_rows[0].dot(z))
        if not math.isfinite(ydot):
            raise NonFiniteError(f"x must be finite, got {np.asarray(x).tolist()}")
        if ydot == 0.0:
            return self._at_rest(float(self._first_rows[size + 1].dot(z)), ydot)
        s = 1 if ydot > 0.0 else -1
        z[-1] = s
        # first chunk: one product gives ydot at its knots, y, x at its end, yddot at both ends
        # of each cell and the Taylor coefficients of y on each of its cells
        full = self._first_rows.dot(z)
        acc = size + 2 + n  # yddot at the start and end of cell k-1: values[acc + 2k - 2 : +2]
        values = full[: acc + 2 * size].tolist()
        y = values[size + 1]
        previous = s * ydot
        order = self.order + 1
        for k in range(1, size + 1):
            current = s * values[k]
            dips = s * values[acc + 2 * k - 2] < 0.0 < s * values[acc + 2 * k - 1]
            if current <= 0.0 or dips:
                start = self._first_taylor_start + (k - 1) * order
                coeffs = full[start : start + order].tolist()
                found = self._bracket(k - 1, coeffs, s, y, ydot, previous, current)
                if found is not None:
                    return found
            previous = current
        x_end = full[size + 2 : acc]
        for chunk in self._chunks[1:]:
            first = nd * chunk.d_first
            z = np.concatenate((x_end, d_flat[first : first + nd * chunk.d_count], _SIGN[s]))
            product = chunk.rows.dot(z)
            size = chunk.size
            acc = size + 2 + n
            values = product.tolist()
            for k in range(1, size + 1):
                current = s * values[k]
                dips = s * values[acc + 2 * k - 2] < 0.0 < s * values[acc + 2 * k - 1]
                if current <= 0.0 or dips:
                    coeffs = chunk.taylor[k - 1].dot(z).tolist()
                    found = self._bracket(
                        chunk.first + k - 1, coeffs, s, y, ydot, previous, current
                    )
                    if found is not None:
                        return found
                previous = current
            x_end = product[size + 2 : acc]
        return self._not_in_preview(s, y, ydot)

    def end_state(self, x: np.ndarray, d: np.ndarray, direction: int) -> np.ndarray:
        """Exact state (n,) at the last preview sample when the braking input of ``direction``
        (+1: the one that slows a rising output, -1 its opposite) is held from ``x`` (n,) with
        preview samples ``d`` (N+1, l), whether or not the output stops on the way."""
        n, nd = self._n, self._l
        d_flat = d.reshape(-1)
        sign = _SIGN[direction]
        chunk = self._chunks[0]
        z = np.concatenate((x, d_flat[: nd * chunk.d_count], sign))
        x_end = self._first_rows[chunk.size + 2 : chunk.size + 2 + n].dot(z)
        for chunk in self._chunks[1:]:
            first = nd * chunk.d_first
            z = np.concatenate((x_end, d_flat[first : first + nd * chunk.d_count], sign))
            x_end = chunk.rows[chunk.size + 2 : chunk.size + 2 + n].dot(z)
        return x_end

    def _bracket(
        self,
        cell: int,
        coeffs: list[float],
        s: int,
        y: float,
        ydot: float,
        f_lo: float,
        f_hi: float,
    ) -> BrakingPrediction | None:
        """The stop inside internal ``cell`` if there is one, else None; ``coeffs`` are the
        cell's Taylor coefficients of ``y``.

        ``s ydot`` is ``f_lo > 0`` at the cell's start and ``f_hi`` at its end. If ``f_hi <= 0``
        the cell brackets the first zero. Otherwise ``s ydot`` decreases at the start and
        increases at the end of the cell (the caller checked ``s yddot``), so it has an interior
        minimum; if that minimum is ``<= 0`` the zero lies before it (a crossing that enters and
        leaves inside the cell, which the knot values alone would miss).
        """
        h = self._sub_list[cell]
        if f_hi > 0.0:
            minimum = interior_minimum(coeffs, s, h)
            if minimum is None:
                return None
            h, f_hi = minimum
        sigma, y_stop = stop_in_cell(coeffs, s, h, f_lo, f_hi)
        if self._response_lists is not None:
            c_t = np.array([horner(self._response_lists[cell], sigma)])
        else:
            c_t = self._c_T(cell, sigma)
        return self._found(s, y, ydot, self._knot_list[cell] + sigma, y_stop, c_t)

    def _found(
        self, s: int, y: float, ydot: float, t_stop: float, y_stop: float, c_T: np.ndarray
    ) -> BrakingPrediction:
        """The prediction of a stop at ``t_stop`` (s) with ``y(t_stop) = y_stop``, braking
        towards ``-s``, ``c_T`` the response of ``y`` at the stop."""
        return BrakingPrediction(
            direction=s,
            y=y,
            ydot=ydot,
            status=StopStatus.FOUND,
            stopping_time=t_stop,
            y_stop=y_stop,
            c_T=c_T,
            u_brake=self._brake[s],
        )

    def _not_in_preview(self, s: int, y: float, ydot: float) -> BrakingPrediction:
        """The prediction when braking towards ``-s`` does not stop within the preview."""
        nan = math.nan
        return BrakingPrediction(
            direction=s,
            y=y,
            ydot=ydot,
            status=StopStatus.NOT_IN_PREVIEW,
            stopping_time=nan,
            y_stop=nan,
            c_T=np.full(self._q, nan),
            u_brake=self._brake[s],
        )

    def _at_rest(self, y: float, ydot: float) -> BrakingPrediction:
        """The prediction at ``ydot == 0``: stopped already, no braking input."""
        return BrakingPrediction(
            direction=0,
            y=y,
            ydot=ydot,
            status=StopStatus.AT_REST,
            stopping_time=0.0,
            y_stop=y,
            c_T=self._c_response.copy(),
            u_brake=np.zeros(self._m),
        )

    def _c_T(self, cell: int, sigma: float) -> np.ndarray:
        """``c_T`` (q,) at ``sigma`` into internal ``cell``, from its Taylor table."""
        return sigma ** np.arange(self.order + 1) @ self._response_table[cell]


def _is_float_array(a: object) -> bool:
    """What the compiled kernel takes without conversion (any strides)."""
    return a.__class__ is np.ndarray and a.dtype == np.float64  # type: ignore[union-attr]


# bound once: reading a member off an Enum class is a descriptor call, slow on the hot path
_AT_REST, _FOUND, _NOT_IN_PREVIEW = (
    PredictionCode.AT_REST,
    PredictionCode.FOUND,
    PredictionCode.NOT_IN_PREVIEW,
)
_ZERO = np.zeros(1)
_SIGN = {1: np.ones(1), -1: -np.ones(1)}


def predict_braking(
    system: LinearSystem, x: np.ndarray, preview: Preview, u_max: float | np.ndarray
) -> BrakingPrediction:
    """Stopping time and braked extreme from state ``x`` (n,) for a one-off query.

    Builds a :class:`BrakingPlan` for the preview's grid each call, which costs far more than
    the prediction itself; for repeated queries keep a plan (or a :class:`prevlane.PreviewCBF`,
    which caches them).
    """
    from prevlane._validation import positive_vector

    bound = positive_vector("u_max", u_max, system.n_inputs)
    values = preview.values
    if values.shape[1] != system.n_disturbances:
        raise ShapeError(
            f"preview must carry {system.n_disturbances} disturbance(s) per sample to match Bd, "
            f"got {values.shape[1]}"
        )
    state = np.asarray(x, dtype=float)
    if state.shape != (system.n_states,):
        raise ShapeError(f"x must have shape ({system.n_states},), got {state.shape}")
    return BrakingPlan(system, preview.grid, bound).predict(state, values)
