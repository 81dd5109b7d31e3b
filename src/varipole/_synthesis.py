"""The PD-spectral synthesis of METHOD §3 in component form: the single source of truth.

Like :mod:`varipole._kernels`, the same code runs on numpy arrays (the
vectorised path of :mod:`varipole.spectral`, every time point at once) and
on floats compiled by numba (:func:`varipole._jit.jitted`, one time point at
a time), under the same rules.

Two more conventions make that possible:

* **Complex numbers are pairs of reals** ``(re, im)``. numpy's complex
  arithmetic and numba's round differently (numpy's vectorised product fuses
  multiply-adds where the CPU has them; numba divides by another formula);
  real ``+ - * /`` and ``sqrt`` are IEEE in both, so the two paths agree bit
  for bit.
* **Arrays are component-major**: component indices first, the batch last
  (``a[k, j]`` has shape ``(...)`` in numpy, is a float in the compiled
  path), so that ``a[k, j] = value`` writes either. Kernels only write into
  arrays their caller built. Every right-hand side is computed before the
  write: in numpy an element read is a view.

The names of the layouts, for one PD-eigenvalue ``ρ`` or a system of ``n``:

* ``tr[k, l, j], ti[k, l, j]``: ``P_j(ρ_k)^{(l)}``, the Riccati polynomials,
  the spectrum itself in column ``j = 1`` (``P_1 = ρ``);
* ``ar[k, j], ai[k, j]``: the augmented generalised Vandermonde system
  ``[M | P_n]``, ``M[k, j] = P_j(ρ_k)``, shape ``(n, n + 1)``: the table at
  ``l = 0``. Its solution is ``-α``.

:func:`pivot`, :func:`swap_rows`, :func:`gauss`, :func:`solve` and
:func:`synthesise` branch on values, so they run on scalars only (the
compiled driver, :func:`varipole._jit.synthesis_runner`, calls
:func:`synthesise` per point); :mod:`varipole.spectral` vectorises the
pivoting itself.
"""

from __future__ import annotations

import numpy as np

#: Relative size of ``det`` of the generalised Vandermonde matrix below which
#: the PD-eigenvalues count as repeated.
SINGULAR_RTOL = 1e-12
#: Relative size of the imaginary part of a gain above which the spectrum is
#: declared neither real nor in conjugate pairs.
IMAG_RTOL = 1e-8
#: Bits of the flags the compiled driver (:func:`varipole._jit.synthesis_runner`) sets per point.
SINGULAR = 1
COMPLEX = 2

_TINY = np.finfo(float).tiny

#: Options of the compiled twins (see :func:`varipole._jit.jitted`): inlined
#: into their callers, so that no array argument is reference-counted per
#: call (three times faster).
JIT_OPTIONS = {"inline": "always"}


# --- complex arithmetic on pairs ----------------------------------------------------


def cmul(ar, ai, br, bi):
    """``a b``."""
    return ar * br - ai * bi, ar * bi + ai * br


def crecip(br, bi):
    """``1 / b``, with ``b`` scaled by its larger part so that ``|b|^2`` neither overflows nor underflows.

    ``b = 0`` gives NaN.
    """
    s = 1.0 / np.maximum(np.abs(br), np.abs(bi))
    cr, ci = br * s, bi * s
    d = s / (cr * cr + ci * ci)
    return cr * d, -ci * d


def cabs(re, im):
    """``|z|``, scaled like :func:`crecip` (robust like ``hypot``, which numba would call out of line)."""
    x, y = np.abs(re), np.abs(im)
    big = np.maximum(x, y)
    r = np.minimum(x, y) / np.maximum(big, _TINY)
    return big * np.sqrt(1.0 + r * r)


def cabs1(re, im):
    """``|re| + |im|``, the size by which LAPACK picks complex pivots."""
    return np.abs(re) + np.abs(im)


# --- the synthesis ---------------------------------------------------------------------


def riccati(tr, ti, k):
    """The Riccati polynomials of the PD-eigenvalue ``ρ_k`` with their derivatives, in place.

    ``P_0 = 1``, ``P_1 = ρ``, ``P_{j+1}^{(l)} = P_j^{(l+1)} + Σ_{i<=l} C(l, i) ρ^{(i)} P_j^{(l-i)}``
    (Leibniz on ``P_{j+1} = ρ P_j + P_j'``).

    Parameters
    ----------
    tr, ti : shape (K, m + 1, n + 1, ...), ``n >= 1``
        On entry ``[k, l, 1]`` holds ``ρ_k^{(l)}`` for ``l < m`` (the table's
        column ``P_1``); receives ``P_0 = 1`` at ``[k, 0, 0]`` and
        ``P_j^{(l)}`` at ``[k, l, j]`` for ``j >= 2``, ``l <= m - j``. The
        rest (the derivatives of ``P_0``, zero) is left as it was.
    k : int
    """
    m, n = tr.shape[1] - 1, tr.shape[2] - 1
    tr[k, 0, 0], ti[k, 0, 0] = 1.0, 0.0
    for j in range(1, n):
        for l in range(m - j):
            pr, pi = cmul(tr[k, 0, 1], ti[k, 0, 1], tr[k, l, j], ti[k, l, j])
            accr, acci = tr[k, l + 1, j] + pr, ti[k, l + 1, j] + pi
            c = 1.0
            for i in range(1, l + 1):
                c = c * (l - i + 1) / i  # C(l, i), exact
                pr, pi = cmul(c * tr[k, i, 1], c * ti[k, i, 1], tr[k, l - i, j], ti[k, l - i, j])
                accr, acci = accr + pr, acci + pi
            tr[k, l, j + 1], ti[k, l, j + 1] = accr, acci


def det_scale(ar, ai):
    """A scale-invariant yardstick for ``|det M|``.

    Column ``j`` of the generalised Vandermonde matrix grows like ``c^j``
    with ``c`` the eigenvalues' largest magnitude; with the columns divided
    by ``c^j``, Hadamard's bound (the product of the row norms, here the
    largest entries: the same up to a factor ``n^{n/2}``) compares ``det``
    with what distinct eigenvalues of that size give, whatever ``c``.
    Column 0 holds ``P_0 = 1``; column 1, ``P_1 = ρ_k``, gives ``c`` and
    never the largest entry (``|ρ_k| / c <= 1``), so the rows' maxima start
    at 1 (for ``n = 1`` column 1 is the right-hand side and ``c`` unused).

    Parameters
    ----------
    ar, ai : shape (n, n + 1, ...)
        The system; only ``M`` (the first ``n`` columns) counts.

    Returns
    -------
    shape (...)
    """
    n = ar.shape[0]
    c = cabs(ar[0, 1], ai[0, 1])
    for k in range(1, n):
        c = np.maximum(c, cabs(ar[k, 1], ai[k, 1]))
    c = np.maximum(c, _TINY)
    inv = 1.0 / c
    scale, ck = 1.0, 1.0
    for k in range(n):
        row, w = 1.0, inv
        for j in range(2, n):
            w = w * inv
            row = np.maximum(row, cabs(ar[k, j], ai[k, j]) * w)
        scale = scale * row * ck
        ck = ck * c
    return scale


def regular(detr, deti, scale):
    """``det M`` is not negligible against :func:`det_scale` (NaN: not regular)."""
    return cabs(detr, deti) > SINGULAR_RTOL * scale


def complex_gain(re, im):
    """A gain whose imaginary part is not round-off."""
    return np.abs(im) > IMAG_RTOL * np.maximum(np.abs(re), 1.0)


# --- the linear solve -------------------------------------------------------------------


def cramer(ar, ai, xr, xi):
    """Cramer's rule for ``n = 2``: ``x`` into ``xr, xi`` (shape (2, ...)); returns ``det M``."""
    t1r, t1i = cmul(ar[0, 0], ai[0, 0], ar[1, 1], ai[1, 1])
    t2r, t2i = cmul(ar[0, 1], ai[0, 1], ar[1, 0], ai[1, 0])
    detr, deti = t1r - t2r, t1i - t2i
    invr, invi = crecip(detr, deti)
    t1r, t1i = cmul(ar[0, 2], ai[0, 2], ar[1, 1], ai[1, 1])
    t2r, t2i = cmul(ar[0, 1], ai[0, 1], ar[1, 2], ai[1, 2])
    xr[0], xi[0] = cmul(t1r - t2r, t1i - t2i, invr, invi)
    t1r, t1i = cmul(ar[0, 0], ai[0, 0], ar[1, 2], ai[1, 2])
    t2r, t2i = cmul(ar[0, 2], ai[0, 2], ar[1, 0], ai[1, 0])
    xr[1], xi[1] = cmul(t1r - t2r, t1i - t2i, invr, invi)
    return detr, deti


def eliminate(ar, ai, k, detr, deti):
    """One step of Gaussian elimination, the pivot already in row ``k``.

    Subtracts multiples of row ``k`` from the rows below (columns ``> k``;
    column ``k`` below the pivot is left as it was, never read again), and
    leaves ``1 / pivot`` in ``a[k, k]`` for :func:`back_substitute`.

    Returns
    -------
    detr, deti
        ``det`` times the pivot.
    """
    n = ar.shape[0]
    detr, deti = cmul(detr, deti, ar[k, k], ai[k, k])
    invr, invi = crecip(ar[k, k], ai[k, k])
    ar[k, k], ai[k, k] = invr, invi
    for i in range(k + 1, n):
        fr, fi = cmul(ar[i, k], ai[i, k], invr, invi)
        for j in range(k + 1, n + 1):
            tr, ti = cmul(fr, fi, ar[k, j], ai[k, j])
            ar[i, j], ai[i, j] = ar[i, j] - tr, ai[i, j] - ti
    return detr, deti


def back_substitute(ar, ai, xr, xi):
    """Solve the triangular system left by :func:`eliminate`: ``x`` into ``xr, xi`` (shape (n, ...))."""
    n = ar.shape[0]
    for k in range(n - 1, -1, -1):
        sr, si = ar[k, n], ai[k, n]
        for j in range(k + 1, n):
            tr, ti = cmul(ar[k, j], ai[k, j], xr[j], xi[j])
            sr, si = sr - tr, si - ti
        xr[k], xi[k] = cmul(sr, si, ar[k, k], ai[k, k])


def pivot(ar, ai, k):
    """The row ``>= k`` with the largest :func:`cabs1` of ``a[i, k]``, the first of equals (scalars only)."""
    p, best = k, cabs1(ar[k, k], ai[k, k])
    for i in range(k + 1, ar.shape[0]):
        size = cabs1(ar[i, k], ai[i, k])
        if size > best:
            p, best = i, size
    return p


def swap_rows(ar, ai, k, p):
    """Exchange rows ``k`` and ``p`` from column ``k`` on (scalars only)."""
    for j in range(k, ar.shape[1]):
        ar[k, j], ar[p, j] = ar[p, j], ar[k, j]
        ai[k, j], ai[p, j] = ai[p, j], ai[k, j]


def gauss(ar, ai, xr, xi):
    """Gaussian elimination with partial pivoting of ``[M | b]``, in place (scalars only).

    Returns
    -------
    detr, deti
        ``det M``.
    """
    detr, deti = 1.0, 0.0
    for k in range(ar.shape[0]):
        p = pivot(ar, ai, k)
        if p != k:
            swap_rows(ar, ai, k, p)
            detr, deti = -detr, -deti
        detr, deti = eliminate(ar, ai, k, detr, deti)
    back_substitute(ar, ai, xr, xi)
    return detr, deti


def solve(ar, ai, xr, xi):
    """``M x = b`` from ``[M | b]`` (destroyed), as :func:`varipole.spectral.solve_small` (scalars only)."""
    if ar.shape[0] == 2:
        return cramer(ar, ai, xr, xi)
    return gauss(ar, ai, xr, xi)


def synthesise(tr, ti, ar, ai, xr, xi):
    """The gains at one time point (scalars only).

    Parameters
    ----------
    tr, ti : shape (n, n + 1, n + 1)
        The Riccati table, ``ρ_k^{(i)}`` at ``[k, i, 1]`` on entry.
    ar, ai : shape (n, n + 1)
        ``tr[:, 0]``, ``ti[:, 0]``: the system, destroyed.
    xr, xi : shape (n,), written
        The solution ``x = -α`` (``-α_j`` at ``[j - 1]``).

    Returns
    -------
    regular, complex : bool
        ``det M`` is not negligible; some gain is complex.
    """
    n = tr.shape[0]
    for k in range(n):
        riccati(tr, ti, k)
    scale = det_scale(ar, ai)
    detr, deti = solve(ar, ai, xr, xi)
    bad = False
    for j in range(n):
        bad = bad or complex_gain(xr[j], xi[j])
    return regular(detr, deti, scale), bad
