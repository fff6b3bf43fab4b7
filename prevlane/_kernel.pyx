# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled braking prediction: the per-step part of :meth:`prevlane.prediction.BrakingPlan.predict`.

The same algorithm as the pure-Python reference ``BrakingPlan.predict_python`` (which the tests
compare it with on random systems and previews), on the same precomputed matrices: the sign
search over the knots of each chunk, the interior-minimum check for a crossing that enters and
leaves inside one cell, the safeguarded Halley refinement on the cell's Taylor polynomial and
``c_T`` by Horner. Rows are evaluated lazily, knot by knot, instead of as one matrix product.
"""

from libc.math cimport copysign, fabs, isfinite, sqrt, INFINITY, NAN

import numpy as np

cdef double ROOT_TOL = 1e-13
cdef double LAST_STEP = 2e-5
cdef int MAX_ITER = 200

#: Outcome codes of ``predict`` (mirrored in prevlane.prediction).
AT_REST = 0
FOUND = 1
NOT_IN_PREVIEW = 2
NOT_FINITE = 3


cdef inline double _dot(const double* row, const double* z, Py_ssize_t w) noexcept nogil:
    cdef double acc = 0.0
    cdef Py_ssize_t i
    for i in range(w):
        acc += row[i] * z[i]
    return acc


cdef inline double _horner(const double* coeffs, int count, double sigma) noexcept nogil:
    cdef double value = 0.0
    cdef int j
    for j in range(count - 1, -1, -1):
        value = value * sigma + coeffs[j]
    return value


cdef inline void _derivatives(
    const double* coeffs, int count, double sigma,
    double* value, double* rate, double* accel, double* jerk,
) noexcept nogil:
    """y and its first three derivatives (scaled by 1, 1, 1/2, 1/6) by one Horner pass."""
    cdef double v = 0.0, r = 0.0, a = 0.0, k = 0.0
    cdef int j
    for j in range(count - 1, -1, -1):
        k = k * sigma + a
        a = a * sigma + r
        r = r * sigma + v
        v = v * sigma + coeffs[j]
    value[0] = v
    rate[0] = r
    accel[0] = a
    jerk[0] = k


cdef int _interior_minimum(
    const double* coeffs, int count, int s, double h, double* sigma_out, double* f_out
) noexcept nogil:
    """1 and ``(sigma, s ydot(sigma))`` if the minimum of ``s ydot`` in ``(0, h)`` is <= 0."""
    cdef double lo = 0.0, hi = h, sigma = 0.5 * h
    cdef double value, rate, accel, jerk, g, step, candidate
    cdef int it
    for it in range(MAX_ITER):
        _derivatives(coeffs, count, sigma, &value, &rate, &accel, &jerk)
        g = s * accel
        if s * rate <= 0.0:
            sigma_out[0] = sigma
            f_out[0] = s * rate
            return 1
        if g < 0.0:
            lo = sigma
        else:
            hi = sigma
        step = accel / (3.0 * jerk) if jerk != 0.0 else INFINITY
        candidate = sigma - step
        if not (lo < candidate < hi):
            candidate = 0.5 * (lo + hi)
        if hi - lo <= ROOT_TOL or fabs(candidate - sigma) <= ROOT_TOL:
            return 0
        sigma = candidate
    return 0


cdef void _stop_in_cell(
    const double* coeffs, int count, int s, double h, double f_lo, double f_hi,
    double* sigma_out, double* y_out,
) noexcept nogil:
    """First root of ydot in [0, h] and y there (see prediction._stop_in_cell)."""
    cdef double lo = 0.0, hi = h, slope, curv, sigma, disc, q, r1, r2, r
    cdef double value, rate, accel, jerk, f, d1, denominator, step, candidate
    cdef int it
    if f_hi == 0.0:
        sigma_out[0] = h
        y_out[0] = _horner(coeffs, count, h)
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
        _derivatives(coeffs, count, sigma, &value, &rate, &accel, &jerk)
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
            y_out[0] = _horner(coeffs, count, candidate)
            return
        sigma = candidate
    sigma_out[0] = sigma
    y_out[0] = _horner(coeffs, count, sigma)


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

    def predict(self, const double[:] x, const double[:, :] d, const double[:] direction=None,
                double u=0.0):
        """``(code, s, y, ydot, t_stop, y_stop, c_t, cell, sigma)`` from state ``x`` (n,), or
        ``x + u * direction`` if ``direction`` (n,) is given, and preview samples ``d`` (N+1, l);
        codes AT_REST, FOUND, NOT_IN_PREVIEW, NOT_FINITE. ``c_t`` is NaN without a one-column
        response table."""
        cdef Py_ssize_t n = self._n, nd = self._nd
        cdef int count = self._count
        cdef double* z = &self._z[0]
        cdef double* coeffs = &self._coeffs[0]
        cdef double* x_end = &self._x_end[0]
        cdef long* meta = &self._meta[0]
        cdef Py_ssize_t c, i, j, k, first, size, d_first, d_count, w, acc, cell
        cdef const double* rows
        cdef const double* taylor
        cdef double ydot, y, previous, current, a_start, a_end, h, f_hi, sigma, y_stop, c_t
        cdef int s, dips, hit
        if x.shape[0] != n or d.shape[1] != nd:
            raise ValueError(f"x must have {n} entries and d {nd} column(s)")
        if direction is not None:
            if direction.shape[0] != n:
                raise ValueError(f"direction must have {n} entries")
            for i in range(n):
                x_end[i] = x[i] + u * direction[i]
        else:
            for i in range(n):
                x_end[i] = x[i]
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
                if not isfinite(ydot):
                    return (NOT_FINITE, 0, NAN, ydot, NAN, NAN, NAN, -1, NAN)
                y = _dot(rows + (size + 1) * w, z, w)
                if ydot == 0.0:
                    return (AT_REST, 0, y, ydot, 0.0, y, NAN, -1, 0.0)
                s = 1 if ydot > 0.0 else -1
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
                        hit = _interior_minimum(coeffs, count, s, h, &h, &f_hi)
                    if hit:
                        _stop_in_cell(coeffs, count, s, h, previous, f_hi, &sigma, &y_stop)
                        if self._response != NULL:
                            c_t = _horner(self._response + cell * count, count, sigma)
                        else:
                            c_t = NAN
                        return (FOUND, s, y, ydot, self._knots[cell] + sigma, y_stop, c_t, cell,
                                sigma)
                previous = current
            for i in range(n):
                x_end[i] = _dot(rows + (size + 2 + i) * w, z, w)
        return (NOT_IN_PREVIEW, s, y, ydot, NAN, NAN, NAN, -1, NAN)
