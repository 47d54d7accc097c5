"""exp(M t) through the scalar basis agrees with scipy's expm in every mode."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import quad

from cvt_sim.model import Dynamics, ModePropagator, Parameters, system_matrix


def _params(zeta: float | None) -> Parameters:
    p = Parameters()
    if zeta is None:  # critical damping of the engaged two-mass mode
        mu = p.flywheel_inertia * p.output_inertia / (p.flywheel_inertia + p.output_inertia)
        return p.replace(damping_rate=2.0 * math.sqrt(p.spring_rate * mu))
    return p.with_damping_ratio(zeta)


@pytest.mark.parametrize("zeta", [0.0, 0.02, 0.06, 0.12, None])
@pytest.mark.parametrize("dyn", list(Dynamics))
def test_matches_expm(zeta: float | None, dyn: Dynamics) -> None:
    m = system_matrix(dyn, _params(zeta))
    prop = ModePropagator(m)
    z = np.array([1.0, -2.0, 2100.0, 3.0, 0.7, 12.0, 600.0])
    for t in (0.0, 1e-7, 3e-4, 1e-3, 0.0497, 0.05, 0.3, 1.0):
        ref = sla.expm(m * t) @ z
        got = prop.phi(t) @ z
        scale = np.abs(sla.expm(m * t)) @ np.abs(z) + 1e-300
        assert np.max(np.abs(got - ref) / scale) < 1e-11, (t, got - ref)
        rows = prop.basis_rows(np.array([t]))[:, 0]
        assert np.allclose(rows, prop.basis(t), rtol=1e-14, atol=1e-300)


def test_gram_is_exact_quadrature() -> None:
    prop = ModePropagator(system_matrix(Dynamics.ON, Parameters()))
    for tau in (3e-4, 0.05):
        fint, gram = prop.gram(tau)
        for i in range(prop.n_basis):
            ref = quad(lambda t: prop.basis(t)[i], 0.0, tau, epsabs=0, epsrel=1e-13)[0]
            assert fint[i] == pytest.approx(ref, rel=1e-11, abs=1e-300)
            for j in range(prop.n_basis):
                ref = quad(lambda t: prop.basis(t)[i] * prop.basis(t)[j], 0.0, tau, epsabs=0, epsrel=1e-13)[0]
                assert gram[i, j] == pytest.approx(ref, rel=1e-10, abs=1e-18)
