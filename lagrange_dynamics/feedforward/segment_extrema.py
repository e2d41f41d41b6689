"""Where a trajectory's segment polynomials go between their points: ranges of q, q̇, q̈ per segment.

A segment of :mod:`lagrange_dynamics.feedforward.trajectory` is q(τ) = c0 + c1 τ + … + c5 τ⁵ for
τ ∈ [0, T] (linear, cubic or quintic: the higher coefficients are 0). Its r-th derivative (r = 0:
position, 1: velocity, 2: acceleration) in unit time s = τ / T ∈ [0, 1] is

    Pᵣ(s) = Σⱼ aⱼ sʲ,   aⱼ = c₍ⱼ₊ᵣ₎ · (j + r)! / j! · Tʲ,

so that Pᵣ(s) = dʳq/dτʳ at τ = s T. Two tools, both vectorised over segments and joints:

* :func:`hull` — the convex hull of Pᵣ's Bernstein coefficients on [0, 1]: a range that contains
  Pᵣ's (the polynomial lies in the hull of its Bernstein coefficients, whose first and last are its
  end values), a few numpy operations for any number of segments. Where the hull is inside a bound,
  the segment is (no roots needed).
* :func:`extrema` — the exact minimum and maximum of Pᵣ on [0, 1] and where they are: Pᵣ at the end
  points and at the real roots of its derivative P₍ᵣ₊₁₎ in (0, 1) — in closed form up to degree 2;
  for degree 3 and 4 each root is isolated between two roots of its own derivative (found the same
  way, down to a quadratic), where the polynomial is monotone, bisected to 2⁻⁸ of the segment and
  polished by Newton steps kept inside that bracket.
  No root is missed: between two turning points a polynomial crosses zero at most once.

No limits here: :meth:`lagrange_dynamics.feedforward.policy.CyclePolicy.check_segments` applies them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["HULL_ORDERS", "bernstein", "extrema", "hull", "hull_of", "unit_time_coefficients"]

_EDGE = 1e-9  # closed-form roots this far outside [0, 1] are clipped onto it (rounding)
_BISECTIONS = 8  # a bracketed root to 2⁻⁸ of the segment, then
_NEWTON = 4  # Newton steps inside its bracket: to rounding (a monotone polynomial, quadratic convergence)


def unit_time_coefficients(coefficients: np.ndarray, durations: np.ndarray, derivative: int) -> np.ndarray:
    """a (S, 6 − r, m): the coefficients of Pᵣ in unit time (module docstring).

    Args:
        coefficients: (S, 6, m) c0…c5 of S segments. durations: (S,) T [s]. derivative: r in 0…3.
    """
    c = np.asarray(coefficients, float)
    T = np.asarray(durations, float)[:, None]
    degree = 5 - derivative
    out = np.empty((c.shape[0], degree + 1, c.shape[2]))
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(degree + 1):
            factor = math.factorial(j + derivative) / math.factorial(j)
            out[:, j] = c[:, j + derivative] * factor * T ** j
    return out


def _bernstein_matrix(degree: int) -> np.ndarray:
    """B (n + 1, n + 1): Bernstein coefficients b = B a of the monomial coefficients a on [0, 1]."""
    B = np.zeros((degree + 1, degree + 1))
    for i in range(degree + 1):
        for j in range(i + 1):
            B[i, j] = math.comb(i, j) / math.comb(degree, j)
    return B


def _hull_matrix() -> np.ndarray:
    """(15, 6): the Bernstein coefficients of P₀ (6 rows), P₁ · T (5), P₂ · T² (4) from ĉₖ = cₖ Tᵏ."""
    rows = []
    for r in range(3):
        lift = np.zeros((6 - r, 6))  # aⱼ Tʳ = ĉ₍ⱼ₊ᵣ₎ (j + r)! / j!
        for j in range(6 - r):
            lift[j, j + r] = math.factorial(j + r) / math.factorial(j)
        rows.append(_bernstein_matrix(5 - r) @ lift)
    return np.vstack(rows)


_HULL = _hull_matrix()
_HULL_ROWS = (slice(0, 6), slice(6, 11), slice(11, 15))


HULL_ORDERS = np.repeat([0, 1, 2], [6, 5, 4])  # the derivative each of the 15 rows of :func:`bernstein` is of
_POWERS = np.arange(6)


def bernstein(coefficients: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """(15, S, m): the Bernstein coefficients of position (rows 0–5), velocity (6–10) and
    acceleration (11–14) of each segment on [0, T], in physical units (rad, rad/s, rad/s² | m, …),
    from one matrix product. Each quantity lies within the range of its rows (module docstring).
    Non-finite coefficients give non-finite rows."""
    c = np.asarray(coefficients, float)
    T = np.asarray(durations, float)
    S, _, m = c.shape
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        scaled = c * (T[:, None] ** _POWERS)[:, :, None]  # ĉₖ = cₖ Tᵏ, (S, 6, m)
        b = (_HULL @ scaled.transpose(1, 0, 2).reshape(6, S * m)).reshape(15, S, m)  # one matrix product
        b /= (T[None, :] ** HULL_ORDERS[:, None])[:, :, None]  # the velocity rows / T, the acceleration rows / T²
    return b


def hull(coefficients: np.ndarray, durations: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(low, high) (S, m) for r = 0, 1, 2]: ranges that contain every value of the position,
    velocity and acceleration on each segment (their Bernstein hulls; module docstring)."""
    return hull_of(bernstein(coefficients, durations))


def hull_of(b: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`hull` from the rows :func:`bernstein` gave."""
    return [(b[rows].min(axis=0), b[rows].max(axis=0)) for rows in _HULL_ROWS]


def _horner(a: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Σⱼ a[:, j] s^j for a (N, d + 1) and s (N, k) → (N, k)."""
    value = np.repeat(a[:, -1:], s.shape[1], axis=1)
    for j in range(a.shape[1] - 2, -1, -1):
        value = value * s + a[:, j:j + 1]
    return value


def _bracketed_roots(p: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The root of p (N, d + 1) in each bracket [low, high] (N, k) where p changes sign, else NaN.
    p is monotone in each bracket: ``_BISECTIONS`` halvings, then ``_NEWTON`` Newton steps kept
    inside the bracket (from 2⁻⁸ of the segment to rounding: quadratic convergence)."""
    rows = np.ascontiguousarray(p.T)[:, :, None]  # (d + 1, N, 1): each power's column contiguous
    slope = np.ascontiguousarray((p[:, 1:] * np.arange(1, p.shape[1])).T)[:, :, None]
    f_low = _horner_rows(rows, low)
    f_high = _horner_rows(rows, high)
    found = (f_low == 0.0) | (f_high == 0.0) | (np.sign(f_low) != np.sign(f_high))
    start, end = low, high
    rising = f_high > f_low
    for _ in range(_BISECTIONS):
        mid = 0.5 * (low + high)
        above = (_horner_rows(rows, mid) > 0.0) == rising  # the root is at or below mid
        high = np.where(above, mid, high)
        low = np.where(above, low, mid)
    root = 0.5 * (low + high)
    with np.errstate(divide="ignore", invalid="ignore"):
        for _ in range(_NEWTON):
            step = _horner_rows(rows, root) / _horner_rows(slope, root)
            root = np.clip(np.where(np.isfinite(step), root - step, root), low, high)
    root = np.where(f_low == 0.0, start, np.where(f_high == 0.0, end, root))
    return np.where(found, root, np.nan)


def _horner_rows(rows: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Σⱼ rows[j, :, 0] s^j for rows (d + 1, N, 1) and s (N, k) → (N, k)."""
    value = rows[-1] * s + rows[-2]
    for j in range(rows.shape[0] - 3, -1, -1):
        value *= s
        value += rows[j]
    return value


def _unit_roots(a: np.ndarray) -> np.ndarray:
    """The real roots in [0, 1] of the polynomials a (N, d + 1) (ascending powers), NaN-padded to (N, d).

    Degree 1 and 2 in closed form (no cancellation); degree 3 and 4 isolated between the roots of
    their derivative (found the same way), where each is monotone and so has at most one root, then
    bisected. A double root (the polynomial touches zero without crossing) is not returned: where
    the derivative of a quantity touches zero the quantity has no extremum.
    """
    count, width = a.shape
    degree = width - 1
    if degree <= 0:
        return np.full((count, 0), np.nan)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if degree == 1:
            roots = (-a[:, 0] / a[:, 1])[:, None]
        elif degree == 2:
            c0, c1, c2 = a[:, 0], a[:, 1], a[:, 2]
            disc = c1 * c1 - 4.0 * c2 * c0
            sq = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
            q = -0.5 * (c1 + np.where(c1 >= 0.0, sq, -sq))
            roots = np.stack([q / c2, np.where(q != 0.0, c0 / q, 0.0)], axis=1)
            roots[(c2 == 0.0) & (c1 != 0.0), 0] = (-c0 / c1)[(c2 == 0.0) & (c1 != 0.0)]  # degree 1 after all
        else:
            slope = a[:, 1:] * np.arange(1, width)
            turns = np.nan_to_num(_unit_roots(slope), nan=1.0)  # where a is monotone in between
            edges = np.sort(np.concatenate([np.zeros((count, 1)), turns, np.ones((count, 1))], axis=1), axis=1)
            return _bracketed_roots(a, edges[:, :-1], edges[:, 1:])
    inside = (roots >= -_EDGE) & (roots <= 1.0 + _EDGE)
    return np.where(inside, np.clip(roots, 0.0, 1.0), np.nan)


def extrema(coefficients: np.ndarray, durations: np.ndarray, derivative: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The exact range of the r-th derivative on each segment (module docstring).

    Args:
        coefficients: (S, 6, m) c0…c5. durations: (S,) T [s] > 0. derivative: r in 0…2.

    Returns:
        (low, low_at, high, high_at), each (S, m): the minimum and maximum [rad, rad/s, rad/s² | m, …]
        and the time into the segment where each is [s]. Non-finite coefficients give NaN values.
    """
    coefficients = np.asarray(coefficients, float)
    S, _, m = coefficients.shape
    T = np.asarray(durations, float)
    value_poly = unit_time_coefficients(coefficients, T, derivative)  # (S, d + 1, m)
    slope_poly = unit_time_coefficients(coefficients, T, derivative + 1)  # its derivative / T
    flat_value = value_poly.transpose(0, 2, 1).reshape(S * m, -1)
    flat_slope = slope_poly.transpose(0, 2, 1).reshape(S * m, -1)
    finite = np.isfinite(flat_value).all(axis=1) & np.isfinite(flat_slope).all(axis=1)
    candidates = np.full((S * m, 2 + flat_slope.shape[1] - 1), np.nan)
    candidates[:, 0], candidates[:, 1] = 0.0, 1.0
    if finite.any():
        candidates[finite, 2:] = _unit_roots(flat_slope[finite])
    with np.errstate(over="ignore", invalid="ignore"):
        values = _horner(np.where(finite[:, None], flat_value, 0.0), np.nan_to_num(candidates, nan=0.0))
    values = np.where(np.isnan(candidates), np.nan, values)
    low_k = np.nanargmin(values, axis=1)
    high_k = np.nanargmax(values, axis=1)
    rows = np.arange(S * m)
    low, high = values[rows, low_k], values[rows, high_k]
    low, high = np.where(finite, low, np.nan), np.where(finite, high, np.nan)
    span = np.repeat(T, m)
    low_at, high_at = candidates[rows, low_k] * span, candidates[rows, high_k] * span
    shape = (S, m)
    return low.reshape(shape), low_at.reshape(shape), high.reshape(shape), high_at.reshape(shape)
