"""Cycle stability from a sampled return map (the step-to-step Poincare map).

The state x_k at the k-th support exchange (a Poincare section of the walking cycle)
defines the return map x_{k+1} = P(x_k).  Near a limit cycle with fixed point x*,
x_{k+1} - x* ~= A (x_k - x*); the eigenvalues of A are the Floquet multipliers of
the cycle (the nontrivial ones: the section removes the trivial multiplier 1).  A is
fitted by least squares from the recorded steps:

    x_{k+1} = A x_k + b   for k in the stable phase (affine, so x* = (I - A)^-1 b
    need not be known),

solved on data centred by their mean for conditioning.  |lambda|max < 1 means the
cycle is (locally) stable.

The transient criterion: the cycle is entered at the first step k0 after which every
section state stays within ``tol`` of the running tail mean, measured in units of the
per-coordinate spread of the whole record; the spread of the cycle is the RMS
distance of the stable-phase section states from their mean (the paper's "limit cycle
with a very small width").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FloquetEstimate:
    """Fitted return map A (d, d), its eigenvalues (Floquet multipliers), the largest
    modulus, the fit's relative residual, and the number of section pairs used."""
    A: np.ndarray
    multipliers: np.ndarray
    max_modulus: float
    residual: float
    n_pairs: int


def fit_return_map(*, X: np.ndarray, ridge: float = 0.0) -> FloquetEstimate:
    """Least-squares affine return map of the section states X (K, d), K >= d + 3.

    ``ridge`` adds Tikhonov regularisation (relative to the data scale) for nearly
    degenerate records.
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < X.shape[1] + 3:
        raise ValueError(f"need at least d + 3 section states for d = {X.shape[-1]}, got {X.shape[0]}")
    xbar = X.mean(axis=0)
    Y0 = X[:-1] - xbar
    Y1 = X[1:] - xbar
    Z = np.hstack([Y0, np.ones((len(Y0), 1))])          # affine: the offset b is a regressor
    G = Z.T @ Z
    if ridge > 0:
        d = Y0.shape[1]
        G[:d, :d] += ridge * np.trace(G[:d, :d]) / d * np.eye(d)
    W = np.linalg.solve(G, Z.T @ Y1)
    A = W[:-1].T
    res = Y1 - Z @ W
    scale = np.linalg.norm(Y1 - Y1.mean(axis=0)) or 1.0
    mult = np.linalg.eigvals(A)
    return FloquetEstimate(A=A, multipliers=mult, max_modulus=float(np.max(np.abs(mult))),
                           residual=float(np.linalg.norm(res) / scale), n_pairs=len(Y0))


def transient_length(*, X: np.ndarray, tol: float = 0.1, min_tail: int = 4) -> int | None:
    """First index k0 from which every section state lies within ``tol`` (in units of
    each coordinate's spread over the record) of the mean of the states from k0 on.
    None if no tail of at least ``min_tail`` states qualifies."""
    X = np.asarray(X, dtype=float)
    K = len(X)
    scale = X.std(axis=0)
    scale[scale == 0] = 1.0
    for k0 in range(0, K - min_tail + 1):
        tail = X[k0:]
        d = np.abs((tail - tail.mean(axis=0)) / scale)
        if np.all(d <= tol):
            return k0
    return None


def cycle_spread(*, X: np.ndarray) -> float:
    """RMS distance of section states from their mean (same units as X)."""
    X = np.asarray(X, dtype=float)
    return float(np.sqrt(np.mean(np.sum((X - X.mean(axis=0)) ** 2, axis=1))))
