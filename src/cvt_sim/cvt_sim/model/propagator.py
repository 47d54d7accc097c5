"""Exact propagation of one LTI mode: exp(M t) as a short sum of scalar functions.

For the augmented matrix M of a mode, exp(M t) = sum_m f_m(t) G_m with
fixed matrices G_m and a handful of scalar basis functions f_m:

- t^j / j!  for the nilpotent part (the zero eigenvalues: rigid-body motion
  and the constant torques), j below its nilpotency index;
- e^{s t} c(t), e^{s t} sigma(t) for the (at most two) nonzero eigenvalues
  lambda = s +- sqrt(d), with c = cosh/cos and sigma = sinh/sin over the root,
  a form that stays exact through critical damping (d = 0).

The split comes from a sorted real Schur form and a Sylvester equation,
done once per mode and parameter set. After that, the state at any time is
f(t) @ (G @ z0): one dot product of seven numbers per state component, so
sampling, event location and the quadratic integrals (tracking error,
damper dissipation) are all cheap and exact to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# Gauss-Legendre rule used for integrals of products of basis functions.
_GL_N = 12
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_N)
# Longest span (in units of 1/|lambda|max) one Gauss panel covers.
_PANEL = 1.5


@dataclass(frozen=True)
class _Osc:
    """The dynamic block: n = 0, 1 or 2 nonzero eigenvalues."""

    n: int
    s: float = 0.0  # mean eigenvalue (real)
    d: float = 0.0  # (lambda - s)^2, real: > 0 real pair, < 0 complex pair


class ModePropagator:
    """exp(M t) for one fixed augmented matrix M, evaluated through a scalar basis."""

    def __init__(self, m: FloatArray) -> None:
        m = np.asarray(m, dtype=float)
        n = m.shape[0]
        self.matrix = m
        # Balancing improves the accuracy of the Schur form of badly scaled M.
        mb, (scale, perm) = sla.matrix_balance(m, permute=False, separate=True)
        eig = np.linalg.eigvals(mb)
        mags = np.sort(np.abs(eig))
        n_zero = self._count_zero(mags, float(np.max(np.abs(mb))) if mb.size else 1.0)
        if n - n_zero > 2:
            raise ValueError("ModePropagator handles at most two nonzero eigenvalues")
        thresh = self._threshold(mags, n_zero)

        def _is_zero(re: float, im: float) -> bool:
            return bool(math.hypot(re, im) < thresh)

        t, q, sdim = sla.schur(mb, output="real", sort=_is_zero)
        if sdim != n_zero:
            raise ValueError(f"eigenvalue split failed ({sdim} != {n_zero})")
        t11, t12, t22 = t[:n_zero, :n_zero], t[:n_zero, n_zero:], t[n_zero:, n_zero:]
        # Decouple the blocks: T11 X - X T22 = -T12.
        x = sla.solve_sylvester(t11, -t22, -t12) if t22.size else np.zeros((n_zero, 0))
        s_mat = np.eye(n)
        s_mat[:n_zero, n_zero:] = x
        s_inv = np.eye(n)
        s_inv[:n_zero, n_zero:] = -x
        d = np.diag(scale)
        d_inv = np.diag(1.0 / scale)
        left = d @ q @ s_mat
        right = s_inv @ q.T @ d_inv
        l1, l2 = left[:, :n_zero], left[:, n_zero:]
        r1, r2 = right[:n_zero], right[n_zero:]

        # Polynomial part, cut at the nilpotency index of T11 (found numerically:
        # higher powers are rounding noise that t^j / j! would amplify).
        mats: list[FloatArray] = []
        power = np.eye(n_zero)
        ref = max(float(np.max(np.abs(t11))) if t11.size else 0.0, 1.0)
        for j in range(n_zero):
            g = l1 @ power @ r1
            if j > 0 and float(np.max(np.abs(power))) <= 1e-11 * ref**j:
                break
            mats.append(g)
            power = power @ t11
        self.n_poly = len(mats)

        if t22.shape[0] == 2:
            s = 0.5 * float(np.trace(t22))
            det = float(np.linalg.det(t22))
            osc = _Osc(2, s, s * s - det)
            mats.append(l2 @ r2)
            mats.append(l2 @ (t22 - s * np.eye(2)) @ r2)
        elif t22.shape[0] == 1:
            osc = _Osc(1, float(t22[0, 0]), 0.0)
            mats.append(l2 @ r2)
        else:
            osc = _Osc(0)
        self._osc = osc
        self.basis_matrices = np.array(mats)  # (n_basis, n, n)
        self.n_basis = len(mats)
        # Fastest rate of change, for event scan spacing and quadrature panels.
        self.rate = max(abs(osc.s) + math.sqrt(abs(osc.d)), 0.0) if osc.n else 0.0

    @staticmethod
    def _count_zero(mags: FloatArray, norm: float) -> int:
        # Computed zeros of a Jordan block of size <= 3 scatter by ~eps^(1/3) * |M|;
        # the dynamic eigenvalues of this machine are far above that.
        tol = 1e-4 * max(norm, 1.0)
        return int(np.sum(mags < tol))

    @staticmethod
    def _threshold(mags: FloatArray, n_zero: int) -> float:
        if n_zero == len(mags):
            return float("inf")
        hi = float(mags[n_zero])
        lo = float(mags[n_zero - 1]) if n_zero > 0 else 0.0
        return math.sqrt(max(lo, 1e-300) * hi) if lo > 0 else 0.5 * hi

    # -- basis ------------------------------------------------------------------
    def basis(self, t: float) -> list[float]:
        """The scalar basis f(t) at one time t >= 0 (pure Python, for root finding)."""
        out = [1.0]
        term = 1.0
        for j in range(1, self.n_poly):
            term = term * t / j
            out.append(term)
        osc = self._osc
        if osc.n == 2:
            c, sg = _cs_scalar(osc.s, osc.d, t)
            out.append(c)
            out.append(sg)
        elif osc.n == 1:
            out.append(math.exp(osc.s * t))
        return out

    def basis_array(self, t: FloatArray) -> FloatArray:
        """f(t) for an array of times: shape (len(t), n_basis)."""
        t = np.asarray(t, dtype=float)
        f = np.empty((t.size, self.n_basis))
        f[:, 0] = 1.0
        for j in range(1, self.n_poly):
            f[:, j] = f[:, j - 1] * t / j
        osc = self._osc
        k = self.n_poly
        if osc.n == 2:
            f[:, k], f[:, k + 1] = _cs_array(osc.s, osc.d, t)
        elif osc.n == 1:
            f[:, k] = np.exp(osc.s * t)
        return f

    def phi(self, t: float) -> FloatArray:
        """exp(M t)."""
        return np.tensordot(np.array(self.basis(t)), self.basis_matrices, axes=1)

    def coefficients(self, z0: FloatArray) -> FloatArray:
        """H = G @ z0, shape (n_basis, n): then z(t) = f(t) @ H."""
        return self.basis_matrices @ z0

    def gram(self, tau: float) -> tuple[FloatArray, FloatArray]:
        """(integral of f, integral of f f^T) over [0, tau], exact to rounding.

        Composite Gauss-Legendre on panels no longer than _PANEL / rate: the
        integrands are polynomials of low degree times exponentials, for which
        a 12-point rule on such panels is exact to double precision.
        """
        panels = max(1, math.ceil(tau * self.rate / _PANEL))
        h = tau / panels
        nodes = (np.arange(panels)[:, None] * h + 0.5 * h * (_GL_X + 1.0)[None, :]).ravel()
        w = np.tile(0.5 * h * _GL_W, panels)
        f = self.basis_array(nodes)
        fw = f * w[:, None]
        return fw.sum(axis=0), fw.T @ f


def _cs_scalar(s: float, d: float, t: float) -> tuple[float, float]:
    """(e^{st} c(t), e^{st} sigma(t)) for one t."""
    x = d * t * t
    if abs(x) < 1e-4:
        # Series through critical damping: c = 1 + x/2 + x^2/24 + x^3/720, sigma = t(1 + x/6 + ...).
        e = math.exp(s * t)
        return (e * (1.0 + x * (0.5 + x * (1.0 / 24.0 + x / 720.0))),
                e * t * (1.0 + x * (1.0 / 6.0 + x * (1.0 / 120.0 + x / 5040.0))))
    if d > 0.0:
        r = math.sqrt(d)
        ep = math.exp((s + r) * t)
        em = math.exp((s - r) * t)
        return 0.5 * (ep + em), 0.5 * (ep - em) / r
    w = math.sqrt(-d)
    e = math.exp(s * t)
    return e * math.cos(w * t), e * math.sin(w * t) / w


def _cs_array(s: float, d: float, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    x = d * t * t
    small = np.abs(x) < 1e-4
    c = np.empty_like(t)
    sg = np.empty_like(t)
    if d > 0.0:
        r = math.sqrt(d)
        ep = np.exp((s + r) * t)
        em = np.exp((s - r) * t)
        c[:] = 0.5 * (ep + em)
        sg[:] = 0.5 * (ep - em) / r if r > 0 else t
    elif d < 0.0:
        w = math.sqrt(-d)
        e = np.exp(s * t)
        c[:] = e * np.cos(w * t)
        sg[:] = e * np.sin(w * t) / w
    if d == 0.0 or np.any(small):
        xs = x[small] if d != 0.0 else x
        ts = t[small] if d != 0.0 else t
        e = np.exp(s * ts)
        cs = e * (1.0 + xs * (0.5 + xs * (1.0 / 24.0 + xs / 720.0)))
        ss = e * ts * (1.0 + xs * (1.0 / 6.0 + xs * (1.0 / 120.0 + xs / 5040.0)))
        if d == 0.0:
            c[:], sg[:] = cs, ss
        else:
            c[small], sg[small] = cs, ss
    return c, sg
