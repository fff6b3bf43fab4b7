# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled braking prediction: the per-step part of :meth:`prevlane.prediction.BrakingPlan.predict`.

The same algorithm as the pure-Python reference ``BrakingPlan._predict_python`` (which the tests
compare it with on random systems and previews), on the same precomputed matrices: the sign
search over the knots of each chunk, the interior-minimum check for a crossing that enters and
leaves inside one cell, the safeguarded Halley refinement on the cell's Taylor polynomial and
``c_T`` by Horner. Rows are evaluated lazily, knot by knot, instead of as one matrix product.
"""

from libc.math cimport copysign, fabs, isfinite, sqrt, INFINITY, NAN
from libc.stdlib cimport free, malloc

from prevlane._polynomial cimport derivatives, horner, interior_minimum

import numpy as np

from prevlane._kernel_types import PredictionCode, ProjectionCode

cdef double ROOT_TOL = 1e-13
cdef double LAST_STEP = 2e-5
cdef int MAX_ITER = 200

# The codes of prevlane._kernel_types in C; PREDICTION_CODES and PROJECTION_CODES below export
# these values so that a test can check them against the IntEnums.
cdef enum:
    AT_REST_C = 0
    FOUND_C = 1
    NOT_IN_PREVIEW_C = 2
    NOT_FINITE_C = 3

cdef enum:
    FEASIBLE_C = 0
    EMPTY_C = 1
    NO_STOP_AFTER_HOLD_C = 2
    HOLD_NOT_FINITE_C = 3

#: The C values of :class:`PredictionCode`, by name.
PREDICTION_CODES = {"AT_REST": AT_REST_C, "FOUND": FOUND_C, "NOT_IN_PREVIEW": NOT_IN_PREVIEW_C,
                    "NOT_FINITE": NOT_FINITE_C}
#: The C values of :class:`ProjectionCode`, by name.
PROJECTION_CODES = {"FEASIBLE": FEASIBLE_C, "EMPTY": EMPTY_C,
                    "NO_STOP_AFTER_HOLD": NO_STOP_AFTER_HOLD_C, "NOT_FINITE": HOLD_NOT_FINITE_C}

# the IntEnum member of each C value (index = value), so that results carry the members
cdef tuple _PREDICTION_MEMBERS = tuple(PredictionCode(c) for c in range(len(PredictionCode)))
cdef tuple _PROJECTION_MEMBERS = tuple(ProjectionCode(c) for c in range(len(ProjectionCode)))


cdef class Prediction:
    """Result of :meth:`PredictionKernel.predict` (read-only; made by the kernel only).

    ``code``: a :class:`PredictionCode`; ``direction``: ``s = sgn(ydot)`` (0 unless FOUND or
    NOT_IN_PREVIEW); ``y``, ``ydot``: the output and its rate now (``y`` NaN for NOT_FINITE);
    ``stopping_time`` (s), ``y_stop``: the stop (FOUND; 0 and ``y`` for AT_REST; NaN
    otherwise); ``c_t``: ``c_T`` at the stop for a one-column response table (NaN without
    one, or without a stop); ``cell``, ``sigma`` (s): the internal cell of the stop and the time
    into it (-1 and NaN without a stop), from which a multi-column ``c_T`` is evaluated.
    """

    # the kernel allocates a result and sets its C fields directly (no __init__ call, and a
    # value becomes a Python object only when it is read)
    cdef readonly object code
    cdef readonly int direction
    cdef readonly double y, ydot, stopping_time, y_stop, c_t, sigma
    cdef readonly Py_ssize_t cell

    def __repr__(self):
        return (f"Prediction(code={self.code!r}, direction={self.direction}, y={self.y!r}, "
                f"ydot={self.ydot!r}, stopping_time={self.stopping_time!r}, "
                f"y_stop={self.y_stop!r}, c_t={self.c_t!r}, cell={self.cell}, "
                f"sigma={self.sigma!r})")


cdef class Projection:
    """The projection part of :func:`sampled_step` (read-only), with the fields of
    :class:`prevlane.sampled.Projection`.

    ``code``: a :class:`ProjectionCode`; ``u``: the input found (FEASIBLE: the verified input;
    otherwise the last one evaluated); ``H_up``, ``dH_up``, ``H_lo``, ``dH_lo``: the barriers
    after holding ``u`` and their derivatives d/du (NaN for NO_STOP_AFTER_HOLD and NOT_FINITE);
    ``active``: the condition whose boundary ``u`` lies on (0 upper, 1 lower, -1 none).
    """

    cdef readonly object code
    cdef readonly double u, H_up, dH_up, H_lo, dH_lo
    cdef readonly int active

    def __repr__(self):
        return (f"Projection(code={self.code!r}, u={self.u!r}, H_up={self.H_up!r}, "
                f"dH_up={self.dH_up!r}, H_lo={self.H_lo!r}, dH_lo={self.dH_lo!r}, "
                f"active={self.active})")


cdef class SampledStep:
    """Result of :func:`sampled_step` (read-only).

    ``prediction``: the :class:`Prediction` from the current state; ``h_up``, ``h_lo``: the
    barriers now; ``target_up``, ``target_lo``: what they must be at least after the hold;
    ``projection``: the :class:`Projection`. When the prediction's code is NOT_IN_PREVIEW or
    NOT_FINITE there are no barriers: the four values are NaN and ``projection`` is None.
    """

    cdef readonly Prediction prediction
    cdef readonly double h_up, h_lo, target_up, target_lo
    cdef readonly Projection projection

    def __repr__(self):
        return (f"SampledStep(prediction={self.prediction!r}, h_up={self.h_up!r}, "
                f"h_lo={self.h_lo!r}, target_up={self.target_up!r}, "
                f"target_lo={self.target_lo!r}, projection={self.projection!r})")


cdef struct Outcome:
    int code
    int s
    Py_ssize_t cell
    double y
    double ydot
    double t_stop
    double y_stop
    double c_t
    double sigma


cdef Prediction _prediction(const Outcome* out):
    """``out`` as a :class:`Prediction`."""
    cdef Prediction result = Prediction.__new__(Prediction)
    result.code = _PREDICTION_MEMBERS[out.code]
    result.direction = out.s
    result.y = out.y
    result.ydot = out.ydot
    result.stopping_time = out.t_stop
    result.y_stop = out.y_stop
    result.c_t = out.c_t
    result.cell = out.cell
    result.sigma = out.sigma
    return result


cdef inline double _dot(const double* row, const double* z, Py_ssize_t w) noexcept nogil:
    cdef double acc = 0.0
    cdef Py_ssize_t i
    for i in range(w):
        acc += row[i] * z[i]
    return acc


cdef void _stop_in_cell(
    const double* coeffs, int count, int s, double h, double f_lo, double f_hi,
    double* sigma_out, double* y_out,
) noexcept nogil:
    """First root of ydot in [0, h] and y there (see prevlane.cell_roots.stop_in_cell)."""
    cdef double lo = 0.0, hi = h, slope, curv, sigma, disc, q, r1, r2, r
    cdef double value, rate, accel, jerk, f, d1, denominator, step, candidate
    cdef double d[4]
    cdef int it
    if f_hi == 0.0:
        sigma_out[0] = h
        y_out[0] = horner(coeffs, count, h)
        return
    slope = 2.0 * s * coeffs[2]
    curv = (f_hi - f_lo - slope * h) / (h * h)
    sigma = h * f_lo / (f_lo - f_hi)
    if curv != 0.0:
        disc = slope * slope - 4.0 * curv * f_lo
        if disc >= 0.0:
            q = -0.5 * (slope + copysign(sqrt(disc), slope))
            if q != 0.0:
                r1 = f_lo / q
                r2 = q / curv
                if not (0.0 < r1 < h):
                    r1 = h
                if not (0.0 < r2 < h):
                    r2 = h
                r = r1 if r1 < r2 else r2
                if r < h:
                    sigma = r
    for it in range(MAX_ITER):
        derivatives(coeffs, count, sigma, d)
        value, rate, accel, jerk = d[0], d[1], d[2], d[3]
        f = s * rate
        if f == 0.0:
            sigma_out[0] = sigma
            y_out[0] = value
            return
        if f > 0.0:
            lo = sigma
        else:
            hi = sigma
        d1 = 2.0 * accel
        denominator = d1 * d1 - 3.0 * rate * jerk
        step = rate * d1 / denominator if denominator != 0.0 else INFINITY
        candidate = sigma - step
        if lo <= candidate <= hi:
            if fabs(step) <= LAST_STEP:
                sigma_out[0] = candidate
                y_out[0] = value - step * (rate - step * accel)
                return
        else:
            candidate = 0.5 * (lo + hi)
        if hi - lo <= ROOT_TOL:
            sigma_out[0] = candidate
            y_out[0] = horner(coeffs, count, candidate)
            return
        sigma = candidate
    sigma_out[0] = sigma
    y_out[0] = horner(coeffs, count, sigma)


cdef class PredictionKernel:
    """The precomputed matrices of one :class:`prevlane.prediction.BrakingPlan`, flattened.

    ``rows[c]`` (R_c, w_c): ydot at the knots, y at the start, x at the end, yddot at both ends
    of each cell of chunk ``c``; ``taylor[c]`` (size_c, J+1, w_c); ``sub`` (P,) internal cell
    lengths (s); ``knots`` (P+1,) internal knot times (s); ``response`` (P+1, J+1) Taylor rows of
    ``c_T`` at each knot for a one-column response, or None.
    """

    cdef object _keep
    cdef const double* _rows
    cdef const double* _taylor
    cdef const double* _sub
    cdef const double* _knots
    cdef const double* _response
    cdef long[::1] _meta  # per chunk: first, size, d_first, d_count, w, rows offset, taylor offset
    cdef int _n_chunks, _n, _nd, _count, _max_w
    cdef double[::1] _z
    cdef double[::1] _coeffs
    cdef double[::1] _x_end

    def __init__(self, rows, taylor, chunk_first, chunk_d_first, chunk_d_count, sub, knots,
                 response, int n, int nd, int order):
        rows_flat = np.ascontiguousarray(np.concatenate([np.ravel(r) for r in rows]), dtype=float)
        taylor_flat = np.ascontiguousarray(
            np.concatenate([np.ravel(t) for t in taylor]), dtype=float
        )
        sub_arr = np.ascontiguousarray(sub, dtype=float)
        knots_arr = np.ascontiguousarray(knots, dtype=float)
        response_arr = (
            None if response is None else np.ascontiguousarray(response, dtype=float)
        )
        meta = np.zeros((len(rows), 7), dtype=np.int_)
        r_off = 0
        t_off = 0
        for c in range(len(rows)):
            w = rows[c].shape[1]
            meta[c] = (chunk_first[c], taylor[c].shape[0], chunk_d_first[c], chunk_d_count[c], w,
                       r_off, t_off)
            r_off += rows[c].size
            t_off += taylor[c].size
        self._meta = meta.ravel()
        self._n_chunks = len(rows)
        self._n = n
        self._nd = nd
        self._count = order + 1
        self._max_w = int(meta[:, 4].max())
        self._keep = (rows_flat, taylor_flat, sub_arr, knots_arr, response_arr)
        cdef const double[::1] view
        view = rows_flat
        self._rows = &view[0]
        view = taylor_flat
        self._taylor = &view[0]
        view = sub_arr
        self._sub = &view[0]
        view = knots_arr
        self._knots = &view[0]
        if response_arr is None:
            self._response = NULL
        else:
            view = response_arr.ravel()
            self._response = &view[0]
        self._z = np.zeros(self._max_w)
        self._coeffs = np.zeros(self._count)
        self._x_end = np.zeros(n)

    def predict(self, const double[:] x, const double[:, :] d):
        """The :class:`Prediction` from state ``x`` (n,) with preview samples ``d`` (N+1, l)."""
        cdef Outcome out
        if x.shape[0] != self._n or d.shape[1] != self._nd:
            raise ValueError(f"x must have {self._n} entries and d {self._nd} column(s)")
        self._run(&x[0], x.strides[0], d, NULL, 0, 0.0, &out)
        return _prediction(&out)

    cdef int _run(self, const double* x, Py_ssize_t x_stride, const double[:, :] d,
                  const double* direction, Py_ssize_t direction_stride, double u,
                  Outcome* out) except -1:
        """The prediction from ``x + u * direction`` (``direction`` NULL: from ``x``; strides in
        bytes) into ``out``; the lengths of ``x``, ``direction`` and ``d`` are checked by the
        caller. Uses the scratch buffers of this kernel and calls no Python code (the GIL is
        held throughout, so concurrent threads cannot interleave inside it)."""
        cdef Py_ssize_t n = self._n, nd = self._nd
        cdef int count = self._count
        cdef double* z = &self._z[0]
        cdef double* coeffs = &self._coeffs[0]
        cdef double* x_end = &self._x_end[0]
        cdef long* meta = &self._meta[0]
        cdef Py_ssize_t c, i, j, k, first, size, d_first, d_count, w, acc, cell
        cdef Py_ssize_t step = direction_stride // sizeof(double)
        cdef Py_ssize_t x_step = x_stride // sizeof(double)
        cdef const double* rows
        cdef const double* taylor
        cdef double ydot = 0.0, y = 0.0, previous = 0.0, current, a_start, a_end, h, f_hi
        cdef double sigma, y_stop, c_t
        cdef int s = 0, dips, hit
        if direction != NULL:
            for i in range(n):
                x_end[i] = x[i * x_step] + u * direction[i * step]
        else:
            for i in range(n):
                x_end[i] = x[i * x_step]
        out.cell = -1
        out.sigma = NAN
        out.t_stop = NAN
        out.y_stop = NAN
        out.c_t = NAN
        for c in range(self._n_chunks):
            first = meta[7 * c]
            size = meta[7 * c + 1]
            d_first = meta[7 * c + 2]
            d_count = meta[7 * c + 3]
            w = meta[7 * c + 4]
            rows = self._rows + meta[7 * c + 5]
            taylor = self._taylor + meta[7 * c + 6]
            if d_first + d_count > d.shape[0]:
                raise ValueError(f"d has {d.shape[0]} samples; the plan needs {d_first + d_count}")
            for i in range(n):
                z[i] = x_end[i]
            for j in range(d_count):
                for i in range(nd):
                    z[n + nd * j + i] = d[d_first + j, i]
            if c == 0:
                z[w - 1] = 0.0
                ydot = _dot(rows, z, w)
                out.ydot = ydot
                if not isfinite(ydot):
                    out.code = NOT_FINITE_C
                    out.s = 0
                    out.y = NAN
                    return 0
                y = _dot(rows + (size + 1) * w, z, w)
                out.y = y
                if ydot == 0.0:
                    out.code = AT_REST_C
                    out.s = 0
                    out.t_stop = 0.0
                    out.y_stop = y
                    out.sigma = 0.0
                    return 0
                s = 1 if ydot > 0.0 else -1
                out.s = s
                previous = s * ydot
            z[w - 1] = s
            acc = size + 2 + n
            for k in range(1, size + 1):
                current = s * _dot(rows + k * w, z, w)
                dips = 0
                if current > 0.0:
                    a_start = s * _dot(rows + (acc + 2 * k - 2) * w, z, w)
                    if a_start < 0.0:
                        a_end = s * _dot(rows + (acc + 2 * k - 1) * w, z, w)
                        dips = a_end > 0.0
                if current <= 0.0 or dips:
                    for j in range(count):
                        coeffs[j] = _dot(taylor + ((k - 1) * count + j) * w, z, w)
                    cell = first + k - 1
                    h = self._sub[cell]
                    f_hi = current
                    hit = 1
                    if f_hi > 0.0:
                        hit = interior_minimum(coeffs, count, s, h, ROOT_TOL, &h, &f_hi)
                    if hit:
                        _stop_in_cell(coeffs, count, s, h, previous, f_hi, &sigma, &y_stop)
                        if self._response != NULL:
                            c_t = horner(self._response + cell * count, count, sigma)
                        else:
                            c_t = NAN
                        out.code = FOUND_C
                        out.t_stop = self._knots[cell] + sigma
                        out.y_stop = y_stop
                        out.c_t = c_t
                        out.cell = cell
                        out.sigma = sigma
                        return 0
                previous = current
            for i in range(n):
                x_end[i] = _dot(rows + (size + 2 + i) * w, z, w)
        out.code = NOT_IN_PREVIEW_C
        return 0


cdef int _after_hold(
    PredictionKernel plan, const double* base, const double* direction,
    Py_ssize_t direction_stride, const double[:, :] d, double u, double y_max,
    double c_direction, double* values,
) except -1:
    """Barriers after holding ``u`` (``values`` = H_up, dH_up/du, H_lo, dH_lo/du); returns the
    prediction's code (NOT_IN_PREVIEW and NOT_FINITE leave ``values`` unset)."""
    cdef Outcome out
    cdef double up, lo, g_up, g_lo
    plan._run(base, sizeof(double), d, direction, direction_stride, u, &out)
    if out.code == NOT_IN_PREVIEW_C or out.code == NOT_FINITE_C:
        return out.code
    if out.s > 0:
        up, g_up = out.y_stop, out.c_t
        lo, g_lo = out.y, c_direction
    elif out.s < 0:
        up, g_up = out.y, c_direction
        lo, g_lo = out.y_stop, out.c_t
    else:
        up = lo = out.y
        g_up = g_lo = c_direction
    values[0] = y_max - up
    values[1] = -g_up
    values[2] = y_max + lo
    values[3] = g_lo
    return out.code


cdef inline int _hold_failure(int code) noexcept:
    """The projection code for a prediction after the hold that gives no barriers: NOT_IN_PREVIEW
    or NOT_FINITE."""
    return NO_STOP_AFTER_HOLD_C if code == NOT_IN_PREVIEW_C else HOLD_NOT_FINITE_C


cdef inline int _violated(const double* values, const double* targets, double tol) noexcept:
    """Index of the first condition violated by more than ``tol`` (0 upper, 1 lower), or -1."""
    if values[0] - targets[0] < -tol:
        return 0
    if values[2] - targets[1] < -tol:
        return 1
    return -1


cdef int _project(
    PredictionKernel plan, const double* base, const double* direction,
    Py_ssize_t direction_stride, const double[:, :] d, double u0, double target_up,
    double target_lo, double u_max, double y_max, double c_direction, double tol,
    double bracket_width, int max_newton, double* result, int* active_out,
) except -1:
    """:meth:`prevlane.sampled.SampledPreviewCBF._project_python` in C: the nearest input to
    ``u0`` whose barriers after one held period meet both targets, by Newton steps and, where a
    step lands past the boundary (``H`` is not concave everywhere), bisection between that
    point and the previous iterate (``_bracket`` of the reference).

    ``plan`` predicts from the state after the hold, ``base + u direction`` (``direction`` =
    Gamma_u; the plan's response table must be ``C expm(A T) Gamma_u``), on the shifted preview
    ``d``. ``result`` = u, H_up, dH_up/du, H_lo, dH_lo/du; ``active_out``: the condition whose
    boundary u lies on (0 upper, 1 lower, -1 none). Returns the :class:`ProjectionCode`'s C
    value: FEASIBLE_C, EMPTY_C (no input meets the targets), NO_STOP_AFTER_HOLD_C or
    HOLD_NOT_FINITE_C (for these two the barriers in ``result`` are unset).
    """
    cdef double values[4]
    cdef double good[4]
    cdef double targets[2]
    cdef double u = u0, u_new, u_bad = NAN, mid, H, g
    cdef int code, it, i, direction_sign = 0, step_sign, outcome = EMPTY_C, active = -1
    targets[0] = target_up
    targets[1] = target_lo
    active_out[0] = -1
    code = _after_hold(plan, base, direction, direction_stride, d, u, y_max, c_direction, values)
    if code == NOT_IN_PREVIEW_C or code == NOT_FINITE_C:
        result[0] = u
        return _hold_failure(code)
    for it in range(2 * max_newton):
        i = _violated(values, targets, 0.0)
        if i < 0:
            outcome = FEASIBLE_C
            break
        H = values[2 * i]
        g = values[2 * i + 1]
        active = i
        if g == 0.0:
            break
        step_sign = 1 if g > 0.0 else -1
        if direction_sign != 0 and step_sign != direction_sign:
            break  # the two conditions pull apart: empty set
        direction_sign = step_sign
        u_new = u + (targets[i] + 0.5 * tol - H) / g
        if u_new > u_max or u_new < -u_max:
            u_new = copysign(u_max, u_new)
            if u_new == u:
                break
        u_bad = u
        u = u_new
        code = _after_hold(
            plan, base, direction, direction_stride, d, u, y_max, c_direction, values
        )
        if code == NOT_IN_PREVIEW_C or code == NOT_FINITE_C:
            result[0] = u
            active_out[0] = active
            return _hold_failure(code)
    if outcome == FEASIBLE_C and active >= 0 and values[2 * active] - targets[active] > tol:
        for i in range(4):
            good[i] = values[i]
        while good[2 * active] - targets[active] > tol and fabs(u - u_bad) > bracket_width:
            mid = 0.5 * (u_bad + u)
            code = _after_hold(
                plan, base, direction, direction_stride, d, mid, y_max, c_direction, values
            )
            if code == NOT_FINITE_C:
                result[0] = mid
                active_out[0] = active
                return HOLD_NOT_FINITE_C
            if code != NOT_IN_PREVIEW_C and _violated(values, targets, 0.0) < 0:
                u = mid
                for i in range(4):
                    good[i] = values[i]
            else:
                u_bad = mid
        for i in range(4):
            values[i] = good[i]
    result[0] = u
    active_out[0] = active
    for i in range(4):
        result[1 + i] = values[i]
    return outcome


cdef inline double _target(double h, double period, double gamma) noexcept:
    """:meth:`prevlane.sampled.SampledPreviewCBF._target` for ``alpha(h) = gamma h``."""
    cdef double target = h - period * (gamma * h)
    if h >= 0.0 and target < 0.0:
        return 0.0
    return target


def sampled_step(
    PredictionKernel now_plan, PredictionKernel next_plan, const double[:] x,
    const double[:, :] d, const double[:, :] d_after, const double[:] d_next,
    const double[:, :] free_map, const double[:] direction, double u0, double y_max,
    double period, double gamma, double u_max, double c_direction, double tol,
    double bracket_width, int max_newton,
):
    """:meth:`prevlane.sampled.SampledPreviewCBF.evaluate` compiled, for ``alpha(h) = gamma h``:
    a :class:`SampledStep`.

    ``d`` (N+1, l): the preview now; ``d_after``: the preview one period later, ``d_next`` its
    first sample; ``free_map`` (n, n + 2l): the state after the hold with ``u = 0`` is
    ``free_map [x; d(0); d_next]``; ``direction`` = Gamma_u (n,). The projection (``_project``)
    starts from ``u0`` and runs only when the prediction from ``x`` gives barriers (its code is
    AT_REST or FOUND).
    """
    cdef Outcome now
    cdef Py_ssize_t n = now_plan._n, nd = now_plan._nd, i, j
    cdef double acc
    cdef double result[5]
    cdef double* base
    cdef int code, active = -1
    cdef SampledStep step
    cdef Projection projection
    if (x.shape[0] != n or d.shape[1] != nd or d_after.shape[1] != nd or d_next.shape[0] != nd
            or free_map.shape[0] != n or free_map.shape[1] != n + 2 * nd
            or direction.shape[0] != n or next_plan._n != n or next_plan._nd != nd):
        raise ValueError("x, d, d_after, d_next, free_map and direction must match the plans")
    if next_plan._response == NULL:
        raise ValueError("the plan after the hold needs a one-column response table")
    now_plan._run(&x[0], x.strides[0], d, NULL, 0, 0.0, &now)
    step = SampledStep.__new__(SampledStep)
    step.prediction = _prediction(&now)
    if now.code == NOT_IN_PREVIEW_C or now.code == NOT_FINITE_C:
        step.h_up = step.h_lo = step.target_up = step.target_lo = NAN
        return step
    step.h_up = y_max - (now.y_stop if now.s > 0 else now.y)
    step.h_lo = y_max + (now.y_stop if now.s < 0 else now.y)
    step.target_up = _target(step.h_up, period, gamma)
    step.target_lo = _target(step.h_lo, period, gamma)
    base = <double*>malloc(n * sizeof(double))
    if base == NULL:
        raise MemoryError()
    try:
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc = acc + free_map[i, j] * x[j]
            for j in range(nd):
                acc = acc + free_map[i, n + j] * d[0, j] + free_map[i, n + nd + j] * d_next[j]
            base[i] = acc
        code = _project(next_plan, base, &direction[0], direction.strides[0], d_after, u0,
                        step.target_up, step.target_lo, u_max, y_max, c_direction, tol,
                        bracket_width, max_newton, result, &active)
    finally:
        free(base)
    projection = Projection.__new__(Projection)
    projection.code = _PROJECTION_MEMBERS[code]
    projection.u = result[0]
    projection.active = active
    if code == NO_STOP_AFTER_HOLD_C or code == HOLD_NOT_FINITE_C:
        projection.H_up = projection.dH_up = projection.H_lo = projection.dH_lo = NAN
    else:
        projection.H_up = result[1]
        projection.dH_up = result[2]
        projection.H_lo = result[3]
        projection.dH_lo = result[4]
    step.projection = projection
    return step


cdef inline double _py_max(double a, double b) noexcept:
    """Python's ``max(a, b)`` for floats: ``a`` unless ``b > a``."""
    return b if b > a else a


def sampled_filter_batch(
    tuple now_kernels, tuple next_kernels, const double[:, ::1] X, const double[:, :, :] tables,
    const Py_ssize_t[::1] steps, Py_ssize_t ratio, Py_ssize_t span, Py_ssize_t index,
    const double[:, ::1] free_map, const double[::1] direction, const double[::1] u_legacy,
    const double[::1] y_max, const double[::1] gamma, const double[::1] u_max,
    const double[::1] bracket_width, double period, double c_direction, double tol,
    int max_newton, double feasibility_tol, double intervention_tol,
    double[::1] u_out, double[::1] h_up_out, double[::1] h_lo_out, double[::1] t_stop_out,
    unsigned char[::1] done_out, unsigned char[::1] intervened_out,
):
    """The one-input exact :class:`prevlane.filter.SafetyFilter` over a
    :class:`prevlane.sampled.SampledPreviewCBF` (``alpha(h) = gamma h``) for ``B`` states at
    once: per row, what ``SafetyFilter.step`` computes on the path where the barrier is
    certified, its projection FEASIBLE and the interval clip non-empty (status OK), with the
    same operations in the same order (:func:`sampled_step`, ``SampledPreviewCBF._certified``,
    :func:`prevlane.qp.solve_interval`), so each row equals the one-by-one filter bit for bit.

    Row ``i``: state ``X[i]`` (n,) at step ``k = steps[i]`` (a row with ``steps[i] < 0`` is
    not evaluated: ``done_out[i] = 0``); preview ``tables[i, k : k + span : ratio]`` (N+1, l) (the
    strided view of :meth:`prevlane.schedule.PreviewSchedule.values`); the preview one period
    later is its rows from ``index`` on and ``d(t + period)`` its row ``index`` (the period
    lies on a knot of the grid); plans ``now_kernels[i]`` and ``next_kernels[i]``; raw legacy
    input ``u_legacy[i]``; ``y_max[i]`` (m), ``gamma[i]`` (1/s), ``u_max[i]``,
    ``bracket_width[i]`` (``BRACKET_TOL u_max``). Outputs (B,): the input ``u_out``, the
    barriers ``h_up_out``, ``h_lo_out`` (m), the stopping time ``t_stop_out`` (s),
    ``intervened_out`` (``|u - sat(k)| > intervention_tol``) and ``done_out``: 1 where the row
    took that path; 0 where it did not (a non-finite legacy input or state, no stop in the
    preview, an empty or non-finite projection, an empty interval), whose other outputs are
    unset: the caller runs the filter itself for those rows.
    """
    cdef Py_ssize_t B = X.shape[0], n = X.shape[1], nd = tables.shape[2], i, j, k
    cdef PredictionKernel now_plan, next_plan
    cdef Outcome now
    cdef const double[:, :] d
    cdef const double[:, :] d_after
    cdef double result[5]
    cdef double base[64]
    cdef double gradients[2]
    cdef double slacks[2]
    cdef double k0, um, saturated, h_up, h_lo, t_up, t_lo, acc, u_ref, moved, lo, hi, gi, bi
    cdef double bound, u
    cdef int code, active, row, empty
    if n > 64:
        raise ValueError(f"sampled_filter_batch handles up to 64 states, got {n}")
    if (len(now_kernels) != B or len(next_kernels) != B or tables.shape[0] != B
            or u_legacy.shape[0] != B or y_max.shape[0] != B or gamma.shape[0] != B
            or u_max.shape[0] != B or bracket_width.shape[0] != B or u_out.shape[0] != B
            or h_up_out.shape[0] != B or h_lo_out.shape[0] != B or t_stop_out.shape[0] != B
            or done_out.shape[0] != B or intervened_out.shape[0] != B or steps.shape[0] != B):
        raise ValueError("every per-row argument must have B rows")
    if (free_map.shape[0] != n or free_map.shape[1] != n + 2 * nd or direction.shape[0] != n
            or index < 0 or index >= span):
        raise ValueError("free_map, direction and index must match the states and tables")
    for i in range(B):
        if steps[i] + span > tables.shape[1]:
            raise ValueError(f"row {i}: step {steps[i]} lies beyond its table of previews")
    for i in range(B):
        done_out[i] = 0
        k = steps[i]
        if k < 0:
            continue
        k0 = u_legacy[i]
        if not isfinite(k0):
            continue
        now_plan = <PredictionKernel>now_kernels[i]
        next_plan = <PredictionKernel>next_kernels[i]
        if now_plan._n != n or now_plan._nd != nd or next_plan._n != n or next_plan._nd != nd \
                or next_plan._response == NULL:
            raise ValueError(f"the plans of row {i} do not match the states and tables")
        um = u_max[i]
        saturated = -um if k0 < -um else (um if k0 > um else k0)
        d = tables[i, k:k + span:ratio, :]
        now_plan._run(&X[i, 0], sizeof(double), d, NULL, 0, 0.0, &now)
        if now.code == NOT_IN_PREVIEW_C or now.code == NOT_FINITE_C:
            continue
        h_up = y_max[i] - (now.y_stop if now.s > 0 else now.y)
        h_lo = y_max[i] + (now.y_stop if now.s < 0 else now.y)
        t_up = _target(h_up, period, gamma[i])
        t_lo = _target(h_lo, period, gamma[i])
        for row in range(n):
            acc = 0.0
            for j in range(n):
                acc = acc + free_map[row, j] * X[i, j]
            for j in range(nd):
                acc = acc + free_map[row, n + j] * d[0, j] + free_map[row, n + nd + j] * d[index, j]
            base[row] = acc
        d_after = d[index:, :]
        active = -1
        code = _project(next_plan, base, &direction[0], sizeof(double), d_after, saturated,
                        t_up, t_lo, um, y_max[i], c_direction, tol, bracket_width[i],
                        max_newton, result, &active)
        if code != FEASIBLE_C:
            continue
        # SampledPreviewCBF._certified: the tangent rows at u_ref (the verified input)
        u_ref = result[0]
        gradients[0] = result[2]
        gradients[1] = result[4]
        slacks[0] = _py_max(result[1] - t_up, 0.0)
        slacks[1] = _py_max(result[3] - t_lo, 0.0)
        if active >= 0:
            slacks[active] = 0.0
            moved = 1.0 if u_ref > saturated else -1.0
            if not gradients[active] * moved > 0.0:
                gradients[active] = moved
        # prevlane.qp.solve_interval(saturated, rows, bounds, um), rows g_r = -gradients[r]
        lo = -um
        hi = um
        empty = 0
        for row in range(2):
            gi = -gradients[row]
            bi = slacks[row] - gradients[row] * u_ref
            if gi > 0.0:
                bound = bi / gi
                if bound < hi:
                    hi = bound
            elif gi < 0.0:
                bound = bi / gi
                if bound > lo:
                    lo = bound
            elif bi < 0.0:
                empty = 1
                break
        if empty:
            continue
        if lo > hi:
            if lo - hi > feasibility_tol * um:
                continue
            u = hi
        else:
            u = lo if saturated < lo else (hi if saturated > hi else saturated)
        u_out[i] = u
        h_up_out[i] = h_up
        h_lo_out[i] = h_lo
        t_stop_out[i] = now.t_stop
        intervened_out[i] = fabs(u - saturated) > intervention_tol
        done_out[i] = 1
