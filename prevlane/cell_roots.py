"""Roots on one internal cell of the braking prediction (pure Python).

On an internal cell the braked output is the Taylor polynomial ``y(sigma) = sum_j c_j sigma^j``
(exact to rounding, :mod:`prevlane.prediction`). These functions find the first zero of its
derivative ``ydot`` (the stopping time inside the cell) and the interior minimum of
``s ydot`` (a crossing that enters and leaves inside the cell). They are the reference of the
same steps in the compiled kernel ``prevlane/_kernel.pyx``.
"""

from __future__ import annotations

import math

#: Newton stops when the bracket or the step is below this many seconds.
ROOT_TOL = 1e-13
#: A Halley step this small (s) is taken as the last: Halley's method converges cubically, so
#: the error after it is of order ``step**3 / T**2`` (``T`` the time scale of ``A``), far below
#: the step itself whenever the step is much shorter than ``T``.
LAST_STEP = 2e-5


def interior_minimum(coeffs: list[float], s: int, h: float) -> tuple[float, float] | None:
    """``(sigma, s ydot(sigma))`` at the minimum of ``s ydot`` inside ``(0, h)`` if it is
    ``<= 0``, else None; ``s yddot`` is negative at 0 and positive at ``h`` (bisection-safeguarded
    Newton on ``yddot``)."""
    lo, hi = 0.0, h
    sigma = 0.5 * h
    reversed_coeffs = coeffs[::-1]
    for _ in range(200):
        _, rate, accel, jerk = derivatives(reversed_coeffs, sigma)
        g = s * accel  # s yddot / 2
        if s * rate <= 0.0:  # already at or below zero: the zero lies in [0, sigma]
            return sigma, s * rate
        if g < 0.0:
            lo = sigma
        else:
            hi = sigma
        step = accel / (3.0 * jerk) if jerk != 0.0 else math.inf
        candidate = sigma - step
        if not lo < candidate < hi:
            candidate = 0.5 * (lo + hi)
        if hi - lo <= ROOT_TOL or abs(candidate - sigma) <= ROOT_TOL:
            return None
        sigma = candidate
    return None


def horner(coeffs: list[float], sigma: float) -> float:
    """``sum_j coeffs[j] sigma^j``."""
    value = 0.0
    for c in reversed(coeffs):
        value = value * sigma + c
    return value


def derivatives(reversed_coeffs: list[float], sigma: float) -> tuple[float, float, float, float]:
    """``y`` and its first three derivatives scaled by 1, 1, 1/2 and 1/6 at ``sigma``, by one
    Horner pass over the coefficients from the highest power down."""
    value = rate = accel = jerk = 0.0
    for c in reversed_coeffs:
        jerk = jerk * sigma + accel
        accel = accel * sigma + rate
        rate = rate * sigma + value
        value = value * sigma + c
    return value, rate, accel, jerk


def stop_in_cell(
    coeffs: list[float], s: int, h: float, f_lo: float, f_hi: float
) -> tuple[float, float]:
    """First root ``sigma`` in ``[0, h]`` of ``ydot`` and ``y(sigma)``, for the polynomial
    ``y(sigma) = sum_j coeffs[j] sigma^j``.

    ``f_lo = s ydot(0) > 0`` and ``f_hi = s ydot(h) <= 0`` are the exact knot values. The first
    guess is the root of the quadratic through ``f(0)``, ``f'(0)`` and ``f(h)`` (error of order
    ``h^3``); then Halley steps (cubic convergence) safeguarded by the bracket (a step leaving
    it is replaced by bisection). A step below :data:`LAST_STEP` is the last; ``y`` is then
    corrected to second order, ``y(sigma - step) = y - ydot step + yddot step^2 / 2``.
    """
    if f_hi == 0.0:
        return h, horner(coeffs, h)
    lo, hi = 0.0, h
    slope = 2.0 * s * coeffs[2]
    curv = (f_hi - f_lo - slope * h) / (h * h)
    sigma = h * f_lo / (f_lo - f_hi)  # secant guess, replaced by the quadratic's root if valid
    if curv != 0.0:
        disc = slope * slope - 4.0 * curv * f_lo
        if disc >= 0.0:
            q = -0.5 * (slope + math.copysign(math.sqrt(disc), slope))
            if q != 0.0:
                r1, r2 = f_lo / q, q / curv
                r = min(r1 if 0.0 < r1 < h else h, r2 if 0.0 < r2 < h else h)
                if r < h:
                    sigma = r
    reversed_coeffs = coeffs[::-1]
    for _ in range(200):
        value, rate, accel, jerk = derivatives(reversed_coeffs, sigma)
        f = s * rate
        if f == 0.0:
            return sigma, value
        if f > 0.0:
            lo = sigma
        else:
            hi = sigma
        # Halley on ydot: g = rate, g' = 2 accel, g'' = 6 jerk
        d1 = 2.0 * accel
        denominator = d1 * d1 - 3.0 * rate * jerk
        step = rate * d1 / denominator if denominator != 0.0 else math.inf
        candidate = sigma - step
        if lo <= candidate <= hi:
            if abs(step) <= LAST_STEP:
                return candidate, value - step * (rate - step * accel)
        else:
            candidate = 0.5 * (lo + hi)
        if hi - lo <= ROOT_TOL:
            return candidate, horner(coeffs, candidate)
        sigma = candidate
    return sigma, horner(coeffs, sigma)
