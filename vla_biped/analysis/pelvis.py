"""The pelvis kinematics of a replay: tree coordinates from the recorded joint states and the
pelvis centre of mass with the float operations of the plant's compiled kernels (so the
waist height and pelvis y of the log are the plant's to the bit)."""

from __future__ import annotations

import math
from typing import Dict

import numpy as np

from biped_sim import kernel as K
from biped_sim.frames import point_rows
from vla_biped.nodes import topics as T
from biped_sim.tree import Root

ROOTS = (Root('left', 'toe'), Root('left', 'heel'), Root('right', 'toe'), Root('right', 'heel'))
ROOT_CODE = {f'{r.side}_{r.pivot}': i for i, r in enumerate(ROOTS)}

def _cos_sin(q: np.ndarray):
    """cos, sin of every element through the C library (what the compiled kernels call), so
    that the kinematics below are the plant's to the bit."""
    m = len(q)
    return (np.fromiter(map(math.cos, q.tolist()), float, m), np.fromiter(map(math.sin, q.tolist()), float, m))


def chain_point_rows(kt, Q: np.ndarray, W: np.ndarray, body: int, off: np.ndarray) -> np.ndarray:
    """World position (m, 3) of the point ``off`` of ``body`` for every row of the tree
    coordinates Q (m, n), plus the tree root W (m, 3): the float operations of
    ``kernel._joint_transforms`` + ``contact.world_frames`` + ``contact.point_world`` (the
    plant's log: waist height, pelvis y) in the same order, vectorised over the rows and
    limited to the body's chain of ancestors."""
    chain = []
    i = int(body)
    while i >= 0:
        chain.append(i)
        i = int(kt.parent[i])
    chain.reverse()
    m = Q.shape[0]
    WR: Dict[int, np.ndarray] = {}
    Wp: Dict[int, np.ndarray] = {}
    for i in chain:
        ax = kt.axis[i]
        x, y, z = float(ax[0]), float(ax[1]), float(ax[2])
        R = np.empty((m, 3, 3))
        ph = np.empty((m, 3))
        if kt.jtype[i] == 1:
            R[:] = np.eye(3)
            for r in range(3):
                ph[:, r] = kt.p_hat[i, r] + kt.axis[i, r] * Q[:, i]
        else:
            c, s_ = _cos_sin(Q[:, i])
            C = 1.0 - c
            R[:, 0, 0] = c + x * x * C
            R[:, 0, 1] = x * y * C - z * s_
            R[:, 0, 2] = x * z * C + y * s_
            R[:, 1, 0] = y * x * C + z * s_
            R[:, 1, 1] = c + y * y * C
            R[:, 1, 2] = y * z * C - x * s_
            R[:, 2, 0] = z * x * C - y * s_
            R[:, 2, 1] = z * y * C + x * s_
            R[:, 2, 2] = c + z * z * C
            ph[:] = kt.p_hat[i]
        p = int(kt.parent[i])
        if p < 0:
            WR[i], Wp[i] = R, ph
            continue
        Rp, pp = WR[p], Wp[p]
        Ri = np.empty((m, 3, 3))
        pi = np.empty((m, 3))
        for r in range(3):
            acc = np.zeros(m)
            for c_ in range(3):
                sm = np.zeros(m)
                for k in range(3):
                    sm = sm + Rp[:, r, k] * R[:, k, c_]
                Ri[:, r, c_] = sm
                acc = acc + Rp[:, r, c_] * ph[:, c_]
            pi[:, r] = pp[:, r] + acc
        WR[i], Wp[i] = Ri, pi
    return point_rows(WR[int(body)], Wp[int(body)], off, W)


class TreeMaps:
    """Per support root: the tree, its packed kernel arrays, the anatomical -> tree maps
    (``perm``: tree index of each JOINT_NAMES joint, ``sgn``), the tree-order list of
    anatomical joints (power sums in the plant's order) and the pelvis COM."""

    def __init__(self, model):
        self.model = model
        self.trees = [model.tree(r) for r in ROOTS]
        self.kts = [K.pack(t) for t in self.trees]
        self.perm, self.sgn, self.order = [], [], []
        for t in self.trees:
            perm = np.array([t.joint_names.index(nm) for nm in T.JOINT_NAMES], dtype=np.int64)
            self.perm.append(perm)
            self.sgn.append(np.asarray(t.sign, dtype=float)[perm])
            inv = {int(j): a for a, j in enumerate(perm)}
            self.order.append(np.array([inv[j] for j in range(t.n) if j in inv], dtype=np.int64))
        self.pelvis = [t.body_names.index('pelvis') for t in self.trees]
        self._points: Dict[tuple, tuple] = {}
        self.pelvis_com = [np.ascontiguousarray(kt.com[b]) for kt, b in zip(self.kts, self.pelvis)]
        self.n = self.trees[0].n

    def tree_q(self, r: int, anat: np.ndarray, sup: np.ndarray) -> np.ndarray:
        """Tree coordinates (m, n) of root r from anatomical (m, 16) and support (m, 2: slip,
        pivot) values."""
        Q = np.zeros((anat.shape[0], self.n))
        Q[:, self.perm[r]] = self.sgn[r] * anat
        Q[:, 0] = sup[:, 0]
        Q[:, 1] = sup[:, 1]
        return Q

    def head_point(self, r: int, Q: np.ndarray, W: np.ndarray, point: str) -> np.ndarray:
        """World position (m, 3) of the point frame ``point`` (psi's head point: head_top or
        head_centre) for every row: the plant's log and ground truth to the bit."""
        hit = self._points.get((r, point))
        if hit is None:
            b, off = self.trees[r].point(point)
            hit = self._points[(r, point)] = (int(b), np.ascontiguousarray(off, dtype=float))
        return chain_point_rows(self.kts[r], Q, W, hit[0], hit[1])

    def pelvis_zy(self, r: int, Q: np.ndarray, W: np.ndarray) -> np.ndarray:
        """(z, y) of the pelvis COM for every row (waist height, pelvis y of the log)."""
        P = chain_point_rows(self.kts[r], Q, W, self.pelvis[r], self.pelvis_com[r])
        return P[:, [2, 1]]


