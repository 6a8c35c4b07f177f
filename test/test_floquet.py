"""The Floquet estimate on systems whose multipliers are known, before it is trusted on the walker."""

import math

import numpy as np
import pytest

from biped_control.floquet import cycle_spread, fit_return_map, transient_length


def test_damped_oscillator_return_map(rng):
    """x'' + 2 z w x' + w^2 x = 0 sampled every T: multipliers exp((-z w +- i w sqrt(1 - z^2)) T)."""
    w, z, T = 3.0, 0.1, 0.37
    lam = -z * w + 1j * w * math.sqrt(1 - z * z)
    A_ct = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    ev, V = np.linalg.eig(A_ct)
    Phi = (V @ np.diag(np.exp(ev * T)) @ np.linalg.inv(V)).real
    x = np.array([1.0, 0.0])
    X = [x]
    for _ in range(40):
        x = Phi @ x
        X.append(x)
    est = fit_return_map(X=np.array(X))
    expect = np.exp(np.array([lam, np.conj(lam)]) * T)
    got = sorted(est.multipliers, key=lambda c: c.imag)
    exp_sorted = sorted(expect, key=lambda c: c.imag)
    assert np.allclose(got, exp_sorted, atol=1e-9)
    assert est.max_modulus == pytest.approx(math.exp(-z * w * T), rel=1e-9)


def test_hopf_limit_cycle_multiplier(rng):
    """r' = r (mu - r^2), theta' = omega: the cycle r = sqrt(mu) has the nontrivial Floquet
    multiplier exp(-2 mu T), T = 2 pi / omega.  The section theta = 0 samples (x, y)."""
    mu, omega = 0.5, 2.0
    T = 2 * math.pi / omega
    dt = T / 4000
    r, th = 0.2, 0.0
    sect = []
    for _ in range(20):
        for _ in range(4000):
            # RK4 on r (theta is exact)
            f = lambda r: r * (mu - r * r)
            k1 = f(r); k2 = f(r + dt / 2 * k1); k3 = f(r + dt / 2 * k2); k4 = f(r + dt * k3)
            r += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        sect.append([r])
    X = np.array(sect)
    k0 = transient_length(X=X, tol=0.05)
    assert k0 is not None and k0 > 0
    # linearise near the cycle: use the states after the transient has mostly decayed
    est = fit_return_map(X=X[1:8])
    assert est.max_modulus == pytest.approx(math.exp(-2 * mu * T), rel=0.05)
    assert cycle_spread(X=X[12:]) < 1e-3


def test_noisy_stable_map_is_recovered(rng):
    A = np.array([[0.5, 0.2, 0.0], [-0.1, 0.3, 0.1], [0.0, 0.05, -0.4]])
    x = np.zeros(3)
    X = []
    for _ in range(400):
        x = A @ x + 0.01 * rng.normal(size=3)
        X.append(x)
    est = fit_return_map(X=np.array(X))
    assert np.allclose(sorted(np.abs(est.multipliers)), sorted(np.abs(np.linalg.eigvals(A))), atol=0.05)
    assert est.max_modulus < 1.0


def test_too_few_states():
    with pytest.raises(ValueError, match="at least"):
        fit_return_map(X=np.zeros((3, 3)))
