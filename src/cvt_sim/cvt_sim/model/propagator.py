"""Exact propagation of one LTI mode, as increments over a short scalar basis.

For the augmented matrix M of a mode, exp(M t) = I + sum_m d_m(t) G_m with
fixed matrices G_m and a handful of scalar functions d_m, each zero at t=0:

- t^j / j! (j >= 1) for the nilpotent part (the zero eigenvalues: rigid-body
  motion and the constant torques), up to its nilpotency index;
- e^{st} c(t) - 1 and e^{st} sigma(t) for the (at most two) nonzero
  eigenvalues s +- sqrt(d), c = cosh/cos and sigma = sinh/sin over the root,
  a form that stays exact through critical damping (d = 0).

Working with increments matters: a 4 us clutch pulse changes the output
speed by a few 1e-3 of its value; computed as a sum of O(1) terms it would
carry their rounding, computed as an increment (expm1 and half-angle forms)
its rounding shrinks with the pulse.

The split comes from a sorted real Schur form and a Sylvester equation,
done once per mode and parameter set. After that, any output c.z at any
time is c.z0 + d(t) . (G z0 . c): cheap for sampling, event location and
the quadratic integrals alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from .modes import FloatArray

# Gauss-Legendre rule used for integrals of products of basis functions.
_GL_N = 12
_GL_X, _GL_W = np.polynomial.legendre.leggauss(_GL_N)
GL_UNIT_X = 0.5 * (_GL_X + 1.0)  # nodes on [0, 1]
GL_UNIT_W = 0.5 * _GL_W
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
        mb, (scale, _perm) = sla.matrix_balance(m, permute=False, separate=True)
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
        # The constant term (j = 0) is the identity's share: increments drop it.
        mats = mats[1:]
        self.n_poly = len(mats)  # polynomial increments t^j / j!, j = 1..n_poly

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
        # exp(M t)[i, j] is identically zero unless j reaches i in the graph of M;
        # the numerical split leaves ~1e-16 there instead, which couples e.g. the
        # output speed to the (large, growing) flywheel angle. Enforce the zeros.
        reach = (np.abs(m) > 0) | np.eye(n, dtype=bool)
        for _ in range(n):
            reach = reach | ((reach.astype(np.int64) @ reach.astype(np.int64)) > 0)
        mats = [g * reach for g in mats]
        self._osc = osc
        self._w = math.sqrt(abs(osc.d))  # oscillation (d < 0) or spread (d > 0) rate
        self.basis_matrices = np.array(mats)  # (n_basis, n, n)
        self.n_basis = len(mats)
        # Fastest rate of change, for event scan spacing and quadrature panels.
        self.rate = abs(osc.s) + math.sqrt(abs(osc.d)) if osc.n else 0.0
        # Longest piece evaluated in one go: keeps e^{st} sinh(rt) far from overflow.
        self.max_span = 200.0 / self.rate if self.rate > 0 else math.inf
        self._unit_rules: dict[int, tuple[FloatArray, FloatArray]] = {}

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
        """The increment basis d(t) at one time t >= 0 (pure Python, for root finding)."""
        out = []
        term = 1.0
        for j in range(1, self.n_poly + 1):
            term = term * t / j
            out.append(term)
        osc = self._osc
        if osc.n == 2:
            st, wt = osc.s * t, self._w * t
            if osc.d < 0.0:
                # e^{st} cos(wt) - 1 and e^{st} sin(wt) from the half angle: three
                # transcendentals, not five, and no cancellation for small t.
                hs, hc, em = math.sin(0.5 * wt), math.cos(0.5 * wt), math.expm1(st)
                c = em - 2.0 * hs * hs * (em + 1.0)
                sg = 2.0 * (em + 1.0) * hs * hc / self._w
            elif osc.d > 0.0:
                # Real eigenvalues s +- r of one sign: no cancellation in either term.
                c = 0.5 * (math.expm1(st + wt) + math.expm1(st - wt))
                sg = math.exp(st) * math.sinh(wt) / self._w
            else:
                c, sg = math.expm1(st), math.exp(st) * t
            out.append(c)
            out.append(sg)
        elif osc.n == 1:
            out.append(math.expm1(osc.s * t))
        return out

    def basis_array(self, t: FloatArray) -> FloatArray:
        """d(t) for an array of times: shape (len(t), n_basis)."""
        return self.basis_rows(np.asarray(t, dtype=float)).T

    def basis_rows(self, t: FloatArray) -> FloatArray:
        """d(t) as rows: shape (n_basis, len(t)); the fast path of the plant."""
        f = np.empty((self.n_basis, t.shape[0]))
        if self.n_poly >= 1:
            f[0] = t
        for j in range(1, self.n_poly):
            np.multiply(f[j - 1], t, out=f[j])
            f[j] *= 1.0 / (j + 1)
        osc = self._osc
        k = self.n_poly
        if osc.n == 2:
            st = t * osc.s
            if osc.d < 0.0:  # as in basis(): from the half angle
                # Scaling by a power of two is exact, so the factors 1/2, -2 and 2 ride on
                # others (w/2, -2 sin, -1/w): the same roundings, fewer passes over the times.
                half = t * (0.5 * self._w)
                hs, hc = np.sin(half), np.cos(half)
                em = np.expm1(st)
                e = em + 1.0
                np.multiply(hs, -2.0, out=half)
                np.multiply(half, e, out=f[k + 1])  # -2 e^{st} sin(wt/2)
                np.multiply(f[k + 1], hs, out=f[k])
                f[k] += em
                f[k + 1] *= hc
                f[k + 1] *= -1.0 / self._w
                return f
            wt = t * self._w
            if osc.d > 0.0:
                np.add(np.expm1(st + wt), np.expm1(st - wt), out=f[k])
                f[k] *= 0.5
                np.multiply(np.exp(st), np.sinh(wt), out=f[k + 1])
            else:
                f[k] = np.expm1(st)
                np.multiply(np.exp(st), t, out=f[k + 1])
            if osc.d != 0.0:
                f[k + 1] *= 1.0 / self._w
        elif osc.n == 1:
            np.expm1(t * osc.s, out=f[k])
        return f

    def phi(self, t: float) -> FloatArray:
        """exp(M t)."""
        inc: FloatArray = np.tensordot(np.array(self.basis(t)), self.basis_matrices, axes=1)
        return np.eye(self.matrix.shape[0]) + inc

    def output_operator(self, c: FloatArray) -> FloatArray:
        """K, shape (n_out * n_basis, n): (K @ z0).reshape(n_out, n_basis) = ((G @ z0) @ c).T.

        Then the outputs z(t) @ c at times t are z0 @ c plus that matrix @ basis_rows(t).
        """
        k = np.einsum("mij,iq->qmj", self.basis_matrices, c)
        return np.ascontiguousarray(k.reshape(-1, self.matrix.shape[0]))

    def gauss_nodes(self, tau: float) -> tuple[FloatArray, FloatArray]:
        """Nodes and weights integrating products of basis functions over [0, tau].

        Composite Gauss-Legendre on panels no longer than _PANEL / rate: the
        integrands are low-degree polynomials times exponentials, for which a
        12-point rule on such panels is exact to double precision.
        """
        panels = max(1, math.ceil(tau * self.rate / _PANEL))
        h = tau / panels
        if panels == 1:
            return h * GL_UNIT_X, h * GL_UNIT_W
        nodes = (np.arange(panels)[:, None] * h + h * GL_UNIT_X[None, :]).ravel()
        return nodes, np.tile(h * GL_UNIT_W, panels)

    def unit_rule(self, longest: float) -> tuple[FloatArray, FloatArray]:
        """Points on [0, 1] of the composite rule an interval of ``longest`` [s] needs, and its weights.

        The points are 0, the rule's nodes, then 1; the weights are the nodes'. Scaled
        by an interval's length they integrate over it, as :meth:`gauss_nodes` does,
        and the ends give the interval's start and end; one rule serves many intervals
        of one piece (cached by panel count).
        """
        panels = max(1, math.ceil(longest * self.rate / _PANEL))
        rule = self._unit_rules.get(panels)
        if rule is None:
            nodes = ((np.arange(panels)[:, None] + GL_UNIT_X[None, :]) / panels).ravel()
            rule = self._unit_rules[panels] = (np.concatenate(([0.0], nodes, [1.0])),
                                               np.tile(GL_UNIT_W / panels, panels))
        return rule

    def interval_nodes(self, starts: FloatArray, lengths: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Nodes (m, q) and weights (m, q) integrating over each [starts[i], starts[i] + lengths[i]].

        The composite rule of :meth:`gauss_nodes`, vectorized over many
        intervals of one piece: every interval gets the panels its longest
        one needs.
        """
        longest = float(lengths.max()) if lengths.size else 0.0
        panels = max(1, math.ceil(longest * self.rate / _PANEL))
        unit = ((np.arange(panels)[:, None] + GL_UNIT_X[None, :]) / panels).ravel()
        nodes = starts[:, None] + lengths[:, None] * unit[None, :]
        weights = (lengths / panels)[:, None] * np.tile(GL_UNIT_W, panels)[None, :]
        return nodes, weights

    def gram(self, tau: float) -> tuple[FloatArray, FloatArray]:
        """(integral of f, integral of f f^T) over [0, tau], exact to rounding."""
        nodes, w = self.gauss_nodes(tau)
        f = self.basis_array(nodes)
        fw = f * w[:, None]
        return fw.sum(axis=0), fw.T @ f

