"""Cycle stability from a sampled return map (the Poincare map of the walking cycle).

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

A biped's cycle is a stride, two steps
--------------------------------------
The section states in support-relative coordinates alternate between the two supporting
sides (the waist swings with the support side), so over every exchange they form a
period-2 orbit that never "settles" under a per-exchange criterion.  :func:`analyse_cycle`
therefore works with

* the **stride map**: every second exchange, one map per supporting side,
  x_{k+2} = P_s(x_k) for the states x_k of side s.  Its fixed point is that side's
  section state of the cycle; both sides' maps have the same multipliers in theory
  (P_left = Q_right Q_left and P_right = Q_left Q_right share their eigenvalues), so their
  disagreement is a check of the fit;
* the **mirrored step map**: every exchange, with the states of right-support exchanges
  mirrored into the left-support frame (``mirror``: the sign of each coordinate under the
  model's left/right reflection); a symmetric gait is then a period-1 orbit and the
  mirrored map's multipliers mu are the stride map's square roots (lambda = mu^2);
* the **transient criterion** (:func:`settled_from`): the cycle is entered at the first
  step after which every state stays within ``tol`` of its side's settled value (the mean
  of that side's remaining states) in units of each coordinate's *cycle size* (how far the
  coordinate swings over the walking motion, given by the caller) -- not of the record's
  own spread, which a gait with small chaotic scatter and a short transient has only
  that scatter in; where no tail qualifies it names the coordinate that fails;
* **symmetry**: the distance between the two sides' settled section states after
  mirroring; within the same ``tol`` of the cycle size in every coordinate the gait is
  symmetric (period 1 in the mirrored frame), else period 2.

The headline (``max_multiplier_modulus``, per stride) is the stride map's; where a symmetric
gait settled too late for a map per side (each needs its dimension + 3 states) it is the
mirrored step map's largest modulus squared (``headline_map`` says which).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Sequence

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


# ------------------------------------------------------------- stride and mirrored maps


@dataclass(frozen=True)
class Settling:
    """Where a sequence of section states settles (:func:`settled_from`).  ``step``: the
    first index of the settled tail, None if none; else ``failing`` names the coordinate
    that leaves the neighbourhood most on the shortest admissible tail, ``excess`` is its
    largest deviation in units of its cycle size, ``message`` says it in words."""
    step: Optional[int]
    tol: float
    failing: Optional[str] = None
    excess: Optional[float] = None
    message: Optional[str] = None


def _tail_ok(X, groups, k0, min_tail):
    """Group labels of X[k0:] and whether each group has at least ``min_tail`` states."""
    g = groups[k0:]
    labels = list(dict.fromkeys(groups.tolist()))
    return all(int(np.sum(g == lab)) >= min_tail for lab in labels)


def _deviation(X, groups, k0, scale):
    """|x_k - (mean of its group over X[k0:])| / scale for the states of X[k0:]."""
    tail, g = X[k0:], groups[k0:]
    dev = np.empty_like(tail)
    for lab in dict.fromkeys(g.tolist()):
        m = g == lab
        dev[m] = np.abs(tail[m] - tail[m].mean(axis=0)) / scale
    return dev


def settled_from(X: np.ndarray, *, scale: np.ndarray, groups: Optional[Sequence] = None, tol: float = 0.1,
                 min_tail: int = 4, names: Optional[Sequence[str]] = None, units: Optional[Sequence[str]] = None
                 ) -> Settling:
    """The first index k0 from which every state x_k (k >= k0) lies within ``tol`` x
    ``scale`` (per coordinate) of the mean of the states of its group (the supporting side)
    from k0 on, each group keeping at least ``min_tail`` states.  ``scale``: each
    coordinate's cycle size (positive)."""
    X = np.asarray(X, dtype=float)
    K, d = X.shape
    scale = np.asarray(scale, dtype=float)
    if scale.shape != (d,) or not np.all(scale > 0):
        raise ValueError(f"scale must be {d} positive numbers, got {scale!r}")
    groups = np.zeros(K, dtype=int) if groups is None else np.asarray(groups)
    names = list(names) if names is not None else [f"x{j}" for j in range(d)]
    units = list(units) if units is not None else [""] * d
    last = None
    for k0 in range(K):
        if not _tail_ok(X, groups, k0, min_tail):
            break
        last = k0
        if np.all(_deviation(X, groups, k0, scale) <= tol):
            return Settling(step=k0, tol=tol)
    if last is None:
        return Settling(step=None, tol=tol, message=f"{K} section state(s): fewer than {min_tail} per side")
    dev = _deviation(X, groups, last, scale)
    worst = dev.max(axis=0)
    j = int(np.argmax(worst))
    u = f" {units[j]}" if units[j] else ""
    msg = (f"{names[j]} does not settle: over the last {K - last} steps it strays up to "
           f"{worst[j] * scale[j]:.3g}{u} from its side's settled value, {worst[j]:.2f} of its cycle size "
           f"{scale[j]:.3g}{u} (the criterion allows {tol:g})")
    return Settling(step=None, tol=tol, failing=names[j], excess=float(worst[j]), message=msg)


@dataclass(frozen=True)
class ReturnMap:
    """A return map fitted in coordinates scaled by the cycle size and reduced to the
    directions the data excite: its multipliers (largest modulus first), the fit, and the
    fixed point in the original coordinates (None where I - A is singular)."""
    multipliers: np.ndarray
    max_modulus: float
    residual: float
    n_pairs: int
    dimension: int
    fixed_point: Optional[np.ndarray]

    def as_dict(self, names: Sequence[str]) -> dict:
        return {"multipliers": [[float(c.real), float(c.imag)] for c in self.multipliers],
                "moduli": [float(abs(c)) for c in self.multipliers],
                "max_modulus": self.max_modulus, "residual": self.residual, "n_pairs": self.n_pairs,
                "dimension": self.dimension,
                "fixed_point": None if self.fixed_point is None else
                {n: float(v) for n, v in zip(names, self.fixed_point)}}


def fit_reduced(X: np.ndarray, *, scale: np.ndarray, rank_tol: float = 1e-8) -> Optional[ReturnMap]:
    """Affine return map x_{j+1} = A x_j + b of the sequence X (n, d), fitted on
    (X - mean) / scale reduced to the singular directions above ``rank_tol`` of the largest.
    None when nothing is excited or there are fewer than r + 3 states for r directions."""
    X = np.asarray(X, dtype=float)
    if len(X) < 2:
        return None
    mu = X.mean(axis=0)
    Zs = (X - mu) / scale
    _U, s, Vt = np.linalg.svd(Zs, full_matrices=False)
    if not len(s) or s[0] == 0:
        return None
    r = int(np.sum(s > rank_tol * s[0]))
    if len(X) < r + 3:
        return None
    P = Vt[:r]
    Z = Zs @ P.T
    est = fit_return_map(X=Z)
    order = np.argsort(-np.abs(est.multipliers), kind="stable")
    zbar = Z.mean(axis=0)
    b = (Z[1:] - zbar - (Z[:-1] - zbar) @ est.A.T).mean(axis=0)
    fp = None
    try:
        zs = zbar + np.linalg.solve(np.eye(r) - est.A, b)
        if np.all(np.isfinite(zs)):
            fp = mu + scale * (zs @ P)
    except np.linalg.LinAlgError:
        pass
    return ReturnMap(multipliers=est.multipliers[order], max_modulus=est.max_modulus, residual=est.residual,
                     n_pairs=est.n_pairs, dimension=r, fixed_point=fp)


def _spread(X, groups, scale):
    """RMS distance of the states from their group's mean: scaled, and per coordinate."""
    dev = np.empty_like(X)
    for lab in dict.fromkeys(groups.tolist()):
        m = groups == lab
        dev[m] = X[m] - X[m].mean(axis=0)
    return float(np.sqrt(np.mean(np.sum((dev / scale) ** 2, axis=1)))), np.sqrt(np.mean(dev ** 2, axis=0))


SIDES = ("left", "right")


def _disagreement(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance between two sets of multipliers paired best (every pairing for a
    small set: sorting can pair a complex pair with two close real ones crosswise)."""
    from itertools import permutations

    if len(a) > 7:
        return float(np.max(np.abs(np.sort_complex(a) - np.sort_complex(b))))
    return float(min(np.max(np.abs(a - b[list(p)])) for p in permutations(range(len(b)))))


def analyse_cycle(*, t_ns: np.ndarray, X: np.ndarray, sides: Sequence[str], scale: np.ndarray,
                  mirror: np.ndarray, names: Sequence[str], units: Optional[Sequence[str]] = None,
                  tol: float = 0.1, linear_tol: float = 0.5, min_tail: int = 4,
                  rank_tol: float = 1e-8) -> Dict[str, object]:
    """The stride map, the mirrored step map, transient, spread and symmetry of the section
    states X (K, d) at the exchanges at ``t_ns`` with old support ``sides`` (module doc).
    ``scale``: each coordinate's cycle size; ``mirror``: its sign under the left/right
    reflection (y = mirror * x for right-support states).  Returns a JSON-ready dict; where
    a figure cannot be had, ``reason`` says why and the figure is None."""
    X = np.asarray(X, dtype=float)
    K, d = X.shape
    t_ns = np.asarray(t_ns, dtype=np.int64)
    sides = np.asarray(list(sides))
    bad = sorted(set(sides.tolist()) - set(SIDES))
    if bad:
        raise ValueError(f"sides must be 'left' or 'right', got {bad}")
    scale = np.asarray(scale, dtype=float)
    mirror = np.asarray(mirror, dtype=float)
    names = list(names)
    out: Dict[str, object] = {
        "transient_steps": None, "transient_time_s": None, "failing_coordinate": None,
        "stride": None, "max_multiplier_modulus": None, "stable": None,
        "spread": None, "spread_per_coordinate": None,
        "symmetric": None, "asymmetry": None, "mirrored": None, "reason": None, "headline_map": None,
    }
    counts = {s: int(np.sum(sides == s)) for s in SIDES}
    if min(counts.values()) < min_tail:
        out["reason"] = (f"{counts['left']} left- and {counts['right']} right-support exchange(s): the stride "
                         f"criterion needs at least {min_tail} of each side")
        return out
    st = settled_from(X, scale=scale, groups=sides, tol=tol, min_tail=min_tail, names=names, units=units)
    if st.step is None:
        out["failing_coordinate"] = st.failing
        out["reason"] = f"the stride's section states never settle into a cycle over {K} steps: {st.message}"
        return out
    k0 = st.step
    out["transient_steps"] = int(k0)
    out["transient_time_s"] = float(t_ns[k0] * 1e-9)
    tail, tail_sides = X[k0:], sides[k0:]
    sp, sp_c = _spread(tail, tail_sides, scale)
    out["spread"] = sp
    out["spread_per_coordinate"] = {n: float(v) for n, v in zip(names, sp_c)}
    lin = settled_from(X, scale=scale, groups=sides, tol=linear_tol, min_tail=min_tail, names=names).step
    k_lin = k0 if lin is None else min(lin, k0)
    maps = {}
    why = []
    for s in SIDES:
        Xs = X[k_lin:][sides[k_lin:] == s]
        m = fit_reduced(Xs, scale=scale, rank_tol=rank_tol)
        if m is None:
            why.append(f"{len(Xs)} {s}-support states from step {k_lin} on do not determine a stride map "
                       "(nothing excited, or fewer than its dimension + 3)")
        maps[s] = m
    if all(m is not None for m in maps.values()):
        head = max(SIDES, key=lambda s: maps[s].max_modulus)
        m = maps[head]
        stride = dict(m.as_dict(names), side=head, fit_from_step=int(k_lin),
                      by_side={s: maps[s].as_dict(names) for s in SIDES})
        if maps["left"].dimension == maps["right"].dimension:
            stride["side_disagreement"] = _disagreement(maps["left"].multipliers, maps["right"].multipliers)
        stride["fit"] = ("affine least squares x_{k+2} = A x_k + b per supporting side on the section scaled by "
                         f"the cycle size and reduced to the excited directions (singular values > {rank_tol:g} of "
                         f"the largest), from the first step within {linear_tol:g} of the cycle size (linear "
                         "regime) on; the headline is the side with the larger |multiplier|")
        out["stride"] = stride
        out["max_multiplier_modulus"] = m.max_modulus
        out["stable"] = bool(m.max_modulus < 1.0)
    else:
        out["reason"] = "; ".join(why)
    # the two sides' fixed points (of the stride maps; else their settled means) and their
    # distance after mirroring
    settled = {s: tail[tail_sides == s].mean(axis=0) for s in SIDES}
    # (a fitted fixed point only of a contracting map: near or past |lambda| = 1 it is ill-determined)
    fitted = all(m is not None and m.fixed_point is not None and m.max_modulus < 1.0 for m in maps.values())
    fixed = {s: maps[s].fixed_point for s in SIDES} if fitted else settled
    diff = fixed["left"] - mirror * fixed["right"]
    rel = np.abs(diff) / scale
    j = int(np.argmax(rel))
    symmetric = bool(np.all(rel <= tol))
    out["symmetric"] = symmetric
    out["asymmetry"] = {
        "distance": float(np.linalg.norm(diff / scale)),
        "distance_definition": "|x*_left - mirror(x*_right)| in units of the cycle size, x*_s the fixed point of "
                               "side s's stride map" + ("" if fitted else
                                                        " (no contracting fit here: the mean of its settled states)"),
        "per_coordinate": {n: float(v) for n, v in zip(names, diff)},
        "largest": names[j], "largest_relative": float(rel[j]),
        "fixed_points": {s: {n: float(v) for n, v in zip(names, fixed[s])} for s in SIDES},
    }
    # the mirrored step map: one map over every exchange, period 1 for a symmetric gait
    Y = np.where((sides == "right")[:, None], mirror * X, X)
    mir: Dict[str, object] = {"period": 1 if symmetric else 2, "transient_steps": None, "map": None,
                              "stride_equivalent_moduli": None, "reason": None}
    if not symmetric:
        mir["reason"] = (f"the two sides' settled states differ after mirroring ({names[j]} by "
                         f"{rel[j]:.2f} of its cycle size): a period-2 orbit in the mirrored frame, whose one-step "
                         "map is no return map; the stride map is the estimate")
    else:
        ms = settled_from(Y, scale=scale, tol=tol, min_tail=min_tail, names=names, units=units)
        mir["transient_steps"] = ms.step
        mm = fit_reduced(Y[k_lin:], scale=scale, rank_tol=rank_tol)
        if mm is None:
            mir["reason"] = f"{K - k_lin} mirrored states from step {k_lin} on do not determine a step map"
        else:
            mir["map"] = dict(mm.as_dict(names), fit_from_step=int(k_lin))
            mir["stride_equivalent_moduli"] = [float(abs(c) ** 2) for c in mm.multipliers]
    out["mirrored"] = mir
    out["headline_map"] = "stride" if out["stride"] is not None else None
    if out["stride"] is None and mir["map"] is not None:
        # a symmetric gait settled too late for one map per side (each needs its dimension + 3
        # states), but the mirrored step map uses every exchange: its multipliers squared are
        # the stride's (module doc), so they are the headline, said so
        mu = mir["map"]["max_modulus"]
        out["headline_map"] = "mirrored"
        out["max_multiplier_modulus"] = float(mu * mu)
        out["stable"] = bool(mu * mu < 1.0)
    return out
