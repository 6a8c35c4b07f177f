"""Compiled dynamics kernel (numba): M(q), h + g, forward dynamics and the RK4 step.

This is the core dynamics (:class:`biped_sim.dynamics.Dynamics`: the passive and torque-driven
tests, the dynamics benchmark); :mod:`biped_sim.newton_euler` is the readable reference it
is tested against (to 1e-9), and Pinocchio is the independent check.  The contact step
computes the same M and h + g in world axes (:mod:`biped_sim.crba`, :mod:`biped_sim.rnea`,
from the world frames it already has) and factors M by the tree-sparse :mod:`biped_sim.ltl`,
tested against these.  The
equations are the same Newton-Euler recursion (Eqs. 1-14) written with scalar loops
over preallocated arrays, so nothing allocates inside a step:

* ``bias``: the recursion of Eqs. 1-14 with q_ddot = 0 gives h(q, q_dot) + g(q);
* ``mass_matrix``: instead of n recursions with unit accelerations (the reference
  does that), the composite-rigid-body form of the same recursion: the backward pass
  of Eqs. 9-12 accumulates each subtree's inertia, and column j of M is the generalised
  force the subtree of j exerts on every ancestor joint for q_ddot = e_j;
* ``forward_dynamics``: solves Eq. 15 for the free coordinates (locked ones, such as
  y1 and q1 in surface contact, keep q_ddot = 0) by Cholesky;
* ``rk4_step``: the classical Runge-Kutta step, the production integrator; its tableau
  (:func:`rk4_stage_state`, :func:`rk4_increment`) is the one the contact step
  (:mod:`biped_sim.contact.integrate`) integrates with.

All arrays are the tree's (:class:`~biped_sim.tree.KinematicTree`), packed by
:func:`pack`.  Units: SI, angles in rad.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba as nb
import numpy as np
from numba.core import types as nbtypes
from numba.experimental import structref

from .tree import KinematicTree

_JIT = dict(cache=True, fastmath=False, nogil=True, error_model="numpy")


# ----------------------------------------------------------------------------- kernel records

class _RecordType(nbtypes.StructRef):
    """numba's type of a :class:`Record` (a literal given for a field is typed as its plain type)."""

    def preprocess_fields(self, fields):
        return tuple((name, nbtypes.unliteral(typ)) for name, typ in fields)


class Record(structref.StructRefProxy):
    """A record of arrays and numbers the kernels take (the tree, a workspace, the contact
    geometry), made like a namedtuple (``Work(R=..., ...)``, ``_replace``) and read like one
    in Python: the attributes are those of the namedtuple it was made of, whose arrays are
    the ones the kernels read and write.

    Why not the namedtuple itself: numba passes a tuple to a compiled call by value, seven
    words for each array, and the contact step's calls take 30-60 arrays (the tree, the
    workspaces, the geometry): about 1 us a call, a third of a walk's period.  A structref is
    one pointer.  A namedtuple that holds a record must be a record too: numba's dispatcher
    types a tuple of arrays in C, but one holding a structref in Python, element by element
    (about 120 us a call from Python).  Subclasses name their namedtuple (``_tuple``) and a cached compiled
    constructor (``_new``).

    Reading a record in a kernel: take the arrays (and numbers) a loop uses into locals
    before the loop.  Read as ``rec.field[i]`` inside a loop that stores, the record's payload
    and the field's data pointer are loaded again after every store (numba tells LLVM nothing
    of aliasing, so any store might have changed the record): in the walk's contact solve
    those reloads, not the arithmetic, held most of the samples (README, "The records' arrays
    in locals").
    """

    _tuple = None       # the namedtuple class of the fields
    _fields = ()        # its field names
    _new = None         # the compiled constructor (numba.njit(cache=True) of ``cls(*args)``)

    def __new__(cls, *args, **fields):
        return cls._make(cls._tuple(*args, **fields))

    @classmethod
    def _make(cls, values):
        rec = cls._new(*values)
        rec._py = values
        # plain instance attributes: Python reads them at a namedtuple's speed
        rec.__dict__.update(zip(values._fields, values))
        return rec

    def _replace(self, **fields):
        return self._make(self._py._replace(**fields))

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(self._tuple._fields)})"


_RECORD_CLASSES: dict = {}     # numba type class -> Record subclass


def _record(cls, typ, fields: str, **kw):
    """Register ``cls`` (a :class:`Record` subclass) and its numba type ``typ`` (a
    ``structref.register``-ed :class:`_RecordType` subclass) for the namedtuple fields
    ``fields``.  The type and the compiled constructor (``cls._new``, set by the caller) are
    module-level names: numba's cache finds them by name."""
    cls._tuple = namedtuple(cls.__name__, fields, **kw)
    cls._fields = cls._tuple._fields
    structref.define_proxy(cls, typ, list(cls._fields))
    _RECORD_CLASSES[typ] = cls


def record_class(typ) -> type:
    """The :class:`Record` subclass of the numba record type ``typ`` (an instance)."""
    return _RECORD_CLASSES[type(typ)]


class KTree(Record):
    """The tree's arrays, as :func:`pack` makes them, and ``principal``: every link's
    inertia is diagonal in its frame."""


class Work(Record):
    """One kernel caller's scratch arrays (:func:`workspace`)."""


@structref.register
class _KTreeType(_RecordType):
    pass


@structref.register
class _WorkType(_RecordType):
    pass


_record(KTree, _KTreeType, "parent jtype axis p_hat mass com inertia damping gravity principal")
_record(Work, _WorkType, "R ph w wd a f nn Ic hc mc T M ar b L y rhs qdd kq kv pk qs qds locked Sw lp loc Iw rc lv Mpar")


@nb.njit(cache=True)
def _new_ktree(*args):
    return KTree(*args)


@nb.njit(cache=True)
def _new_work(*args):
    return Work(*args)


KTree._new = _new_ktree
Work._new = _new_work


def pack(tree: KinematicTree) -> KTree:
    """Contiguous, writable float64/int64 copies of a tree's arrays, as the kernel takes them.

    Always copies: numba types a read-only array differently from a writable one, and
    one array type per argument keeps the kernel compiled once.
    """
    def c(a, dt):
        return np.array(a, dtype=dt, order="C", copy=True)
    return KTree(
        parent=c(tree.parent, np.int64), jtype=c(tree.jtype, np.int64), axis=c(tree.axis, np.float64),
        p_hat=c(tree.p_hat, np.float64), mass=c(tree.mass, np.float64), com=c(tree.com, np.float64),
        inertia=c(tree.inertia, np.float64), damping=c(tree.damping, np.float64),
        gravity=float(tree.gravity), principal=_principal(tree.inertia),
    )


def _principal(inertia) -> bool:
    """Every link's inertia (n, 3, 3) is diagonal in its own frame (principal axes, as the
    model's links are): :func:`biped_sim.crba.mass_matrix_world` then leaves out the
    products with the zero entries."""
    I = np.asarray(inertia, dtype=float)
    return bool(np.array_equal(I, I * np.eye(3)))


def workspace(n: int) -> Work:
    """Scratch arrays for one kernel caller (not shared between threads).  ``Mpar``: the
    parent array for which M's entries between branches were last cleared (-2: never; see
    :func:`biped_sim.crba.mass_matrix_world`)."""
    z = np.zeros
    return Work(R=z((n, 3, 3)), ph=z((n, 3)), w=z((n, 3)), wd=z((n, 3)), a=z((n, 3)),
                f=z((n, 3)), nn=z((n, 3)), Ic=z((n, 3, 3)), hc=z((n, 3)), mc=z(n), T=z((3, 3)),
                M=z((n, n)), ar=z(n), b=z(n), L=z((n, n)), y=z(n), rhs=z(n), qdd=z(n),
                kq=z((4, n)), kv=z((4, n)), pk=z((4, 2)), qs=z(n), qds=z(n),
                locked=np.zeros(n, dtype=np.bool_), Sw=z((n, 6)), lp=np.zeros(n, dtype=np.int64),
                loc=np.zeros(n, dtype=np.int64), Iw=z((n, 3, 3)), rc=z((n, 3)),
                lv=np.full(1, -1, dtype=np.int64), Mpar=np.full(n, -2, dtype=np.int64))


# ----------------------------------------------------------------------------- small helpers

@nb.njit(inline="always", **_JIT)
def _rot(ax, q, R):
    x, y, z = ax[0], ax[1], ax[2]
    c, s = math.cos(q), math.sin(q)
    C = 1.0 - c
    R[0, 0] = c + x * x * C
    R[0, 1] = x * y * C - z * s
    R[0, 2] = x * z * C + y * s
    R[1, 0] = y * x * C + z * s
    R[1, 1] = c + y * y * C
    R[1, 2] = y * z * C - x * s
    R[2, 0] = z * x * C - y * s
    R[2, 1] = z * y * C + x * s
    R[2, 2] = c + z * z * C


@nb.njit(**_JIT)
def _joint_transforms(kt, q, R, ph):
    """parent_R_i and the joint origin in the parent frame (slide included) for every body."""
    n = q.shape[0]
    # in locals before the loops (see kernel.Record)
    jtype, p_hat, axis = kt.jtype, kt.p_hat, kt.axis
    for i in range(n):
        if jtype[i] == 1:
            for r in range(3):
                for c in range(3):
                    R[i, r, c] = 1.0 if r == c else 0.0
                ph[i, r] = p_hat[i, r] + axis[i, r] * q[i]
        else:
            _rot(axis[i], q[i], R[i])
            for r in range(3):
                ph[i, r] = p_hat[i, r]


# ----------------------------------------------------------------------------- h + g (Eqs. 1-14)

@nb.njit(inline="always", **_JIT)
def world_axis(kt, WR, i):
    """Joint i's axis in world axes: its parent's world rotation times the axis (the axis
    itself at the root, whose parent is the ground)."""
    return world_axis_of(kt.axis, kt.parent, WR, i)


@nb.njit(inline="always", **_JIT)
def world_axis_of(axis, parent, WR, i):
    """:func:`world_axis` from the tree's arrays ``axis`` (n, 3) and ``parent`` (n,)."""
    e0, e1, e2 = axis[i, 0], axis[i, 1], axis[i, 2]
    p = parent[i]
    if p < 0:
        return e0, e1, e2
    Rp = WR[p]
    return (Rp[0, 0] * e0 + Rp[0, 1] * e1 + Rp[0, 2] * e2,
            Rp[1, 0] * e0 + Rp[1, 1] * e1 + Rp[1, 2] * e2,
            Rp[2, 0] * e0 + Rp[2, 1] * e1 + Rp[2, 2] * e2)


@nb.njit(inline="always", **_JIT)
def parent_motion(w, wd, a, p, g):
    """The parent's (w, wd, a) a child's recursion starts from, a 9-tuple: body p's rows, or
    for the root (p < 0) the ground's, at rest and accelerating upward at g (which puts
    gravity into every link, Eqs. 1-14 with q_ddot = 0)."""
    if p < 0:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g
    return w[p, 0], w[p, 1], w[p, 2], wd[p, 0], wd[p, 1], wd[p, 2], a[p, 0], a[p, 1], a[p, 2]


@nb.njit(inline="always", **_JIT)
def carried_acc(ap0, ap1, ap2, dp0, dp1, dp2, wp0, wp1, wp2, x0, x1, x2):
    """The acceleration of a point x fixed in a body whose origin accelerates at ap, turning
    at wp with wd = dp: ap + dp x x + wp x (wp x x) (Eqs. 3, 7), in any one set of axes."""
    c0 = wp1 * x2 - wp2 * x1
    c1 = wp2 * x0 - wp0 * x2
    c2 = wp0 * x1 - wp1 * x0
    return (ap0 + (dp1 * x2 - dp2 * x1) + (wp1 * c2 - wp2 * c1),
            ap1 + (dp2 * x0 - dp0 * x2) + (wp2 * c0 - wp0 * c2),
            ap2 + (dp0 * x1 - dp1 * x0) + (wp0 * c1 - wp1 * c0))


@nb.njit(inline="always", **_JIT)
def joint_motion(slide, z0, z1, z2, v, wp0, wp1, wp2, dp0, dp1, dp2, t0, t1, t2):
    """The child's (w, wd, a) across its joint for q_ddot = 0, from the parent's w, wd (wp,
    dp) and the acceleration t of the child's origin riding on the parent: a revolute joint
    of axis z and rate v adds z v to w and wp x z v to wd (Eqs. 1-3), a slide adds the
    Coriolis 2 wp x z v to a (Eqs. 5-7).  In any one set of axes; a 9-tuple."""
    if slide:
        return (wp0, wp1, wp2, dp0, dp1, dp2,
                t0 + 2.0 * (wp1 * z2 - wp2 * z1) * v, t1 + 2.0 * (wp2 * z0 - wp0 * z2) * v,
                t2 + 2.0 * (wp0 * z1 - wp1 * z0) * v)
    return (wp0 + z0 * v, wp1 + z1 * v, wp2 + z2 * v, dp0 + (wp1 * z2 - wp2 * z1) * v,
            dp1 + (wp2 * z0 - wp0 * z2) * v, dp2 + (wp0 * z1 - wp1 * z0) * v, t0, t1, t2)


@nb.njit(inline="always", **_JIT)
def link_wrench(m, I, s, w, wd, a, f_in, n_in):
    """One link of the Newton-Euler recursion's way in (Eqs. 4, 8-12), in any one set of axes:
    the force and the moment about the link's origin, (f0, f1, f2, n0, n1, n2), that it
    passes to its joint: f_in + m s_ddot and n_in + I wd + w x I w + s x m s_ddot, with
    s_ddot = a + wd x s + w x (w x s) its centre of mass's acceleration (a the origin's).
    m [kg]; I (3, 3) the inertia about the centre of mass; s (3,) the centre of mass from the
    origin; w, wd, a (3,) the link's angular velocity, acceleration and origin acceleration;
    f_in, n_in (3,) what its children pass on, about its origin."""
    s0, s1, s2 = s[0], s[1], s[2]
    w0, w1, w2 = w[0], w[1], w[2]
    d0, d1, d2 = wd[0], wd[1], wd[2]
    c0 = w1 * s2 - w2 * s1
    c1 = w2 * s0 - w0 * s2
    c2 = w0 * s1 - w1 * s0
    F0 = m * (a[0] + (d1 * s2 - d2 * s1) + (w1 * c2 - w2 * c1))
    F1 = m * (a[1] + (d2 * s0 - d0 * s2) + (w2 * c0 - w0 * c2))
    F2 = m * (a[2] + (d0 * s1 - d1 * s0) + (w0 * c1 - w1 * c0))
    Iw0 = I[0, 0] * w0 + I[0, 1] * w1 + I[0, 2] * w2
    Iw1 = I[1, 0] * w0 + I[1, 1] * w1 + I[1, 2] * w2
    Iw2 = I[2, 0] * w0 + I[2, 1] * w1 + I[2, 2] * w2
    n0 = n_in[0] + I[0, 0] * d0 + I[0, 1] * d1 + I[0, 2] * d2 + (w1 * Iw2 - w2 * Iw1) + (s1 * F2 - s2 * F1)
    n1 = n_in[1] + I[1, 0] * d0 + I[1, 1] * d1 + I[1, 2] * d2 + (w2 * Iw0 - w0 * Iw2) + (s2 * F0 - s0 * F2)
    n2 = n_in[2] + I[2, 0] * d0 + I[2, 1] * d1 + I[2, 2] * d2 + (w0 * Iw1 - w1 * Iw0) + (s0 * F1 - s1 * F0)
    return f_in[0] + F0, f_in[1] + F1, f_in[2] + F2, n0, n1, n2


@nb.njit(**_JIT)
def _bias(kt, q, qd, gscale, ws):
    """h(q, q_dot) + g(q) into ws.b, assuming _joint_transforms has filled ws.R, ws.ph."""
    n = q.shape[0]
    R, ph, w, wd, a, f, nn, b = ws.R, ws.ph, ws.w, ws.wd, ws.a, ws.f, ws.nn, ws.b
    g = kt.gravity * gscale
    for i in range(n):
        p = kt.parent[i]
        e0, e1, e2 = kt.axis[i, 0], kt.axis[i, 1], kt.axis[i, 2]
        wp0, wp1, wp2, dp0, dp1, dp2, ap0, ap1, ap2 = parent_motion(w, wd, a, p, g)
        # pdd_p + wd_p x p_hat + w_p x (w_p x p_hat), in the parent frame (Eqs. 3, 7)
        t0, t1, t2 = carried_acc(ap0, ap1, ap2, dp0, dp1, dp2, wp0, wp1, wp2, ph[i, 0], ph[i, 1], ph[i, 2])
        Ri = R[i]
        # R^T times parent-frame vectors
        rw0 = Ri[0, 0] * wp0 + Ri[1, 0] * wp1 + Ri[2, 0] * wp2
        rw1 = Ri[0, 1] * wp0 + Ri[1, 1] * wp1 + Ri[2, 1] * wp2
        rw2 = Ri[0, 2] * wp0 + Ri[1, 2] * wp1 + Ri[2, 2] * wp2
        rd0 = Ri[0, 0] * dp0 + Ri[1, 0] * dp1 + Ri[2, 0] * dp2
        rd1 = Ri[0, 1] * dp0 + Ri[1, 1] * dp1 + Ri[2, 1] * dp2
        rd2 = Ri[0, 2] * dp0 + Ri[1, 2] * dp1 + Ri[2, 2] * dp2
        ra0 = Ri[0, 0] * t0 + Ri[1, 0] * t1 + Ri[2, 0] * t2
        ra1 = Ri[0, 1] * t0 + Ri[1, 1] * t1 + Ri[2, 1] * t2
        ra2 = Ri[0, 2] * t0 + Ri[1, 2] * t1 + Ri[2, 2] * t2
        (w[i, 0], w[i, 1], w[i, 2], wd[i, 0], wd[i, 1], wd[i, 2], a[i, 0], a[i, 1], a[i, 2]) = joint_motion(
            kt.jtype[i] == 1, e0, e1, e2, qd[i], rw0, rw1, rw2, rd0, rd1, rd2, ra0, ra1, ra2)
    # backward pass (Eqs. 9-12) in reverse topological order; children add into parents
    for i in range(n):
        for r in range(3):
            f[i, r] = 0.0
            nn[i, r] = 0.0
    for i in range(n - 1, -1, -1):
        f0, f1, f2, n0, n1, n2 = link_wrench(kt.mass[i], kt.inertia[i], kt.com[i], w[i], wd[i], a[i], f[i], nn[i])
        e0, e1, e2 = kt.axis[i, 0], kt.axis[i, 1], kt.axis[i, 2]
        if kt.jtype[i] == 1:
            b[i] = e0 * f0 + e1 * f1 + e2 * f2          # Eq. 14
        else:
            b[i] = e0 * n0 + e1 * n1 + e2 * n2          # Eq. 13
        p = kt.parent[i]
        if p >= 0:
            Ri = R[i]
            Rf0 = Ri[0, 0] * f0 + Ri[0, 1] * f1 + Ri[0, 2] * f2
            Rf1 = Ri[1, 0] * f0 + Ri[1, 1] * f1 + Ri[1, 2] * f2
            Rf2 = Ri[2, 0] * f0 + Ri[2, 1] * f1 + Ri[2, 2] * f2
            x0, x1, x2 = ph[i, 0], ph[i, 1], ph[i, 2]
            f[p, 0] += Rf0
            f[p, 1] += Rf1
            f[p, 2] += Rf2
            nn[p, 0] += Ri[0, 0] * n0 + Ri[0, 1] * n1 + Ri[0, 2] * n2 + (x1 * Rf2 - x2 * Rf1)
            nn[p, 1] += Ri[1, 0] * n0 + Ri[1, 1] * n1 + Ri[1, 2] * n2 + (x2 * Rf0 - x0 * Rf2)
            nn[p, 2] += Ri[2, 0] * n0 + Ri[2, 1] * n1 + Ri[2, 2] * n2 + (x0 * Rf1 - x1 * Rf0)


# ----------------------------------------------------------------------------- M(q)

@nb.njit(**_JIT)
def _mass_matrix(kt, ws):
    """M(q) into ws.M (full, symmetric), assuming ws.R and ws.ph are filled.

    Composite inertia of each subtree about its own frame origin, as (mc, hc, Ic):
    mass, first moment mc * com, rotational inertia about the origin.  Also fills
    ws.ar: ar[j] is the vertical (ground-frame z) force the ground exerts on the
    root per unit q_ddot_j, so that the support's normal force is
    ar . q_ddot + f_0,z(bias) (the coordinate tree has no vertical joint to carry it).
    """
    n = kt.mass.shape[0]
    R, ph, Ic, hc, mc, M, T = ws.R, ws.ph, ws.Ic, ws.hc, ws.mc, ws.M, ws.T
    for r in range(n):
        for c in range(n):
            M[r, c] = 0.0  # entries between joints on different branches stay zero
    Mpar, parent = ws.Mpar, kt.parent
    for i in range(n):          # what crba.mass_matrix_world relies on (see there)
        Mpar[i] = parent[i]
    for i in range(n):
        m = kt.mass[i]
        s0, s1, s2 = kt.com[i, 0], kt.com[i, 1], kt.com[i, 2]
        mc[i] = m
        hc[i, 0], hc[i, 1], hc[i, 2] = m * s0, m * s1, m * s2
        ss = s0 * s0 + s1 * s1 + s2 * s2
        for r in range(3):
            for c in range(3):
                Ic[i, r, c] = kt.inertia[i, r, c] - m * kt.com[i, r] * kt.com[i, c]
            Ic[i, r, r] += m * ss
    for i in range(n - 1, 0, -1):
        p = kt.parent[i]
        if p < 0:
            continue
        Ri = R[i]
        m = mc[i]
        x0, x1, x2 = ph[i, 0], ph[i, 1], ph[i, 2]
        # h' = R h (child first moment in parent axes, about the child origin)
        h0 = Ri[0, 0] * hc[i, 0] + Ri[0, 1] * hc[i, 1] + Ri[0, 2] * hc[i, 2]
        h1 = Ri[1, 0] * hc[i, 0] + Ri[1, 1] * hc[i, 1] + Ri[1, 2] * hc[i, 2]
        h2 = Ri[2, 0] * hc[i, 0] + Ri[2, 1] * hc[i, 1] + Ri[2, 2] * hc[i, 2]
        # R Ic R^T
        for r in range(3):
            for c in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Ri[r, k] * (Ic[i, k, 0] * Ri[c, 0] + Ic[i, k, 1] * Ri[c, 1] + Ic[i, k, 2] * Ri[c, 2])
                T[r, c] = acc
        # parallel axis with first moment: -m [x]^2 - [x][h'] - [h'][x]
        xh = x0 * h0 + x1 * h1 + x2 * h2
        xx = x0 * x0 + x1 * x1 + x2 * x2
        xv = (x0, x1, x2)
        hv = (h0, h1, h2)
        for r in range(3):
            for c in range(3):
                d = 1.0 if r == c else 0.0
                T[r, c] += m * (xx * d - xv[r] * xv[c]) + 2.0 * xh * d - xv[r] * hv[c] - hv[r] * xv[c]
        for r in range(3):
            for c in range(3):
                Ic[p, r, c] += T[r, c]
        mc[p] += m
        hc[p, 0] += h0 + m * x0
        hc[p, 1] += h1 + m * x1
        hc[p, 2] += h2 + m * x2
    for j in range(n):
        e0, e1, e2 = kt.axis[j, 0], kt.axis[j, 1], kt.axis[j, 2]
        I = Ic[j]
        hx, hy, hz = hc[j, 0], hc[j, 1], hc[j, 2]
        if kt.jtype[j] == 1:   # S = (0, e): L = m e, H = h x e
            L0, L1, L2 = mc[j] * e0, mc[j] * e1, mc[j] * e2
            H0 = hy * e2 - hz * e1
            H1 = hz * e0 - hx * e2
            H2 = hx * e1 - hy * e0
            M[j, j] = e0 * L0 + e1 * L1 + e2 * L2
        else:                  # S = (e, 0): L = e x h, H = Ic e
            L0 = e1 * hz - e2 * hy
            L1 = e2 * hx - e0 * hz
            L2 = e0 * hy - e1 * hx
            H0 = I[0, 0] * e0 + I[0, 1] * e1 + I[0, 2] * e2
            H1 = I[1, 0] * e0 + I[1, 1] * e1 + I[1, 2] * e2
            H2 = I[2, 0] * e0 + I[2, 1] * e1 + I[2, 2] * e2
            M[j, j] = e0 * H0 + e1 * H1 + e2 * H2
        k = j
        while kt.parent[k] >= 0:
            Rk = R[k]
            x0, x1, x2 = ph[k, 0], ph[k, 1], ph[k, 2]
            RL0 = Rk[0, 0] * L0 + Rk[0, 1] * L1 + Rk[0, 2] * L2
            RL1 = Rk[1, 0] * L0 + Rk[1, 1] * L1 + Rk[1, 2] * L2
            RL2 = Rk[2, 0] * L0 + Rk[2, 1] * L1 + Rk[2, 2] * L2
            RH0 = Rk[0, 0] * H0 + Rk[0, 1] * H1 + Rk[0, 2] * H2 + (x1 * RL2 - x2 * RL1)
            RH1 = Rk[1, 0] * H0 + Rk[1, 1] * H1 + Rk[1, 2] * H2 + (x2 * RL0 - x0 * RL2)
            RH2 = Rk[2, 0] * H0 + Rk[2, 1] * H1 + Rk[2, 2] * H2 + (x0 * RL1 - x1 * RL0)
            L0, L1, L2, H0, H1, H2 = RL0, RL1, RL2, RH0, RH1, RH2
            k = kt.parent[k]
            a0, a1, a2 = kt.axis[k, 0], kt.axis[k, 1], kt.axis[k, 2]
            if kt.jtype[k] == 1:
                val = a0 * L0 + a1 * L1 + a2 * L2
            else:
                val = a0 * H0 + a1 * H1 + a2 * H2
            M[j, k] = val
            M[k, j] = val
        ws.ar[j] = L2


# ----------------------------------------------------------------------------- forward dynamics

@nb.njit(**_JIT)
def _chol(M, free, L):
    """Cholesky factor L of M[free, free] (lower, in L[:k, :k]); False if not positive definite."""
    k = free.shape[0]
    for a in range(k):
        ia = free[a]
        for bb in range(a + 1):
            s = M[ia, free[bb]]
            for c in range(bb):
                s -= L[a, c] * L[bb, c]
            if a == bb:
                if s <= 0.0:
                    return False
                L[a, a] = math.sqrt(s)
            else:
                L[a, bb] = s / L[bb, bb]
    return True


@nb.njit(**_JIT)
def _chol_solve(L, free, rhs_full, y, out_full):
    """out_full[free] = M_ff^-1 rhs_full[free] using the factor L of _chol; out elsewhere 0."""
    k = free.shape[0]
    n = out_full.shape[0]
    for a in range(k):
        s = rhs_full[free[a]]
        for c in range(a):
            s -= L[a, c] * y[c]
        y[a] = s / L[a, a]
    for a in range(k - 1, -1, -1):
        s = y[a]
        for c in range(a + 1, k):
            s -= L[c, a] * y[c]
        y[a] = s / L[a, a]
    for i in range(n):
        out_full[i] = 0.0
    for a in range(k):
        out_full[free[a]] = y[a]


@nb.njit(**_JIT)
def _solve_free(M, rhs, free, L, y, out):
    """out[free] = M[free, free]^-1 rhs[free] by Cholesky; out elsewhere = 0.  False if not PD."""
    if not _chol(M, free, L):
        return False
    _chol_solve(L, free, rhs, y, out)
    return True


@nb.njit(**_JIT)
def _accel(kt, q, qd, tau, free, friction, ws, out):
    _joint_transforms(kt, q, ws.R, ws.ph)
    _bias(kt, q, qd, 1.0, ws)
    _mass_matrix(kt, ws)
    n = q.shape[0]
    rhs = ws.rhs
    for i in range(n):
        rhs[i] = tau[i] - ws.b[i] - friction * kt.damping[i] * qd[i]
    return _solve_free(ws.M, rhs, free, ws.L, ws.y, out)


@nb.njit(**_JIT)
def forward_dynamics_k(kt, q, qd, tau, free, friction, ws, out):
    """q_ddot (n,) of Eq. 15 for the free coordinates; ``friction`` scales D q_dot (1 or 0)."""
    return _accel(kt, q, qd, tau, free, friction, ws, out)


@nb.njit(**_JIT)
def mass_matrix_k(kt, q, ws):
    _joint_transforms(kt, q, ws.R, ws.ph)
    _mass_matrix(kt, ws)
    return ws.M.copy()


@nb.njit(**_JIT)
def bias_k(kt, q, qd, ws):
    _joint_transforms(kt, q, ws.R, ws.ph)
    _bias(kt, q, qd, 1.0, ws)
    return ws.b.copy()


@nb.njit(**_JIT)
def rk4_stage_state(q0, v0, kq, kv, s, h, qo, vo):
    """The state (qo, vo) of stage s (1, 2, 3) of a classical RK4 step of length h [s] from
    (q0, v0): advanced by c_s h (c = 1/2, 1/2, 1) along the slopes of stage s - 1 (kq, kv: (4, n))."""
    hh = h if s == 3 else 0.5 * h
    for i in range(q0.shape[0]):
        qo[i] = q0[i] + hh * kq[s - 1, i]
        vo[i] = v0[i] + hh * kv[s - 1, i]


@nb.njit(**_JIT)
def rk4_increment(k, i, h):
    """The RK4 step's increment h/6 (k1 + 2 k2 + 2 k3 + k4) of component i, stage slopes k[s, i]."""
    h6 = h / 6.0
    return h6 * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])


@nb.njit(**_JIT)
def rk4_step(kt, q, qd, tau, free, friction, dt, ws, books):
    """Advance (q, qd) in place by one RK4 step of length dt [s] under constant tau.

    ``books`` (2,) accumulates, with the same RK4 stages so that the energy balance
    closes to the integrator's order: books[0] += integral of tau . q_dot dt (Eq. 25,
    input energy [J]), books[1] += integral of q_dot^T D q_dot dt (viscous loss [J]).
    Locked coordinates (not in ``free``) keep their q and get q_dot = 0.  Returns False
    (and leaves the state unchanged) if M restricted to the free coordinates is not
    positive definite at a stage.
    """
    n = q.shape[0]
    kq, kv, pk = ws.kq, ws.kv, ws.pk
    qs, qds, acc, locked = ws.qs, ws.qds, ws.qdd, ws.locked
    for i in range(n):
        locked[i] = True
    for a in range(free.shape[0]):
        locked[free[a]] = False
    for i in range(n):
        if locked[i]:
            qd[i] = 0.0
    for i in range(n):
        qs[i] = q[i]
        qds[i] = qd[i]
    for s in range(4):
        if s > 0:
            rk4_stage_state(q, qd, kq, kv, s, dt, qs, qds)
        if not _accel(kt, qs, qds, tau, free, friction, ws, acc):
            return False
        pk[s, 0], pk[s, 1] = _powers(kt, qds, tau, friction)
        for i in range(n):
            kq[s, i] = qds[i]
            kv[s, i] = acc[i]
    books[0] += rk4_increment(pk, 0, dt)
    books[1] += rk4_increment(pk, 1, dt)
    for i in range(n):
        q[i] += rk4_increment(kq, i, dt)
        qd[i] += rk4_increment(kv, i, dt)
    return True


@nb.njit(**_JIT)
def rk4_run(kt, q, qd, tau, free, friction, dt, n_steps, ws, books):
    """n_steps RK4 steps under constant tau; returns the number completed."""
    for s in range(n_steps):
        if not rk4_step(kt, q, qd, tau, free, friction, dt, ws, books):
            return s
    return n_steps


@nb.njit(inline="always", **_JIT)
def _powers(kt, qd, tau, friction):
    """(input power tau . q_dot [W], viscous power q_dot^T D q_dot [W])."""
    pin = 0.0
    pv = 0.0
    for i in range(qd.shape[0]):
        pin += tau[i] * qd[i]
        pv += friction * kt.damping[i] * qd[i] * qd[i]
    return pin, pv
