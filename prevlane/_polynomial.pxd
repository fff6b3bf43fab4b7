# Polynomial evaluation shared by the compiled kernels (``_kernel.pyx``, ``_limited_kernel.pyx``).
# Each kernel compiles these inline with its own flags; the arithmetic order is that of the
# pure-Python references (prevlane.cell_roots.horner and prevlane.cell_roots.derivatives).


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
