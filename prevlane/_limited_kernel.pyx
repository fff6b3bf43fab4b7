# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True, initializedcheck=False
"""Compiled per-step evaluation of :class:`prevlane.limited.LimitedPreviewCBF` on a plan
(:class:`prevlane._limited_plan._Plan`).

The same algorithm as the pure-Python reference :class:`prevlane._limited_step._Step` (which
``tests/core/test_limited_kernel.py`` compares it with on many random states), on the same
precomputed arrays and with the same steps: the chunk products for the centre rows
(``docs/limited_preview.md`` section 2), the suprema of ``V_i`` over the knots and the cells
with a local maximum refined on the cell's polynomial (section 5), the tail certificate
(section 6) and the projection by Newton cuts (section 5). The differences are in the order of
floating-point sums only: a chunk's matrix is applied column by column over the rows each
preview sample reaches (a knot depends on the samples before it only, so most of a chunk's
matrix is zero; the plans it runs on have short chunks,
:data:`prevlane._limited_plan.KERNEL_CHUNK_SAMPLES`, which leave fewer products), and a cell's
polynomial is a loop instead of a product. The centre rows of the last state, preview and
inputs in flight are kept, so the recovery input after an evaluation does not recompute them.
It runs for ``alpha(h) = gamma h``; the outcome codes are those of :mod:`prevlane._limited_step`.
"""

from libc.math cimport fabs, isnan, signbit, sqrt, INFINITY, NAN

from prevlane._polynomial cimport derivatives, horner, interior_minimum

from itertools import accumulate

import numpy as np

from prevlane._limited_step import (
    CERTIFIED as _CERTIFIED,
    EMPTY as _EMPTY,
    MAX_CUTS as _MAX_CUTS,
    NO_STOP_AFTER_HOLD as _NO_STOP_AFTER_HOLD,
    NO_STOP_NOW as _NO_STOP_NOW,
    NOT_FINITE as _NOT_FINITE,
    ROOT_TOL as _ROOT_TOL,
    SUP_TOL as _SUP_TOL,
)
from prevlane.cell_roots import ROOT_TOL as _CELL_ROOT_TOL

cdef double SUP_TOL = _SUP_TOL
cdef double ROOT_TOL = _ROOT_TOL
cdef double CELL_ROOT_TOL = _CELL_ROOT_TOL
cdef int MAX_CUTS = _MAX_CUTS
cdef int CERTIFIED = _CERTIFIED
cdef int EMPTY = _EMPTY
cdef int NO_STOP_NOW = _NO_STOP_NOW
cdef int NO_STOP_AFTER_HOLD = _NO_STOP_AFTER_HOLD
cdef int NOT_FINITE = _NOT_FINITE
# most coefficients of a cell's polynomial (the Taylor order plus 3)
DEF MAX_WIDTH = 64


cdef inline double pymax(double a, double b) noexcept nogil:
    # Python's max(a, b): the first unless the second is larger
    return b if b > a else a


cdef inline double pymin(double a, double b) noexcept nogil:
    return b if b < a else a


cdef inline bint same_bits(double a, double b) noexcept nogil:
    # equal and of the same sign (0.0 and -0.0 differ; NaN is never the same)
    return a == b and signbit(a) == signbit(b)


cdef struct Sup:
    double value
    Py_ssize_t cell
    double offset


cdef double hermite_root(double h, double f0, double f1, double g0, double g1) noexcept nogil:
    """:func:`prevlane._limited_step._hermite_root`."""
    cdef double t = f0 / (f0 - f1)
    cdef double a0 = h * g0, a1 = h * g1, t2, value, slope
    cdef int it
    for it in range(2):
        t2 = t * t
        value = ((2.0 * t2 * t - 3.0 * t2 + 1.0) * f0
                 + (t2 * t - 2.0 * t2 + t) * a0
                 + (3.0 * t2 - 2.0 * t2 * t) * f1
                 + (t2 * t - t2) * a1)
        slope = ((6.0 * t2 - 6.0 * t) * (f0 - f1)
                 + (3.0 * t2 - 4.0 * t + 1.0) * a0
                 + (3.0 * t2 - 2.0 * t) * a1)
        if slope == 0.0:
            break
        t = pymin(pymax(t - value / slope, 0.0), 1.0)
    return t * h


cdef void stationary(const double* c, int width, double lo, double hi, double f_lo,
                     double f_hi, double guess, bint has_guess,
                     double* sigma_out, double* value_out) noexcept nogil:
    """:func:`prevlane._limited_step._stationary`."""
    cdef double sigma, step, candidate
    cdef double d[4]
    cdef int it
    if f_hi == 0.0:
        sigma_out[0] = hi
        value_out[0] = horner(c, width, hi)
        return
    if f_lo == 0.0:
        sigma_out[0] = lo
        value_out[0] = horner(c, width, lo)
        return
    sigma = guess if has_guess else lo + (hi - lo) * f_lo / (f_lo - f_hi)
    for it in range(100):
        derivatives(c, width, sigma, d)
        if d[1] > 0.0:
            lo = sigma
        elif d[1] < 0.0:
            hi = sigma
        else:
            sigma_out[0] = sigma
            value_out[0] = d[0]
            return
        step = d[1] / (2.0 * d[2]) if d[2] != 0.0 else INFINITY
        candidate = sigma - step
        if not (lo <= candidate and candidate <= hi):
            candidate = 0.5 * (lo + hi)
            step = sigma - candidate
        if fabs(step) <= ROOT_TOL or hi - lo <= ROOT_TOL:
            sigma_out[0] = candidate
            value_out[0] = d[0] - step * (d[1] - step * d[2])
            return
        sigma = candidate
    sigma_out[0] = sigma
    value_out[0] = horner(c, width, sigma)


cdef class LimitedKernel:
    """The per-step evaluation of one plan, compiled (built from a
    :class:`prevlane._limited_plan._Plan` and the barrier's tail modes; shared like the plan).

    :meth:`evaluate` returns the tuple of :meth:`prevlane._limited_step._Step.outcome`,
    :meth:`recovery_margins` the two margins of
    :meth:`prevlane._limited_step._Step.recovery_margin`. Each call runs in C with the GIL
    held, start to end, so threads sharing a kernel (and its work buffers) take turns.
    """

    cdef Py_ssize_t n, q, nd, nH, cells, stride, after_start, width, order, n_chunks, p
    cdef double beta, ub, bb, gg, bg, level0, level1
    # chunks: matrix (column major), its rows, columns, sample slice, first cell, cell count,
    # offsets into the matrix and z buffers, and per column the rows it reaches
    cdef double[::1] mats
    cdef Py_ssize_t[::1] ch_rows, ch_cols, ch_s0, ch_s1, ch_first, ch_count, ch_mat, ch_z
    cdef Py_ssize_t[::1] col_lo, col_hi
    cdef double[:, ::1] c_rows, b_rows, k_now, k_after, inv_slope
    cdef signed char[:, ::1] slope_sign
    cdef double[:, :, ::1] t_now, t_after, t_b
    cdef double[::1] cores, knots, lengths, c_row, ca_row, cbd_row
    cdef Py_ssize_t[::1] core_at, chunk_of
    cdef double[:, ::1] tail_gain
    cdef double[::1] tail_shift, tail_beta, tail_gamma
    # per-step work: the centre rows, the chunks' z vectors, the cores computed this step
    cdef double[:, ::1] qrows
    cdef double[::1] zbuf, core_buf, state, work, tail_base
    # the V rows of both bounds (2 x 5 rows of cells + 1) formed by sups
    cdef double[::1] vbuf
    cdef long[::1] core_stamp
    cdef long stamp
    # the inputs of the last prepare and whether its prediction was finite
    cdef double[::1] last_x, last_flight, last_samples
    cdef bint prepared, last_finite
    cdef double aa, ab, ag

    def __init__(self, plan, modes):
        cdef Py_ssize_t k, t, col, count, offset
        self.n = plan.c_row.size
        self.q = plan.chunks[0].matrix.shape[1] - self.n - (
            plan.chunks[0].sample_stop - plan.chunks[0].sample_start)
        self.nd = plan.cbd_row.size
        self.cells = plan.cells
        self.stride = plan.cells + 1
        self.after_start = plan.after_start
        self.width = plan.t_b.shape[2]
        if self.width > MAX_WIDTH:
            raise ValueError(f"a cell polynomial of {self.width} coefficients exceeds {MAX_WIDTH}")
        self.order = plan.order
        self.p = modes.p
        self.beta = modes.beta
        self.ub = plan.ub
        self.bb, self.gg, self.bg = plan.tail_products
        self.level0, self.level1 = plan.tail_level
        chunks = plan.chunks
        self.n_chunks = len(chunks)
        self.ch_rows = np.array([c.matrix.shape[0] for c in chunks], dtype=np.intp)
        self.ch_cols = np.array([c.matrix.shape[1] for c in chunks], dtype=np.intp)
        self.ch_s0 = np.array([c.sample_start for c in chunks], dtype=np.intp)
        self.ch_s1 = np.array([c.sample_stop for c in chunks], dtype=np.intp)
        self.ch_first = np.array([c.first for c in chunks], dtype=np.intp)
        self.ch_count = np.array([c.count for c in chunks], dtype=np.intp)
        sizes = [c.matrix.size for c in chunks]
        columns = [c.matrix.shape[1] for c in chunks]
        # offsets of each chunk's matrix in `mats` and of its z vector in `zbuf` (the chunks'
        # columns in order; also the index of its first column in `col_lo` and `col_hi`)
        self.ch_mat = np.array(list(accumulate(sizes, initial=0))[: len(sizes)], dtype=np.intp)
        self.ch_z = np.array(list(accumulate(columns, initial=0))[: len(columns)], dtype=np.intp)
        # each matrix with its rows cell by cell (the five rows of a cell together, then the
        # state at the chunk's end), column by column: a preview sample reaches the rows of the
        # cells from the one it enters on, one contiguous run per column
        mats, lows, highs = [], [], []
        for c in chunks:
            count = c.count
            order = [t * count + k for k in range(count) for t in range(5)]
            order += list(range(5 * count, c.matrix.shape[0]))
            matrix = c.matrix[order]
            mats.append(matrix.ravel(order="F"))
            for col in range(matrix.shape[1]):
                rows_nz = np.flatnonzero(matrix[:, col])
                if rows_nz.size:
                    lows.append(int(rows_nz[0]))
                    highs.append(int(rows_nz[rows_nz.size - 1]) + 1)
                else:
                    lows.append(0)
                    highs.append(0)
        self.mats = np.concatenate(mats)
        self.col_lo = np.array(lows, dtype=np.intp)
        self.col_hi = np.array(highs, dtype=np.intp)
        self.c_rows = np.ascontiguousarray(plan.c, dtype=float)
        self.b_rows = np.ascontiguousarray(plan.b, dtype=float)
        self.k_now = np.ascontiguousarray(plan.k_now, dtype=float)
        self.k_after = np.ascontiguousarray(plan.k_after, dtype=float)
        self.inv_slope = np.ascontiguousarray(plan.inv_slope, dtype=float)
        self.slope_sign = np.ascontiguousarray(
            np.where(plan.rising, 1, np.where(plan.falling, -1, 0)), dtype=np.int8)
        self.t_now = np.ascontiguousarray(plan.t_now, dtype=float)
        self.t_after = np.ascontiguousarray(plan.t_after, dtype=float)
        self.t_b = np.ascontiguousarray(plan.t_b, dtype=float)
        self.knots = np.ascontiguousarray(plan.knots, dtype=float)
        self.lengths = np.ascontiguousarray(plan.lengths, dtype=float)
        self.c_row = np.ascontiguousarray(plan.c_row, dtype=float)
        self.ca_row = np.ascontiguousarray(plan.ca_row, dtype=float)
        self.cbd_row = np.ascontiguousarray(plan.cbd_row, dtype=float)
        self.chunk_of = np.ascontiguousarray(plan.chunk_of, dtype=np.intp)
        # each cell's Taylor rows of the centre output (the first order + 1; the two padding
        # rows are zero), row by row
        offsets, parts = [], []
        offset = 0
        for k in range(self.cells):
            core = np.ascontiguousarray(plan.taylor_core[k][: self.order + 1], dtype=float)
            offsets.append(offset)
            parts.append(core.ravel())
            offset += core.size
        self.core_at = np.array(offsets, dtype=np.intp)
        self.cores = np.concatenate(parts) if parts else np.zeros(0)
        self.nH = plan.tail_gain.shape[0]
        self.tail_gain = np.ascontiguousarray(plan.tail_gain, dtype=float).reshape(self.nH, self.n)
        self.tail_shift = np.ascontiguousarray(plan.tail_shift, dtype=float).reshape(self.nH)
        self.tail_beta = np.ascontiguousarray(plan.tail_beta, dtype=float).reshape(self.nH)
        self.tail_gamma = np.ascontiguousarray(plan.tail_gamma, dtype=float).reshape(self.nH)
        self.qrows = np.zeros((5, self.stride))
        self.vbuf = np.zeros(10 * self.stride)
        self.zbuf = np.zeros(max(int(np.sum(self.ch_cols)), 1))
        self.core_buf = np.zeros(max(self.cells * self.width, 1))
        self.core_stamp = np.zeros(max(self.cells, 1), dtype=np.int_)
        self.stamp = 0
        self.state = np.zeros(self.n)
        self.work = np.zeros(max(int(np.max(self.ch_rows)), 1))
        self.tail_base = np.zeros(max(self.nH, 1))
        self.last_x = np.zeros(self.n)
        self.last_flight = np.zeros(max(self.q, 1))
        self.last_samples = np.zeros(0)
        self.prepared = False
        self.last_finite = False

    # -- the centre rows ----------------------------------------------------------------------

    cdef bint prepare(self, const double[:] x, const double[:] samples,
                      const double[:] flight) noexcept:
        """The centre rows of state ``x``, the chunks' z vectors and the tail products; False
        when the state at the end of the horizon is not finite. Inputs bit for bit those of
        the last call (the recovery input after an evaluation) reuse its results."""
        cdef Py_ssize_t n = self.n, q = self.q, j, size = samples.shape[0]
        cdef bint same = self.prepared and size == self.last_samples.shape[0]
        j = 0
        while same and j < n:
            same = same_bits(x[j], self.last_x[j])
            j += 1
        j = 0
        while same and j < q:
            same = same_bits(flight[j], self.last_flight[j])
            j += 1
        j = 0
        while same and j < size:
            same = same_bits(samples[j], self.last_samples[j])
            j += 1
        if same:
            return self.last_finite
        if size != self.last_samples.shape[0]:
            self.last_samples = np.empty(size)
        for j in range(n):
            self.last_x[j] = x[j]
        for j in range(q):
            self.last_flight[j] = flight[j]
        for j in range(size):
            self.last_samples[j] = samples[j]
        self.prepared = False  # until this call completes
        self.last_finite = self.compute(x, samples, flight)
        self.prepared = True
        return self.last_finite

    cdef bint compute(self, const double[:] x, const double[:] samples,
                      const double[:] flight) noexcept:
        """:meth:`prepare` without the reuse."""
        cdef Py_ssize_t n = self.n, q = self.q, ch, j, k, t, r, rows, cols, count, first
        cdef Py_ssize_t zoff, moff, s0, s1
        cdef double zl, total
        cdef double* out = &self.work[0]
        cdef const double* col
        for j in range(n):
            self.state[j] = x[j]
        self.stamp += 1
        for ch in range(self.n_chunks):
            rows, cols = self.ch_rows[ch], self.ch_cols[ch]
            count, first = self.ch_count[ch], self.ch_first[ch]
            zoff, moff = self.ch_z[ch], self.ch_mat[ch]
            s0, s1 = self.ch_s0[ch], self.ch_s1[ch]
            for j in range(n):
                self.zbuf[zoff + j] = self.state[j]
            for j in range(q):
                self.zbuf[zoff + n + j] = flight[j]
            for j in range(s1 - s0):
                self.zbuf[zoff + n + q + j] = samples[s0 + j]
            for r in range(rows):
                out[r] = 0.0
            for j in range(cols):
                zl = self.zbuf[zoff + j]
                col = &self.mats[moff + j * rows]
                for r in range(self.col_lo[zoff + j], self.col_hi[zoff + j]):
                    out[r] += col[r] * zl
            for k in range(count):
                for t in range(5):
                    self.qrows[t, first + k] = out[5 * k + t] + self.c_rows[t, first + k]
            for j in range(n):
                self.state[j] = out[5 * count + j]
        total = 0.0
        for j in range(n):
            total += self.state[j]
        if not (total - total == 0.0):
            return False
        total = 0.0
        for j in range(n):
            total += self.c_row[j] * self.state[j]
        # the centre rows: the products plus the centre's constant rows (rows 1-4 at the end
        # are padding, 0 plus their constant)
        self.qrows[0, self.cells] = total + self.c_rows[0, self.cells]
        for t in range(1, 5):
            self.qrows[t, self.cells] = 0.0 + self.c_rows[t, self.cells]
        # the tail: base = tail_gain x(S) + tail_shift and its products
        self.aa = self.ab = self.ag = 0.0
        for r in range(self.nH):
            total = 0.0
            for j in range(n):
                total += self.tail_gain[r, j] * self.state[j]
            self.tail_base[r] = total + self.tail_shift[r]
        for r in range(self.nH):
            self.aa += self.tail_base[r] * self.tail_base[r]
            self.ab += self.tail_base[r] * self.tail_beta[r]
            self.ag += self.tail_base[r] * self.tail_gamma[r]
        return True

    cdef inline double value(self, bint now, int i, Py_ssize_t t, Py_ssize_t k,
                             double u) noexcept nogil:
        """``V_i`` row ``t`` at knot ``k``: braking from ``tau_d`` (``now``) or ``u`` held."""
        cdef double s = 1.0 if i == 0 else -1.0
        if now:
            return s * self.qrows[t, k] + self.k_now[t, k]
        return s * (self.qrows[t, k] + self.b_rows[t, k] * u) + self.k_after[t, k]

    cdef void coefficients(self, bint now, int i, Py_ssize_t cell, double u,
                           double* out) noexcept nogil:
        """``V_i``'s polynomial on ``cell`` (width coefficients, increasing powers)."""
        cdef Py_ssize_t w = self.width, j, l, cols, chunk, zoff, base
        cdef double s = 1.0 if i == 0 else -1.0, total
        cdef double* core = &self.core_buf[cell * w]
        if self.core_stamp[cell] != self.stamp:
            chunk = self.chunk_of[cell]
            cols, zoff = self.ch_cols[chunk], self.ch_z[chunk]
            base = self.core_at[cell]
            for j in range(self.order + 1):
                total = 0.0
                for l in range(cols):
                    total += self.cores[base + j * cols + l] * self.zbuf[zoff + l]
                core[j] = total
            for j in range(self.order + 1, w):
                core[j] = 0.0
            self.core_stamp[cell] = self.stamp
        if now:
            for j in range(w):
                out[j] = s * core[j] + self.t_now[i, cell, j]
        else:
            for j in range(w):
                out[j] = s * core[j] + self.t_after[i, cell, j] + u * self.t_b[i, cell, j]

    # -- suprema ------------------------------------------------------------------------------

    cdef void sups(self, bint now, Py_ssize_t start, double u, Sup* best) noexcept:
        """:meth:`prevlane._limited_step._Step.sups` for both bounds: the largest knot value
        (the first on ties) unless a cell's local maximum is larger (the first such cell of
        the largest value), as the reference finds them."""
        cdef int i
        cdef Py_ssize_t k, t, stop, cells = self.cells, stride = self.stride
        cdef double w, f_lo, f_hi, g_lo, g_hi
        cdef const double* qt
        cdef const double* bt
        cdef const double* kt
        cdef double* up
        cdef double* lo
        cdef double* rows
        cdef Sup inner
        # V_up = s (q + b u) + k_after with s = 1 and V_lo with s = -1 (or braking from now),
        # row by row: 0 at the knots, 1-4 at the cells' ends
        for t in range(5):
            stop = cells + 1 if t == 0 else cells
            qt = &self.qrows[t, 0]
            bt = &self.b_rows[t, 0]
            kt = &self.k_now[t, 0] if now else &self.k_after[t, 0]
            up = &self.vbuf[t * stride]
            lo = &self.vbuf[(5 + t) * stride]
            if now:
                for k in range(start, stop):
                    up[k] = qt[k] + kt[k]
                    lo[k] = -qt[k] + kt[k]
            else:
                for k in range(start, stop):
                    w = qt[k] + bt[k] * u
                    up[k] = w + kt[k]
                    lo[k] = -w + kt[k]
        for i in range(2):
            rows = &self.vbuf[5 * i * stride]
            best[i].value = rows[start]
            best[i].cell = start
            best[i].offset = 0.0
            for k in range(start + 1, cells + 1):
                if rows[k] > best[i].value:
                    best[i].value = rows[k]
                    best[i].cell = k
            inner.value = -INFINITY
            inner.cell = -1
            inner.offset = 0.0
            for k in range(start, cells):
                f_lo, f_hi = rows[stride + k], rows[2 * stride + k]
                g_lo, g_hi = rows[3 * stride + k], rows[4 * stride + k]
                # V' from + to -, or V'' changing sign (a possible dip or bump)
                if (f_lo > 0.0 and not f_hi > 0.0) or ((g_lo > 0.0) != (g_hi > 0.0)):
                    self.cell_max(now, i, k, u, f_lo, f_hi, g_lo, g_hi, &inner)
            if inner.cell >= 0 and inner.value > best[i].value:
                best[i] = inner

    cdef void cell_max(self, bint now, int i, Py_ssize_t c, double u, double f_lo,
                       double f_hi, double g_lo, double g_hi, Sup* inner) noexcept:
        """A local maximum of ``V_i`` inside cell ``c`` (``V'`` and ``V''`` at its ends given)
        that exceeds ``inner``: ``V'`` from + to -, a dip of ``V'`` below 0 or a bump above."""
        cdef int kind
        cdef double h, sigma, val, guess
        cdef double coeffs[MAX_WIDTH]
        cdef bint found = True
        if f_lo > 0.0 and f_hi <= 0.0:
            kind = 0
        elif f_lo > 0.0 and g_lo < 0.0 and 0.0 < g_hi:
            kind = 1
        elif f_hi < 0.0 and g_lo > 0.0 and 0.0 > g_hi:
            kind = 2
        else:
            return
        h = self.lengths[c]
        self.coefficients(now, i, c, u, coeffs)
        if kind == 0:
            guess = hermite_root(h, f_lo, f_hi, g_lo, g_hi)
            stationary(coeffs, self.width, 0.0, h, f_lo, f_hi, guess, True, &sigma, &val)
        elif kind == 1:
            found = interior_minimum(coeffs, self.width, 1.0, h, CELL_ROOT_TOL, &sigma, &val)
            if found:
                stationary(coeffs, self.width, 0.0, sigma, f_lo, val, 0.0, False, &sigma, &val)
        else:
            found = interior_minimum(coeffs, self.width, -1.0, h, CELL_ROOT_TOL, &sigma, &val)
            if found:
                stationary(coeffs, self.width, sigma, h, -val, f_hi, 0.0, False, &sigma, &val)
        if found and val > inner[0].value:
            inner[0].value = val
            inner[0].cell = c
            inner[0].offset = sigma

    cdef double slope(self, int i, Sup where) noexcept:
        """``d V_i / du`` at ``where``: ``s b(sigma)``."""
        cdef double s = 1.0 if i == 0 else -1.0
        if where.offset == 0.0:
            return s * self.b_rows[0, where.cell]
        return s * horner(&self.t_b[0, where.cell, 0], self.width, where.offset)

    # -- the tail -----------------------------------------------------------------------------

    cdef inline double level(self, int i) noexcept nogil:
        return self.level0 if i == 0 else self.level1

    cdef double tail_norm(self, int i, double u) noexcept nogil:
        cdef double s = 1.0 if i == 0 else -1.0
        cdef double square = (self.aa + u * u * self.bb + self.gg
                              + 2.0 * (u * self.ab + s * self.ag + s * u * self.bg))
        return sqrt(pymax(square, 0.0))

    cdef bint tail(self, bint now, int i, double u, double* cap) noexcept nogil:
        """:meth:`prevlane._limited_step._Step.tail`: certified, and the cap in ``cap``."""
        cdef double lvl = self.level(i) + self.beta * self.tail_norm(i, u)
        if self.p == 0:
            cap[0] = lvl
            return True
        if lvl > 0.0 or (self.p == 2 and self.value(now, i, 2, self.cells - 1, u) > 0.0):
            cap[0] = INFINITY
            return False
        cap[0] = -INFINITY
        return True

    cdef bint tail_interval(self, int i, double top, double* lo_out, double* hi_out) noexcept nogil:
        """:meth:`prevlane._limited_step._Step.tail_interval`: False when there is none."""
        cdef double s = 1.0 if i == 0 else -1.0
        cdef double limit, aa, ab, bb, radius, excess, disc, root, lo, hi, offset, gain
        cdef Py_ssize_t last
        limit = (top - self.level(i)) if self.p == 0 else -self.level(i)
        if self.beta == 0.0:
            if not limit >= 0.0:
                return False
            lo, hi = -INFINITY, INFINITY
        else:
            # _interval_of_ball(aa + 2 s ag + gg, ab + s bg, bb, limit / beta)
            aa = self.aa + 2.0 * s * self.ag + self.gg
            ab = self.ab + s * self.bg
            bb = self.bb
            radius = limit / self.beta
            if radius < 0.0:
                return False
            excess = aa - radius * radius
            if bb == 0.0:
                if not excess <= 0.0:
                    return False
                lo, hi = -INFINITY, INFINITY
            else:
                disc = ab * ab - bb * excess
                if disc < 0.0:
                    return False
                root = sqrt(disc)
                lo, hi = (-ab - root) / bb, (-ab + root) / bb
        if self.p != 2:
            lo_out[0], hi_out[0] = lo, hi
            return True
        last = self.cells - 1
        offset = s * self.qrows[2, last] + self.k_after[2, last]
        gain = s * self.b_rows[2, last]
        if gain > 0.0:
            hi = pymin(hi, -offset / gain)
        elif gain < 0.0:
            lo = pymax(lo, -offset / gain)
        elif offset > 0.0:
            return False
        if lo <= hi:
            lo_out[0], hi_out[0] = lo, hi
            return True
        return False

    # -- the evaluation -----------------------------------------------------------------------

    def evaluate(self, const double[:] x, const double[:] samples,
                 const double[:] flight, double u0, double y_max, double period,
                 double gamma, double u_max):
        """The outcome tuple of :meth:`prevlane._limited_step._Step.outcome` for state ``x``
        (n,), the flattened preview samples, the inputs in flight (q,) and the nominal input
        ``u0`` (saturated), with ``alpha(h) = gamma h``; code NOT_FINITE for a state whose
        prediction is not finite."""
        cdef Sup found[2]
        cdef double h[2]
        cdef double targets[2]
        cdef double cap, y, ydot, t_stop, y_stop, hh
        cdef int i, risk, code
        cdef Py_ssize_t j
        cdef double res[6]
        y = 0.0
        for j in range(self.n):
            y += self.c_row[j] * x[j]
        ydot = 0.0
        for j in range(self.n):
            ydot += self.ca_row[j] * x[j]
        cap = 0.0
        for j in range(self.nd):
            cap += self.cbd_row[j] * samples[j]
        ydot = ydot + cap
        if not self.prepare(x, samples, flight):
            return (NOT_FINITE, NAN, NAN, NAN, NAN, NAN, -1, NAN, NAN, NAN, NAN, y, ydot, NAN,
                    NAN)
        self.sups(True, 0, 0.0, found)
        for i in range(2):
            if self.tail(True, i, self.ub * (1.0 if i == 0 else -1.0), &cap):
                h[i] = y_max - pymax(found[i].value, cap)
            else:
                h[i] = NAN
        if isnan(h[0]) or isnan(h[1]):
            return (NO_STOP_NOW, h[0], h[1], NAN, NAN, NAN, -1, NAN, NAN, NAN, NAN, y, ydot,
                    NAN, NAN)
        risk = 0 if h[0] <= h[1] else 1
        t_stop = self.knots[found[risk].cell] + found[risk].offset
        y_stop = found[risk].value if risk == 0 else -found[risk].value
        for i in range(2):
            hh = h[i]
            targets[i] = hh - period * (gamma * hh)
            if hh >= 0.0:
                targets[i] = pymax(targets[i], 0.0)
        code = self.project(u0, y_max, u_max, targets, res)
        return (code, h[0], h[1], t_stop, y_stop, res[0], int(res[1]), res[2], res[3], res[4],
                res[5], y, ydot, targets[0], targets[1])

    cdef int project(self, double u0, double y_max, double u_max, double* targets,
                     double* res) noexcept:
        """:meth:`prevlane._limited_step._Step._project`: the code, and in ``res`` the input,
        the active bound, ``H_up``, ``H_lo`` and their derivatives."""
        cdef double top[2]
        cdef double excess[2]
        cdef Sup found[2]
        cdef double lo = -u_max, hi = u_max, ilo, ihi, u, a, room, ratio, slope, cut, new
        cdef double high[2]
        cdef double low[2]
        cdef int owner_lo = -1, owner_hi = -1, i, it
        cdef Py_ssize_t start = self.after_start, k
        cdef signed char sign
        cdef bint done
        for i in range(6):
            res[i] = NAN
        res[1] = -1.0
        top[0] = y_max - targets[0]
        top[1] = y_max - targets[1]
        for i in range(2):
            if not self.tail_interval(i, top[i], &ilo, &ihi):
                return NO_STOP_AFTER_HOLD
            if ilo > lo:
                lo, owner_lo = ilo, i
            if ihi < hi:
                hi, owner_hi = ihi, i
        if lo > hi:
            return NO_STOP_AFTER_HOLD
        u = pymin(pymax(u0, lo), hi)
        self.sups(False, start, u, found)
        if u == u0 and found[0].value <= top[0] and found[1].value <= top[1]:
            return self.admitted(u, u0, found, lo, hi, -1, -1, y_max, res)
        # the knots: a_i + s b u <= top_i at every knot after the hold
        for i in range(2):
            high[i] = INFINITY
            low[i] = -INFINITY
            for k in range(start, self.cells + 1):
                a = (1.0 if i == 0 else -1.0) * self.qrows[0, k] + self.k_after[0, k]
                room = top[i] - a
                sign = self.slope_sign[i, k - start]
                if sign == 0:
                    if room < -SUP_TOL:
                        return EMPTY
                    continue
                ratio = room * self.inv_slope[i, k - start]
                if sign > 0:
                    high[i] = pymin(high[i], ratio)
                else:
                    low[i] = pymax(low[i], ratio)
        for i in range(2):
            if high[i] < hi:
                hi, owner_hi = high[i], i
            if low[i] > lo:
                lo, owner_lo = low[i], i
        if lo > hi:
            return EMPTY
        # Newton cuts at the exact maximiser until both conditions hold
        u = pymin(pymax(u0, lo), hi)
        done = False
        for it in range(MAX_CUTS):
            self.sups(False, start, u, found)
            excess[0] = found[0].value - top[0]
            excess[1] = found[1].value - top[1]
            i = 0 if excess[0] >= excess[1] else 1
            if excess[i] <= 0.0:
                done = True
                break
            slope = self.slope(i, found[i])
            if slope == 0.0:
                if excess[i] <= SUP_TOL:
                    done = True
                    break
                return EMPTY
            cut = u - excess[i] / slope
            if slope > 0.0:
                if cut < hi:
                    hi, owner_hi = cut, i
            elif cut > lo:
                lo, owner_lo = cut, i
            if lo > hi:
                if lo - hi > SUP_TOL * u_max:
                    return EMPTY
                lo = hi
            new = pymin(pymax(u0, lo), hi)
            if fabs(new - u) <= 1e-15 * u_max:
                if excess[i] > SUP_TOL:
                    return EMPTY
                u = new
                self.sups(False, start, u, found)
                done = True
                break
            u = new
        if not done:
            return EMPTY
        if pymax(found[0].value - top[0], found[1].value - top[1]) > SUP_TOL:
            return EMPTY
        return self.admitted(u, u0, found, lo, hi, owner_lo, owner_hi, y_max, res)

    cdef int admitted(self, double u, double u0, Sup* found, double lo, double hi,
                      int owner_lo, int owner_hi, double y_max, double* res) noexcept:
        cdef double tops[2]
        cdef double cap
        cdef int i, active = -1
        tops[0], tops[1] = found[0].value, found[1].value
        if self.p == 0:
            for i in range(2):
                self.tail(False, i, u, &cap)
                tops[i] = pymax(tops[i], cap)
        if u == hi and u < u0:
            active = owner_hi
        elif u == lo and u > u0:
            active = owner_lo
        res[0] = u
        res[1] = active
        res[2] = y_max - tops[0]
        res[3] = y_max - tops[1]
        res[4] = -self.slope(0, found[0])
        res[5] = -self.slope(1, found[1])
        return CERTIFIED

    def recovery_margins(self, const double[:] x, const double[:] samples,
                         const double[:] flight, double y_max, double u_max):
        """``(margin(+u_max), margin(-u_max))`` of
        :meth:`prevlane._limited_step._Step.recovery_margin`; None when the prediction is not
        finite."""
        cdef Sup found[2]
        cdef double tops[2]
        cdef double margins[2]
        cdef double u, cap
        cdef int side, i
        if not self.prepare(x, samples, flight):
            return None
        for side in range(2):
            u = u_max if side == 0 else -u_max
            self.sups(False, self.after_start, u, found)
            tops[0], tops[1] = found[0].value, found[1].value
            if self.p == 0:
                for i in range(2):
                    self.tail(False, i, u, &cap)
                    tops[i] = pymax(tops[i], cap)
            margins[side] = y_max - pymax(tops[0], tops[1])
        return margins[0], margins[1]
