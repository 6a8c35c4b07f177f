"""Decoding the recorded CDR messages: full-rate topics in bulk (numpy), the rare ones one by one.

A ``JointState`` or ``PoseStamped`` of one layout (the same names, the same array counts,
the same frame id length) has its numbers at fixed offsets, so the float64 arrays of a
whole chunk are gathered with numpy instead of deserialising message by message.  The
layout of each group is found by walking the CDR fields of one message of it (XCDR1, little
or big endian as the encapsulation says is not needed: ROS 2 writes little endian, checked),
never by its size: writers differ in what they leave after the last field.  rclpy /
Fast-CDR, for one, sizes a ``JointState`` with an empty ``effort`` 4 bytes longer than
this stack's encoder (220 against 216 bytes for the 16 joints) and leaves whatever the
buffer held in alignment gaps, so padding bytes are never compared or read.

The rare topics are deserialised with the Jazzy typestore (``rosbags``), without its check
that at most 3 bytes follow the last field, for the same reason.
"""

from __future__ import annotations

import struct
from typing import List, Tuple

import numpy as np

from vla_biped.ros.cdr import CdrError, align, check_encapsulation, frame_id, js_layout

from .compiled import same_masked

def _gather(buf8: np.ndarray, starts: np.ndarray, off: int, nbytes: int) -> np.ndarray:
    """(n, nbytes) uint8 of ``buf8[starts + off : ... + nbytes]``."""
    return buf8[(starts + off)[:, None] + np.arange(nbytes)[None, :]]


def stamps(buf8, D) -> np.ndarray:
    """Header stamps [ns] of CDR messages starting at D (the stamp is the first field)."""
    raw = _gather(buf8, D, 4, 8)
    sec = raw[:, :4].copy().view('<i4')[:, 0].astype(np.int64)
    nsec = raw[:, 4:].copy().view('<u4')[:, 0].astype(np.int64)
    return sec * 1_000_000_000 + nsec


def _f64_block(buf8, D, off, count):
    """(n, count) float64 at ``buf8[D + off:]``: gathered as float64 words (one view of the
    buffer per alignment residue), 8 times fewer indices than bytes."""
    A = D + off
    out = np.empty((len(A), count))
    res = A & 7
    buf = buf8.base if isinstance(buf8.base, (bytes, bytearray, memoryview)) else buf8
    for r in np.unique(res):
        g = np.nonzero(res == r)[0] if len(res) > 1 else np.arange(len(res))
        f = np.frombuffer(buf, '<f8', count=(len(buf8) - int(r)) // 8, offset=int(r))
        out[g] = f[((A[g] - r) >> 3)[:, None] + np.arange(count)[None, :]]
    return out


def decode_joint_states(buf8: np.ndarray, D: np.ndarray, DL: np.ndarray, want: Tuple[str, ...],
                        *, frames: bool = False):
    """Bulk decode of CDR JointStates at data offsets D (lengths DL): stamps (n,), position,
    velocity, effort (n, len(want)) in the order of ``want`` (NaN where a message has no such
    array) and, with ``frames``, the frame ids (n,) as a list of str.  Messages are grouped by
    their layout (the regions of :func:`js_layout`), one walk per group."""
    n = len(D)
    pos = np.full((n, len(want)), np.nan)
    vel = np.full((n, len(want)), np.nan)
    eff = np.full((n, len(want)), np.nan)
    frame_ids: List[str] = [''] * n if frames else []
    if n == 0:
        return np.zeros(0, np.int64), pos, vel, eff, frame_ids
    if np.any(DL < 16):
        raise CdrError('a JointState shorter than its header')
    st = stamps(buf8, D)
    flen = _gather(buf8, D, 12, 4).copy().view('<u4')[:, 0].astype(np.int64)
    todo = np.arange(n)
    while len(todo):
        i0 = todo[0]
        d0 = int(D[i0])
        msg0 = buf8[d0:d0 + int(DL[i0])].tobytes()
        names, arrays, regions = js_layout(msg0)
        fl0 = int(flen[i0])
        end0 = max(o + nb for o, nb in regions + [(d, 8 * c) for _cp, d, c in arrays])
        same = todo[(flen[todo] == fl0) & (DL[todo] >= end0)]
        # the layout's bytes (not the padding between them) equal the template's: one gather
        lo = regions[0][0]
        hi = max(o + nb for o, nb in regions)
        mask = np.zeros(hi - lo, bool)
        for off, nb_ in regions:
            mask[off - lo:off - lo + nb_] = True
        sig_ok = same_masked(buf8, D[same] + lo, np.frombuffer(msg0[lo:hi], np.uint8), np.nonzero(mask)[0])
        grp = same[sig_ok]
        idx = {nm: i for i, nm in enumerate(names)}
        cols = [idx.get(w, -1) for w in want]
        used = [(out, off, c) for out, (_cp, off, c) in zip((pos, vel, eff), arrays) if c == len(names) and c]
        if used:
            # the arrays of one layout lie at fixed distances: one gather of the words from
            # the first to the end of the last when those distances are whole words
            base = used[0][1]
            one = all((off - base) % 8 == 0 for _o, off, _c in used)
            span = _f64_block(buf8, D[grp], base, (used[-1][1] + 8 * used[-1][2] - base) // 8) if one else None
            sel = np.array([cj for cj in cols if cj >= 0], dtype=np.int64)
            dst = [j for j, cj in enumerate(cols) if cj >= 0]
            for out, off, c in used:
                blk = span[:, (off - base) // 8:(off - base) // 8 + c] if one else _f64_block(buf8, D[grp], off, c)
                out[np.ix_(grp, dst)] = blk[:, sel]
        if frames:
            if fl0 > 1:
                raw = np.ascontiguousarray(_gather(buf8, D[grp], 16, fl0 - 1))
                # one fixed-width bytes item per row: a 1-D unique (rows of uint8 sort slowly)
                uniq, inv = np.unique(raw.view(f'S{fl0 - 1}')[:, 0], return_inverse=True)
                texts = [u.decode('utf-8', 'replace') for u in uniq.tolist()]
                for k, g in zip(np.ravel(inv), grp):
                    frame_ids[g] = texts[k]
        done = np.zeros(n, bool)
        done[grp] = True
        todo = todo[~done[todo]]
    return st, pos, vel, eff, frame_ids


def decode_joint_state(raw: bytes) -> Tuple[int, str, List[str], np.ndarray, np.ndarray, np.ndarray]:
    """One CDR JointState: stamp [ns], frame id, names, position, velocity, effort."""
    names, arrays, _ = js_layout(raw)
    b8 = np.frombuffer(raw, np.uint8)
    D = np.zeros(1, np.int64)
    st = int(stamps(b8, D)[0])
    frame = frame_id(raw)
    vals = [np.frombuffer(raw, '<f8', c, off).copy() for _cp, off, c in arrays]
    return st, frame, names, vals[0], vals[1], vals[2]


def decode_pose_stamped(buf8: np.ndarray, D: np.ndarray, DL: np.ndarray = None) -> Tuple[np.ndarray, np.ndarray]:
    """Bulk decode of CDR PoseStamped: stamps (n,), position (n, 3)."""
    n = len(D)
    xyz = np.zeros((n, 3))
    if n == 0:
        return np.zeros(0, np.int64), xyz
    st = stamps(buf8, D)
    flen = _gather(buf8, D, 12, 4).copy().view('<u4')[:, 0].astype(np.int64)
    for fl in np.unique(flen):
        g = np.nonzero(flen == fl)[0]
        off = align(16 + int(fl), 8)
        if DL is not None and np.any(DL[g] < off + 56):
            raise CdrError('a PoseStamped shorter than its fields')
        xyz[g] = _f64_block(buf8, D[g], off, 3)
    return st, xyz


def deserialize(ts, raw: bytes, typ: str):
    """A rare message through the typestore, allowing bytes after its last field (see the
    module doc)."""
    check_encapsulation(raw)
    msgdef = ts.get_msgdef(typ)
    try:
        msg, pos = msgdef.deserialize_cdr_le(memoryview(raw)[4:], 0, msgdef.cls, ts)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise CdrError(f'could not deserialize {typ}: {exc}') from None
    if pos + 4 > len(raw):
        raise CdrError(f'{typ}: its fields run past the end of the message')
    return msg


__all__ = ['CdrError', 'stamps', 'js_layout', 'decode_joint_states', 'decode_joint_state',
           'decode_pose_stamped', 'deserialize', 'check_encapsulation']
