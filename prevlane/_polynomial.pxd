# Polynomial evaluation shared by the compiled kernels (``_kernel.pyx``, ``_limited_kernel.pyx``).
# Each kernel compiles these inline with its own flags; the arithmetic order is that of the
# pure-Python references (prevlane.cell_roots: horner, derivatives, interior_minimum).

from libc.math cimport fabs, INFINITY

# The iteration limit of interior_minimum (as prevlane.cell_roots).
cdef enum:
    MAX_ITER = 200


cdef inline double horner(const double* c, int width, double sigma) noexcept nogil:
    """``sum_j c[j] sigma^j`` by Horner's scheme from the highest power down."""
    cdef double value = 0.0
    cdef int j
    for j in range(width - 1, -1, -1):
        value = value * sigma + c[j]
    return value


cdef inline void derivatives(const double* c, int width, double sigma, double* out) noexcept nogil:
    """``out[0:4] = y, y', y''/2, y'''/6`` at ``sigma`` of ``sum_j c[j] sigma^j`` (one Horner
    pass from the highest power down)."""
    cdef double value = 0.0, rate = 0.0, accel = 0.0, jerk = 0.0
    cdef int j
    for j in range(width - 1, -1, -1):
        jerk = jerk * sigma + accel
        accel = accel * sigma + rate
        rate = rate * sigma + value
        value = value * sigma + c[j]
    out[0] = value
    out[1] = rate
    out[2] = accel
    out[3] = jerk


cdef inline bint interior_minimum(const double* c, int width, double s, double h, double tol,
                                  double* sigma_out, double* value_out) noexcept nogil:
    """:func:`prevlane.cell_roots.interior_minimum`: True with ``(sigma, s y'(sigma))`` at the
    minimum of ``s y'`` inside ``(0, h)`` if it is ``<= 0`` (``tol``: the bracket width, s,
    that ends the search)."""
    cdef double lo = 0.0, hi = h, sigma = 0.5 * h, g, step, candidate
    cdef double d[4]
    cdef int it
    for it in range(MAX_ITER):
        derivatives(c, width, sigma, d)
        g = s * d[2]
        if s * d[1] <= 0.0:
            sigma_out[0] = sigma
            value_out[0] = s * d[1]
            return True
        if g < 0.0:
            lo = sigma
        else:
            hi = sigma
        step = d[2] / (3.0 * d[3]) if d[3] != 0.0 else INFINITY
        candidate = sigma - step
        if not (lo < candidate and candidate < hi):
            candidate = 0.5 * (lo + hi)
        if hi - lo <= tol or fabs(candidate - sigma) <= tol:
            return False
        sigma = candidate
    return False
