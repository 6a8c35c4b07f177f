"""Streaming replay of a recorded run: a rosbag2 MCAP bag -> the per-period log and the events.

:func:`replay` reads a bag directory (``metadata.yaml`` + ``*.mcap``) or a bare ``.mcap`` file,
written by this stack (:class:`~biped_sim.ros.recorder.BagRecorder`) or by any other rosbag2
MCAP writer (``ros2 bag record -s mcap``, ``rosbags.rosbag2.Writer``) with the topics of
:mod:`biped_sim.nodes.topics`, and rebuilds from the recorded messages alone what
:func:`biped_control.summary.summarize` and the plots need:

* the closed-loop log, one row per sampling period ``k`` (columns ``LOG_NAMES[:16]`` of
  :mod:`biped_control.loop`: t, q8, q8_dot, head z, waist z, power (signed, absolute,
  positive part), gait-mode code, support side, pelvis y, head y, pivot, tree root x/y/z),
  from the state at ``t_k`` (``/joint_states`` + ``/support/joint_states`` -> the tree
  coordinates q, q_dot of ``model.tree(Root(side, pivot))``, tree angle = sign * anatomical
  angle), the effort of the ``/joint_states`` at ``t_k+1`` (the torque applied over period
  k), ``/head_pose/ground_truth`` (psi's head point) and the forward kinematics of the
  pelvis centre of mass (the float operations of the compiled kernels the plant logs with,
  vectorised over the periods, so the values are the plant's to the bit);
* the hybrid events (``/gait/events``), footsteps (``/gait/footstep``), the states at the
  support exchanges (``/gait/exchange_state``, the Poincare section of the cycle analysis),
  the gait modes on change (``/gait/mode``), the last energy books (``/energy``), the final
  time (last ``/clock``) and the run's end (``run_end``).

Streaming
---------
The MCAP records are walked sequentially; each chunk (at most ``chunk_size`` bytes, 1 MiB
for this stack's recorder) is decompressed (zstd, lz4 or none), its CRC checked, its
messages located from the Message Index records that follow it (or by walking its records
where there are none), and the messages of the full-rate topics are decoded *in bulk*: a ``JointState`` or ``PoseStamped``
of a fixed layout (same names, same frame id length) is a fixed byte pattern, so the
float64 arrays of a whole chunk are gathered with numpy instead of deserializing message
by message.  The rare topics are deserialized with the Jazzy typestore.  The states of
the full-rate topics are paired by their header **stamps**, not by log time or file
order (a chunk boundary, or a real recorder's receive-time log stamps, change nothing);
every chunk's messages are taken in log-time order.  Topics the analysis does not use
(``/tf`` beyond a model check, ``/head_pose``, the commands, contact wrenches) are counted
and skipped.  What is kept grows only with the outputs: 16 floats per period for the log,
the tree coordinates every ``QLOG_EVERY`` periods (stick figures), one record per event,
footstep and exchange.

Bad input
---------
* not a bag (no MCAP magic, a directory without ``.mcap``, sqlite3 storage): :class:`BagError`;
* a bag without the needed topics: :class:`MissingTopicsError` naming them;
* a truncated file (a killed recorder: no footer, a partial last record or chunk, a CRC
  mismatch): everything up to the last whole chunk is analysed; ``Replay.read`` says where
  reading stopped (byte, simulated time) and why.
"""

from __future__ import annotations

import math
import struct
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from biped_control.loop import L_HEADY, L_HEADZ, L_LEN, L_MODE, L_PABS, L_PELVY, L_PIN, L_PIVTOE, L_PPOS, \
    L_Q, L_Q8, L_QD8, L_ROOT, L_SIDE, L_T, L_WAISTZ, FREE_CONTACT, SUPPORT_CONTACT
from biped_sim import kernel as K
from biped_sim.errors import BipedSimError
from biped_sim.nodes import topics as T
from biped_sim.tree import Root

MCAP_MAGIC = b'\x89MCAP0\r\n'
LOG_COLS = L_ROOT + 3            # the 16 log columns a replay rebuilds (LOG_NAMES[:16])
QLOG_EVERY = 50                  # periods between rows of the tree-coordinate log (stick figures)

#: topics the summary cannot do without
REQUIRED_TOPICS = ('/clock', '/joint_states', '/support/joint_states', '/energy', '/gait/footstep',
                   '/gait/events', '/gait/mode')
#: of those, the ones without which nothing can be computed (the others may be silent: no
#: event yet in a truncated bag)
NONEMPTY_TOPICS = ('/joint_states', '/support/joint_states', '/energy', '/gait/footstep', '/gait/mode')
#: topics used where present: head heights, the Poincare section, model checks
OPTIONAL_TOPICS = ('/head_pose/ground_truth', '/gait/exchange_state', '/robot_description', '/tf',
                   '/head_pose/status')
#: /gait/events kinds the plant node adds to the plant's own events (not in Plant.events)
NODE_EVENT_KINDS = ('run_end', 'command_timeout', 'bad_command')

ROOTS = (Root('left', 'toe'), Root('left', 'heel'), Root('right', 'toe'), Root('right', 'heel'))
_ROOT_CODE = {f'{r.side}_{r.pivot}': i for i, r in enumerate(ROOTS)}


class BagError(BipedSimError):
    """The input is not a readable bag of this stack's topics (message says why)."""


class MissingTopicsError(BagError):
    """The bag lacks topics the analysis needs (``topics``: their names)."""

    def __init__(self, path, topics, why: str = 'not recorded'):
        self.topics = list(topics)
        super().__init__(f'{path}: needed topic(s) {", ".join(self.topics)} {why} '
                         f'(the analysis needs {", ".join(REQUIRED_TOPICS)})')


# --------------------------------------------------------------------------- results


@dataclass
class ReadInfo:
    """How far the bag was read, and what was found."""
    files: List[str] = field(default_factory=list)
    file_bytes: int = 0
    bytes_read: int = 0               #: bytes of whole records taken, over all files
    chunks: int = 0
    truncated: bool = False           #: no footer, a partial record, a bad chunk
    stop_reason: Optional[str] = None
    stopped_at_byte: Optional[int] = None   #: in the file named by ``stopped_in``
    stopped_in: Optional[str] = None
    last_log_time_ns: Optional[int] = None  #: the last message read before the stop
    topics: List[str] = field(default_factory=list)   #: every topic with a channel in the bag
    counts: Dict[str, int] = field(default_factory=dict)
    types: Dict[str, str] = field(default_factory=dict)
    dropped_states: int = 0           #: full-rate states without their partner topic
    out_of_order: int = 0             #: states that came after a later stamp (ignored)
    wall_s: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class BagEvent:
    """One /gait/events status: t_ns (the ``t_ns`` value: exact event time), kind (name),
    side, detail (message), level, all values, and its log time."""
    t_ns: int
    kind: str
    side: str
    detail: str
    level: int
    values: Dict[str, str]
    log_time_ns: int


@dataclass
class ExchangeState:
    """The state at a support exchange, before re-rooting (/gait/exchange_state), in the
    tree coordinates of the old support tree ``root``."""
    t_ns: int
    root: Root
    q: np.ndarray
    qd: np.ndarray


@dataclass
class Replay:
    """What a bag holds, rebuilt (see the module doc)."""
    path: Path
    custom_data: Dict[str, str]
    log: np.ndarray                   #: (N, 16) rows of LOG_NAMES[:16], one per period
    qlog: np.ndarray                  #: (M, L_LEN) every QLOG_EVERY-th row with the tree q
    dt_ns: int
    t_end_ns: int                     #: the final time (last /clock, else the last state)
    t_last_state_ns: Optional[int]
    events: List[BagEvent]            #: the plant's events (hybrid events, exchange, fall ...)
    node_events: List[BagEvent]       #: run_end, command_timeout, bad_command
    footsteps: List[Tuple[int, float, float, float]]   #: (stamp ns, x, y, z)
    exchanges: List[ExchangeState]
    modes: List[Tuple[int, str]]      #: (log time ns, mode name) on change
    energy: Optional[Dict[str, float]]        #: the last /energy (ENERGY_FIELDS)
    energy_log_time_ns: Optional[int]
    read: ReadInfo
    notes: List[str] = field(default_factory=list)
    model_check: Dict[str, object] = field(default_factory=dict)
    #: the vision node's /head_pose/status reports: the ``vision_mode`` values (mode and
    #: camera settings), and the number of ``frame_lost`` reports
    vision_status: Dict[str, str] = field(default_factory=dict)
    lost_frames: int = 0

    @property
    def fall(self) -> Optional[BagEvent]:
        for e in self.events:
            if e.kind == 'fall':
                return e
        return None

    @property
    def simulator_failure(self) -> Optional[BagEvent]:
        for e in self.events:
            if e.kind == 'simulator_failure':
                return e
        return None

    @property
    def run_end(self) -> Optional[BagEvent]:
        ends = [e for e in self.node_events if e.kind == 'run_end']
        return ends[-1] if ends else None

    @property
    def exchange_times_ns(self) -> List[int]:
        return [f[0] for f in self.footsteps[1:]]

    @property
    def support_positions(self) -> List[float]:
        return [f[2] for f in self.footsteps]


# ------------------------------------------------------------------------ mode codes


def mode_code_of(name: str) -> int:
    """The log's gait-mode code (``biped_control.loop.mode_code``) of a /gait/mode name
    (the inverse of ``mode_name``): ``<flat|toe|heel>-<stick|slip>/<air | toe|heel|flat-stick|slip>``."""
    sup, _, free = name.partition('/')
    sc_name, _, ss_name = sup.partition('-')
    try:
        sc = SUPPORT_CONTACT.index(sc_name)
        ss = ('stick', 'slip').index(ss_name)
        if free == 'air':
            fc, fsl = 0, 0
        else:
            fc_name, _, fs_name = free.partition('-')
            fc = FREE_CONTACT.index(fc_name)
            fsl = ('stick', 'slip').index(fs_name)
            if fc == 0:
                raise ValueError
    except ValueError:
        raise BagError(f'/gait/mode: not a gait mode name: {name!r}') from None
    return sc + 3 * ss + 6 * fc + 24 * fsl


# --------------------------------------------------------------------- bag discovery


def _read_metadata_yaml(path: Path) -> Optional[dict]:
    import yaml
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
        return doc['rosbag2_bagfile_information']
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None


def resolve_bag(path) -> Tuple[List[Path], Optional[dict]]:
    """The MCAP files of a bag (directory or file) in order, and its rosbag2 metadata (or
    None).  FileNotFoundError if the path does not exist; :class:`BagError` if it is no bag."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f'{p}: no such file or directory')
    if p.is_dir():
        meta = _read_metadata_yaml(p / 'metadata.yaml') if (p / 'metadata.yaml').exists() else None
        if meta is not None and meta.get('storage_identifier') not in (None, 'mcap'):
            raise BagError(f'{p}: storage {meta.get("storage_identifier")!r} is not supported; '
                           'convert it to MCAP (ros2 bag convert, storage_id: mcap)')
        files: List[Path] = []
        if meta is not None:
            for rel in meta.get('relative_file_paths') or []:
                f = p / rel
                if f.is_file() and f.suffix == '.mcap':
                    files.append(f)
        if not files:
            files = sorted(p.glob('*.mcap'), key=lambda f: (len(f.name), f.name))
        if not files:
            if list(p.glob('*.db3')):
                raise BagError(f'{p}: a sqlite3 bag; only MCAP bags are read (ros2 bag convert '
                               'to storage_id mcap)')
            raise BagError(f'{p} is not a rosbag2 bag: no .mcap file in it')
        for f in files:
            _check_magic(f)
        return files, meta
    _check_magic(p)
    meta = None
    side = p.parent / 'metadata.yaml'
    if side.exists():
        m = _read_metadata_yaml(side)
        if m is not None and p.name in (m.get('relative_file_paths') or []):
            meta = m
    return [p], meta


def _check_magic(f: Path):
    with open(f, 'rb') as fh:
        head = fh.read(16)
    if head.startswith(b'SQLite format 3'):
        raise BagError(f'{f}: a sqlite3 bag file; only MCAP bags are read (ros2 bag convert to '
                       'storage_id mcap)')
    if not head.startswith(MCAP_MAGIC):
        raise BagError(f'{f} is not a bag: not an MCAP file (no MCAP magic)')


# --------------------------------------------------------------------- low-level CDR

_U8Q = struct.Struct('<BQ').unpack_from
_U16 = struct.Struct('<H').unpack_from
_U32 = struct.Struct('<I').unpack_from
_U64 = struct.Struct('<Q').unpack_from
_CHUNK_HDR = struct.Struct('<QQQI').unpack_from


def _mstr(b, p):
    n, = _U32(b, p)
    return bytes(b[p + 4:p + 4 + n]).decode('utf-8', 'replace'), p + 4 + n


def _gather(buf8: np.ndarray, starts: np.ndarray, off: int, nbytes: int) -> np.ndarray:
    """(n, nbytes) uint8 of ``buf8[starts + off : ... + nbytes]``."""
    return buf8[(starts + off)[:, None] + np.arange(nbytes)[None, :]]


def _stamps(buf8, D) -> np.ndarray:
    """Header stamps [ns] of CDR messages starting at D (the stamp is the first field)."""
    raw = _gather(buf8, D, 4, 8)
    sec = raw[:, :4].copy().view('<i4')[:, 0].astype(np.int64)
    nsec = raw[:, 4:].copy().view('<u4')[:, 0].astype(np.int64)
    return sec * 1_000_000_000 + nsec


def _al(p, a):
    """Align absolute data offset p (CDR body starts at 4) to a."""
    return p + ((-(p - 4)) % a)


def _js_layout(data) -> Tuple[List[str], List[Tuple[int, int, int]], int]:
    """Names, [(count offset, data offset, count)] of position/velocity/effort and the end of
    the names block, of one CDR JointState."""
    flen, = _U32(data, 12)
    p = 16 + flen
    p = _al(p, 4)
    n, = _U32(data, p)
    p += 4
    names = []
    for _ in range(n):
        p = _al(p, 4)
        ln, = _U32(data, p)
        names.append(bytes(data[p + 4:p + 4 + ln - 1]).decode('utf-8'))
        p += 4 + ln
    names_end = p
    arrays = []
    for _ in range(3):
        p = _al(p, 4)
        c, = _U32(data, p)
        cp = p
        p += 4
        if c:
            p = _al(p, 8)
        arrays.append((cp, p, c))
        p += 8 * c
    if p > len(data):
        raise ValueError('JointState shorter than its layout')
    return names, arrays, names_end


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
    their exact layout (names block and counts), one template parse per group."""
    n = len(D)
    pos = np.full((n, len(want)), np.nan)
    vel = np.full((n, len(want)), np.nan)
    eff = np.full((n, len(want)), np.nan)
    frame_ids: List[str] = [''] * n if frames else []
    if n == 0:
        return np.zeros(0, np.int64), pos, vel, eff, frame_ids
    st = _stamps(buf8, D)
    flen = _gather(buf8, D, 12, 4).copy().view('<u4')[:, 0].astype(np.int64)
    todo = np.arange(n)
    while len(todo):
        i0 = todo[0]
        d0 = int(D[i0])
        msg0 = buf8[d0:d0 + int(DL[i0])].tobytes()
        names, arrays, names_end = _js_layout(msg0)
        fl0 = int(flen[i0])
        same = todo[(flen[todo] == fl0) & (DL[todo] == DL[i0])]
        # the same layout: the same names block and the same array counts
        regions = [(16 + fl0, names_end - (16 + fl0))] + [(cp, 4) for cp, _o, _c in arrays]
        sig_ok = np.ones(len(same), bool)
        for off, nb_ in regions:
            if nb_ <= 0:
                continue
            blk = _gather(buf8, D[same], off, nb_)
            sig_ok &= np.all(blk == np.frombuffer(msg0, np.uint8, nb_, off)[None, :], axis=1)
        grp = same[sig_ok]
        idx = {nm: i for i, nm in enumerate(names)}
        cols = [idx.get(w, -1) for w in want]
        for out, (_cp, off, c) in zip((pos, vel, eff), arrays):
            if c != len(names) or c == 0:
                continue
            blk = _f64_block(buf8, D[grp], off, c)
            for j, cj in enumerate(cols):
                if cj >= 0:
                    out[grp, j] = blk[:, cj]
        if frames:
            if fl0 > 1:
                raw = _gather(buf8, D[grp], 16, fl0 - 1)
                uniq, inv = np.unique(raw, axis=0, return_inverse=True)
                texts = [bytes(u).decode('utf-8', 'replace') for u in uniq]
                for k, g in zip(np.ravel(inv), grp):
                    frame_ids[g] = texts[k]
        done = np.zeros(n, bool)
        done[grp] = True
        todo = todo[~done[todo]]
    return st, pos, vel, eff, frame_ids


def decode_pose_stamped(buf8: np.ndarray, D: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Bulk decode of CDR PoseStamped: stamps (n,), position (n, 3)."""
    n = len(D)
    xyz = np.zeros((n, 3))
    if n == 0:
        return np.zeros(0, np.int64), xyz
    st = _stamps(buf8, D)
    flen = _gather(buf8, D, 12, 4).copy().view('<u4')[:, 0].astype(np.int64)
    for fl in np.unique(flen):
        g = np.nonzero(flen == fl)[0]
        off = _al(16 + int(fl), 8)
        xyz[g] = _f64_block(buf8, D[g], off, 3)
    return st, xyz


# ------------------------------------------------------------- pelvis kinematics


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
    Rb, pb = WR[int(body)], Wp[int(body)]
    o0, o1, o2 = float(off[0]), float(off[1]), float(off[2])
    out = np.empty((m, 3))
    for r in range(3):
        out[:, r] = (pb[:, r] + Rb[:, r, 0] * o0 + Rb[:, r, 1] * o1 + Rb[:, r, 2] * o2) + W[:, r]
    return out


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

    def pelvis_zy(self, r: int, Q: np.ndarray, W: np.ndarray) -> np.ndarray:
        """(z, y) of the pelvis COM for every row (waist height, pelvis y of the log)."""
        P = chain_point_rows(self.kts[r], Q, W, self.pelvis[r], self.pelvis_com[r])
        return P[:, [2, 1]]


# ---------------------------------------------------------------------- the reader


class _Growing:
    """Rows appended in blocks; ``array()`` concatenates (the only copy)."""

    def __init__(self, ncols):
        self.ncols = ncols
        self.blocks: List[np.ndarray] = []

    def add(self, rows):
        if len(rows):
            self.blocks.append(rows)

    def array(self):
        if not self.blocks:
            return np.zeros((0, self.ncols))
        return np.concatenate(self.blocks, axis=0)

    def __len__(self):
        return sum(len(b) for b in self.blocks)


class _Stream:
    """Not yet paired full-rate rows of one topic, by stamp."""

    def __init__(self):
        self.st = np.zeros(0, np.int64)
        self.cols: Dict[str, np.ndarray] = {}
        self.max_seen: Optional[int] = None
        self.present = False

    def add(self, st, **cols):
        if not len(st):
            return
        self.present = True
        m = int(st.max())
        self.max_seen = m if self.max_seen is None else max(self.max_seen, m)
        if self.cols:
            st = np.concatenate((self.st, st))
            cols = {k: np.concatenate((self.cols[k], v)) for k, v in cols.items()}
        if len(st) > 1 and np.any(st[1:] < st[:-1]):
            o = np.argsort(st, kind='stable')
            st = st[o]
            cols = {k: v[o] for k, v in cols.items()}
        self.st, self.cols = st, cols

    def take_upto(self, h):
        """Remove and return the rows with stamp <= h."""
        k = int(np.searchsorted(self.st, h, side='right')) if h is not None else len(self.st)
        out = (self.st[:k], {c: v[:k] for c, v in self.cols.items()})
        self.st = self.st[k:]
        self.cols = {c: v[k:] for c, v in self.cols.items()}
        return out


def kinematics_model(path, model=None):
    """The model for the kinematics of the bag at ``path``: ``model`` when the caller gives
    one, else the model file the bag carries, else the installed one
    (:func:`biped_sim.analysis.bag_model.model_for_bag`, whose note says which)."""
    if model is not None:
        return model
    from .bag_model import model_for_bag
    return model_for_bag(path).model


class BagReader:
    """One pass over a bag (see the module doc); :meth:`run` returns the :class:`Replay`."""

    def __init__(self, path, model=None, *, progress: Optional[Callable[[int, int, Optional[int]], None]] = None):
        from biped_sim.ros.messages import typestore

        self.path = Path(path)
        self.files, self.meta = resolve_bag(self.path)
        self.model = model = kinematics_model(self.path, model)
        self.maps = TreeMaps(model)
        self.progress = progress
        self.ts = typestore()
        self.read = ReadInfo(files=[str(f) for f in self.files],
                             file_bytes=sum(f.stat().st_size for f in self.files))
        self.channels: Dict[int, Tuple[str, str, str]] = {}   # id -> (topic, type, encoding)
        self.schemas: Dict[int, str] = {}
        self.custom_data: Dict[str, str] = dict((self.meta or {}).get('custom_data') or {})
        self._mcap_meta_custom: Dict[str, str] = {}
        self.vision_status: Dict[str, str] = {}
        self.lost_frames = 0
        self.js, self.sup, self.head = _Stream(), _Stream(), _Stream()
        self.log = _Growing(LOG_COLS)
        self.qlog = _Growing(L_LEN)
        self._rows = 0
        self._prev = None            # the last emitted state (its row waits for the next effort)
        self._last_emitted: Optional[int] = None
        self.first_state_ns: Optional[int] = None
        self.clock_last: Optional[int] = None
        self.events: List[BagEvent] = []
        self.node_events: List[BagEvent] = []
        self.footsteps: List[Tuple[int, float, float, float]] = []
        self.exchanges: List[ExchangeState] = []
        self.modes: List[Tuple[int, str]] = []
        self.energy_raw: Optional[Tuple[int, bytes, str]] = None
        self.urdf: Optional[str] = None
        self.tf_pelvis: List[Tuple[int, Tuple[float, float, float]]] = []
        self.notes: List[str] = []
        self.dt_ns: Optional[int] = None
        self._waist = T.JOINT_NAMES.index('waist')
        self._bytes_base = 0

    # ------------------------------------------------------------------ records
    def _channel(self, b, p):
        cid, = _U16(b, p)
        sid, = _U16(b, p + 2)
        topic, p2 = _mstr(b, p + 4)
        enc, p2 = _mstr(b, p2)
        self.channels[cid] = (topic, self.schemas.get(sid, ''), enc)

    def _schema(self, b, p):
        sid, = _U16(b, p)
        name, _ = _mstr(b, p + 2)
        self.schemas[sid] = name

    def _metadata(self, b, p):
        name, p2 = _mstr(b, p)
        if name != 'rosbag2':
            return
        mlen, = _U32(b, p2)
        q, end = p2 + 4, p2 + 4 + mlen
        kv = {}
        while q < end:
            k, q = _mstr(b, q)
            v, q = _mstr(b, q)
            kv[k] = v
        text = kv.get('serialized_metadata')
        if text:
            import yaml
            try:
                doc = yaml.safe_load(text) or {}
                doc = doc.get('rosbag2_bagfile_information', doc)
                self._mcap_meta_custom = dict(doc.get('custom_data') or {})
            except (yaml.YAMLError, AttributeError, TypeError):
                pass

    def _walk_records(self, buf) -> Dict[int, List[int]]:
        """Message record offsets per channel in a chunk's records (schemas and channels
        inside the chunk are registered on the way)."""
        by: Dict[int, List[int]] = {}
        q, L = 0, len(buf)
        while q + 9 <= L:
            op, ln = _U8Q(buf, q)
            end = q + 9 + ln
            if end > L:
                raise ValueError(f'a record overruns its chunk at offset {q}')
            if op == 5:
                cid = buf[q + 9] | (buf[q + 10] << 8)
                lst = by.get(cid)
                if lst is None:
                    lst = by[cid] = []
                lst.append(q)
            elif op == 3:
                self._schema(buf, q + 9)
            elif op == 4:
                self._channel(buf, q + 9)
            q = end
        return by

    # ------------------------------------------------------------------ batches
    def _batch(self, buf, by):
        buf8 = np.frombuffer(buf, np.uint8)
        rare = []
        for cid, offs in by.items():
            ch = self.channels.get(cid)
            if ch is None:
                raise BagError(f'{self.path}: a message on channel {cid}, which no channel record defines')
            topic, typ, enc = ch
            O = np.asarray(offs, dtype=np.int64)
            self.read.counts[topic] = self.read.counts.get(topic, 0) + len(O)
            self.read.types[topic] = typ
            if topic not in REQUIRED_TOPICS and topic not in OPTIONAL_TOPICS:
                continue
            if enc != 'cdr':
                raise BagError(f'{self.path}: topic {topic} is encoded as {enc!r}; expected cdr')
            ln = _gather(buf8, O, 1, 8).view('<u8')[:, 0].astype(np.int64)
            lt = _gather(buf8, O, 15, 8).view('<u8')[:, 0].astype(np.int64)
            D = O + 31
            DL = ln - 22
            if len(lt) > 1 and np.any(lt[1:] < lt[:-1]):
                o = np.argsort(lt, kind='stable')
                O, D, DL, lt = O[o], D[o], DL[o], lt[o]
            last = int(lt[-1])
            if self.read.last_log_time_ns is None or last > self.read.last_log_time_ns:
                self.read.last_log_time_ns = last
            if topic == '/joint_states':
                st, pos, vel, eff, _ = decode_joint_states(buf8, D, DL, T.JOINT_NAMES)
                self.js.add(st, pos=pos, vel=vel, eff=eff)
            elif topic == '/support/joint_states':
                st, pos, vel, _eff, fr = decode_joint_states(buf8, D, DL, T.SUPPORT_JOINT_NAMES, frames=True)
                try:
                    code = np.array([_ROOT_CODE[f] for f in fr], dtype=np.int64)
                except KeyError as exc:
                    raise BagError(f'{self.path}: /support/joint_states frame_id {exc.args[0]!r} is '
                                   'not a support pivot frame (left_toe ...)') from None
                self.sup.add(st, pos=pos, vel=vel, root=code)
            elif topic == '/head_pose/ground_truth':
                st, xyz = decode_pose_stamped(buf8, D)
                self.head.add(st, xyz=xyz)
            elif topic == '/clock':
                st = _stamps(buf8, D)
                m = int(st.max())
                self.clock_last = m if self.clock_last is None else max(self.clock_last, m)
            elif topic == '/energy':
                i = int(np.argmax(lt))
                if self.energy_raw is None or lt[i] >= self.energy_raw[0]:
                    self.energy_raw = (int(lt[i]), buf8[D[i]:D[i] + DL[i]].tobytes(), typ)
            elif topic == '/tf':
                if len(self.tf_pelvis) < 40:
                    for i in range(min(len(D), 80)):
                        rare.append((int(lt[i]), topic, typ, buf8[D[i]:D[i] + DL[i]].tobytes()))
            else:
                for i in range(len(D)):
                    rare.append((int(lt[i]), topic, typ, buf8[D[i]:D[i] + DL[i]].tobytes()))
        rare.sort(key=lambda r: r[0])
        for lt_, topic, typ, raw in rare:
            self._rare(lt_, topic, typ, raw)
        self._emit()

    def _deser(self, raw, typ, topic):
        try:
            return self.ts.deserialize_cdr(raw, typ)
        except Exception as exc:  # noqa: BLE001 -- any decoding failure is a bad message
            raise BagError(f'{self.path}: a {topic} message ({typ}) cannot be decoded: {exc}') from None

    def _rare(self, lt, topic, typ, raw):
        m = self._deser(raw, typ, topic)
        if topic == '/gait/events':
            vals = {kv.key: kv.value for kv in m.values}
            try:
                t_ns = int(vals.get('t_ns', lt))
            except ValueError:
                t_ns = lt
            lvl = m.level
            lvl = int(lvl[0]) if isinstance(lvl, (bytes, bytearray, np.ndarray)) else int(lvl)
            ev = BagEvent(t_ns, m.name, vals.get('side', ''), m.message, lvl, vals, lt)
            (self.node_events if m.name in NODE_EVENT_KINDS else self.events).append(ev)
        elif topic == '/gait/footstep':
            st = m.header.stamp
            self.footsteps.append((int(st.sec) * 1_000_000_000 + int(st.nanosec),
                                   float(m.point.x), float(m.point.y), float(m.point.z)))
        elif topic == '/gait/exchange_state':
            self._exchange(m)
        elif topic == '/gait/mode':
            if not self.modes or self.modes[-1][1] != m.data:
                self.modes.append((lt, m.data))
        elif topic == '/robot_description':
            self.urdf = m.data
        elif topic == '/head_pose/status':
            if m.name == 'vision_mode':
                self.vision_status = {kv.key: kv.value for kv in m.values}
                self.vision_status['mode'] = m.message
            elif m.name == 'frame_lost':
                self.lost_frames += 1
        elif topic == '/tf':
            for tr in m.transforms:
                if tr.header.frame_id == 'world' and tr.child_frame_id == 'pelvis':
                    st = tr.header.stamp
                    v = tr.transform.translation
                    self.tf_pelvis.append((int(st.sec) * 1_000_000_000 + int(st.nanosec),
                                           (float(v.x), float(v.y), float(v.z))))

    def _exchange(self, m):
        st = m.header.stamp
        try:
            r = _ROOT_CODE[m.header.frame_id]
        except KeyError:
            self.notes.append(f'/gait/exchange_state with frame_id {m.header.frame_id!r} ignored')
            return
        names = list(m.name)
        try:
            ai = [names.index(nm) for nm in T.JOINT_NAMES]
            si = [names.index(nm) for nm in T.SUPPORT_JOINT_NAMES]
        except ValueError:
            self.notes.append('/gait/exchange_state without the joint names ignored')
            return
        pos, vel = np.asarray(m.position, float), np.asarray(m.velocity, float)
        q = self.maps.tree_q(r, pos[ai][None, :], pos[si][None, 3:5])[0]
        qd = self.maps.tree_q(r, vel[ai][None, :], vel[si][None, 3:5])[0]
        self.exchanges.append(ExchangeState(int(st.sec) * 1_000_000_000 + int(st.nanosec), ROOTS[r], q, qd))

    # ------------------------------------------------------------------ pairing
    def _emit(self, final: bool = False):
        js, sup, head = self.js, self.sup, self.head
        if final:
            h = None
        else:
            if js.max_seen is None or sup.max_seen is None:
                return
            h = min(js.max_seen, sup.max_seen)
            if head.present and head.max_seen >= h - 1_000_000_000:
                h = min(h, head.max_seen)      # (a head pose stream that stopped does not hold the rest)
        st1, c1 = js.take_upto(h)
        st2, c2 = sup.take_upto(h)
        sth, ch = head.take_upto(h)
        both, i1, i2 = np.intersect1d(st1, st2, assume_unique=False, return_indices=True)
        self.read.dropped_states += (len(st1) - len(both)) + (len(st2) - len(both))
        if not len(both):
            return
        if self._last_emitted is not None:
            ok = both > self._last_emitted
            self.read.out_of_order += int(np.sum(~ok))
            both, i1, i2 = both[ok], i1[ok], i2[ok]
            if not len(both):
                return
        hxyz = np.full((len(both), 3), np.nan)
        if len(sth):
            j = np.searchsorted(sth, both)
            jj = np.minimum(j, len(sth) - 1)
            hit = sth[jj] == both
            hxyz[hit] = ch['xyz'][jj[hit]]
        new = dict(st=both, pos=c1['pos'][i1], vel=c1['vel'][i1], eff=c1['eff'][i1],
                   spos=c2['pos'][i2], svel=c2['vel'][i2], root=c2['root'][i2], head=hxyz)
        if self._prev is not None:
            S = {k: np.concatenate((self._prev[k], v)) for k, v in new.items()}
        else:
            S = new
            self.first_state_ns = int(both[0])
        self._last_emitted = int(both[-1])
        n = len(S['st'])
        self._prev = {k: v[n - 1:] for k, v in S.items()}
        if n >= 2:
            self._rows_of(S, n - 1)

    def _rows_of(self, S, m):
        """Log rows of the first m states of S (state k's effort is in state k+1)."""
        mp = self.maps
        st = S['st'][:m]
        if self.dt_ns is None:
            d = np.diff(S['st'])
            if len(d):
                self.dt_ns = int(np.min(d[d > 0])) if np.any(d > 0) else None
        pos, vel = S['pos'][:m], S['vel'][:m]
        eff = S['eff'][1:m + 1]
        spos, svel, root = S['spos'][:m], S['svel'][:m], S['root'][:m]
        rows = np.zeros((m, LOG_COLS))
        rows[:, L_T] = st
        rows[:, L_Q8] = pos[:, self._waist]
        rows[:, L_QD8] = vel[:, self._waist]
        rows[:, L_HEADZ] = S['head'][:m, 2]
        rows[:, L_HEADY] = S['head'][:m, 1]
        rows[:, L_SIDE] = (root >= 2).astype(float)
        rows[:, L_PIVTOE] = (root % 2 == 0).astype(float)
        rows[:, L_ROOT:L_ROOT + 3] = spos[:, 0:3]
        qrows = []
        ev = self._rows + np.arange(m)
        for r in range(4):
            g = np.nonzero(root == r)[0]
            if not len(g):
                continue
            # power in the plant's order: tree coordinates 2..17 (the passive y1, q1 carry
            # no torque); tau_tree * qd_tree = tau_anat * qd_anat exactly (signs cancel)
            o = mp.order[r]
            pw = eff[g][:, o] * vel[g][:, o]
            pin = np.zeros(len(g))
            pabs = np.zeros(len(g))
            ppos = np.zeros(len(g))
            for j in range(pw.shape[1]):
                c = pw[:, j]
                pin = pin + c
                pabs = pabs + np.abs(c)
                ppos = ppos + np.where(c > 0.0, c, 0.0)
            rows[g, L_PIN] = pin
            rows[g, L_PABS] = pabs
            rows[g, L_PPOS] = ppos
            Q = mp.tree_q(r, pos[g], spos[g][:, 3:5])
            zy = mp.pelvis_zy(r, Q, spos[g][:, 0:3])
            rows[g, L_WAISTZ] = zy[:, 0]
            rows[g, L_PELVY] = zy[:, 1]
            keep = g[(ev[g] % QLOG_EVERY) == 0]
            if len(keep):
                qrows.append((keep, Q[(ev[g] % QLOG_EVERY) == 0]))
        self.log.add(rows)
        if qrows:
            keep = np.concatenate([k for k, _ in qrows])
            Qk = np.concatenate([q for _, q in qrows])
            o = np.argsort(keep)
            full = np.zeros((len(keep), L_LEN))
            full[:, :LOG_COLS] = rows[keep[o]]
            full[:, L_Q:L_Q + 18] = Qk[o]
            self.qlog.add(full)
        self._rows += m

    # ------------------------------------------------------------------ files
    def _scan_file(self, f: Path, file_index: int):
        """Walk the records of one MCAP file; True if its data section ended properly."""
        import zstandard

        dz = zstandard.ZstdDecompressor()
        size = f.stat().st_size
        done = False
        loose = bytearray()          # top-level (unchunked) message records
        pending = None               # (pos, body) of a chunk waiting for its message indexes
        indexes: List[bytes] = []
        t_prog = time.perf_counter()

        def flush(with_indexes=True) -> bool:
            nonlocal pending, indexes, loose
            ok = True
            if pending is not None:
                ok = self._chunk(f, pending[0], pending[1], dz, indexes if with_indexes else [])
            pending, indexes = None, []
            if loose:
                self._loose(loose)
                loose = bytearray()
            return ok

        with open(f, 'rb') as fh:
            fh.seek(8)
            pos = 8
            while True:
                head = fh.read(9)
                if len(head) < 9:
                    flush(False)
                    if head:
                        self._stop(f, pos, f'the file ends inside a record header at byte {pos} of {size}')
                    else:
                        self._stop(f, pos, f'the file ends at byte {pos} without a footer '
                                           '(the recorder did not finish it)')
                    break
                op, ln = _U8Q(head, 0)
                if pos + 9 + ln > size:
                    flush(False)
                    kind = {6: 'chunk', 5: 'message'}.get(op, f'record (opcode 0x{op:02x})')
                    self._stop(f, pos, f'the file ends inside a {kind} at byte {pos} of {size} '
                                       f'(it needs {9 + ln} bytes, {size - pos} are there)')
                    break
                if op == 0x07 and pending is not None:      # the message index of the last chunk
                    indexes.append(fh.read(ln))
                    pos += 9 + ln
                    continue
                if op == 0x05:
                    if pending is not None and not flush():
                        break
                    loose += head
                    loose += fh.read(ln)
                    if len(loose) > (1 << 20):
                        self._loose(loose)
                        loose = bytearray()
                elif op in (0x06, 0x03, 0x04, 0x0C, 0x02, 0x0F):
                    if not flush():
                        break
                    body = fh.read(ln)
                    if op == 0x06:
                        pending = (pos, body)
                    elif op == 0x03:
                        self._schema(body, 0)
                    elif op == 0x04:
                        self._channel(body, 0)
                    elif op == 0x0C:
                        self._metadata(body, 0)
                    else:                        # data end / footer: the data section is over
                        done = True
                        pos += 9 + ln
                        break
                else:
                    if not flush():
                        break
                    fh.seek(ln, 1)
                pos += 9 + ln
                self.read.bytes_read = self._bytes_base + pos
                if self.progress is not None and time.perf_counter() - t_prog > 0.5:
                    t_prog = time.perf_counter()
                    self.progress(self.read.bytes_read, self.read.file_bytes, self._last_emitted)
        self.read.bytes_read = self._bytes_base + pos
        if done:
            self.read.bytes_read = self._bytes_base + size
        self._bytes_base += size
        return done

    def _stop(self, f, pos, why):
        if self.read.stop_reason is None:
            self.read.truncated = True
            self.read.stop_reason = why
            self.read.stopped_at_byte = pos
            self.read.stopped_in = str(f)

    def _loose(self, buf):
        try:
            by = self._walk_records(buf)
        except (ValueError, struct.error):
            return
        self._batch(bytes(buf), by)

    def _by_index(self, buf, indexes) -> Optional[Dict[int, np.ndarray]]:
        """Message record offsets per channel from a chunk's Message Index records (None if
        they do not describe the chunk: unknown channels, offsets not on message records)."""
        b8 = np.frombuffer(buf, np.uint8)
        by: Dict[int, np.ndarray] = {}
        for ib in indexes:
            if len(ib) < 6:
                return None
            cid, = _U16(ib, 0)
            blen, = _U32(ib, 2)
            if blen % 16 or 6 + blen > len(ib) or cid not in self.channels or cid in by:
                return None
            offs = np.frombuffer(ib, '<u8', count=blen // 8, offset=6).reshape(-1, 2)[:, 1].astype(np.int64)
            if len(offs) and (int(offs.max()) + 31 > len(buf) or int(offs.min()) < 0 or np.any(b8[offs] != 5)):
                return None
            if len(offs):
                by[cid] = offs
        return by

    def _chunk(self, f, pos, body, dz, indexes=()) -> bool:
        try:
            t0, t1, usize, crc = _CHUNK_HDR(body, 0)
            comp, p = _mstr(body, 28)
            clen, = _U64(body, p)
            data = body[p + 8:p + 8 + clen]
            if comp in ('', 'none'):
                buf = bytes(data)
            elif comp == 'zstd':
                buf = dz.decompress(data, max_output_size=usize)
            elif comp == 'lz4':
                import lz4.frame
                buf = lz4.frame.decompress(data)
            else:
                raise ValueError(f'unknown chunk compression {comp!r}')
            if len(buf) != usize:
                raise ValueError(f'chunk decompresses to {len(buf)} bytes, its header says {usize}')
            if crc and (zlib.crc32(buf) & 0xFFFFFFFF) != crc:
                raise ValueError('chunk CRC mismatch')
            by = self._by_index(buf, indexes) if indexes else None
            if by is None:
                by = self._walk_records(buf)
        except Exception as exc:  # noqa: BLE001 -- a damaged chunk ends the read, as a truncation
            self._stop(f, pos, f'chunk {self.read.chunks + 1} at byte {pos} is damaged ({exc})')
            return False
        self.read.chunks += 1
        self._batch(buf, by)
        return True

    # ------------------------------------------------------------------ run
    def _early_topic_check(self):
        if self.meta is None:
            return
        have = {t['topic_metadata']['name']: t.get('message_count', 0)
                for t in self.meta.get('topics_with_message_count') or []}
        missing = [t for t in REQUIRED_TOPICS if t not in have]
        if missing:
            raise MissingTopicsError(self.path, missing)
        empty = [t for t in NONEMPTY_TOPICS if have.get(t, 0) == 0]
        if empty:
            raise MissingTopicsError(self.path, empty, 'recorded without any message')

    def run(self) -> Replay:
        t0 = time.perf_counter()
        self._early_topic_check()
        for i, f in enumerate(self.files):
            if not self._scan_file(f, i):
                # a file without a footer: the bag ends here (later split files are not read)
                if i < len(self.files) - 1:
                    self.notes.append(f'{len(self.files) - i - 1} later file(s) of the bag not read')
                break
        self._emit(final=True)
        if self.progress is not None:
            self.progress(self.read.bytes_read, self.read.file_bytes, self._last_emitted)
        topics = {ch[0] for ch in self.channels.values()}
        self.read.topics = sorted(topics)
        missing = [t for t in REQUIRED_TOPICS if t not in topics]
        if missing:
            raise MissingTopicsError(self.path, missing, 'not in the bag' if not self.read.truncated
                                     else 'not in what could be read of the truncated bag')
        empty = [t for t in NONEMPTY_TOPICS if not self.read.counts.get(t)]
        if empty:
            raise MissingTopicsError(self.path, empty, 'without any message')
        if self._prev is None:
            raise BagError(f'{self.path}: no complete state (/joint_states with its '
                           '/support/joint_states of the same stamp)')
        self.read.wall_s = time.perf_counter() - t0
        return self._result()

    def _result(self) -> Replay:
        log = self.log.array()
        qlog = self.qlog.array()
        modes = sorted(self.modes, key=lambda m: m[0])
        if len(log):
            codes = np.zeros(len(log))
            if modes:
                lt = np.array([m[0] for m in modes], dtype=np.int64)
                cm = np.array([mode_code_of(m[1]) for m in modes], dtype=float)
                k = np.searchsorted(lt, log[:, L_T].astype(np.int64), side='right') - 1
                k = np.maximum(k, 0)
                codes = cm[k]
            log[:, L_MODE] = codes
            if len(qlog):
                k = np.searchsorted(log[:, L_T], qlog[:, L_T])
                qlog[:, L_MODE] = log[np.minimum(k, len(log) - 1), L_MODE]
        energy, e_lt = None, None
        if self.energy_raw is not None:
            e_lt, raw, typ = self.energy_raw
            m = self._deser(raw, typ, '/energy')
            data = np.asarray(m.data, float)
            labels = [d.label for d in m.layout.dim]
            if len(labels) == len(data) and set(T.ENERGY_FIELDS) <= set(labels):
                energy = {lab: float(v) for lab, v in zip(labels, data)}
            elif len(data) >= len(T.ENERGY_FIELDS):
                energy = {lab: float(v) for lab, v in zip(T.ENERGY_FIELDS, data)}
            else:
                raise BagError(f'{self.path}: /energy has {len(data)} values; expected '
                               f'{len(T.ENERGY_FIELDS)} ({", ".join(T.ENERGY_FIELDS)})')
        t_last = self._last_emitted
        t_end = self.clock_last if self.clock_last is not None else t_last
        if self.read.truncated and t_last is not None:
            t_end = t_last
        custom = dict(self._mcap_meta_custom)
        custom.update(self.custom_data)
        events = sorted(self.events, key=lambda e: (e.log_time_ns, 0))
        node_events = sorted(self.node_events, key=lambda e: e.log_time_ns)
        rep = Replay(path=self.path, custom_data=custom, log=log, qlog=qlog,
                     dt_ns=int(self.dt_ns or self.model.config.sampling_time_ns),
                     t_end_ns=int(t_end), t_last_state_ns=t_last, events=events, node_events=node_events,
                     footsteps=sorted(self.footsteps, key=lambda f: f[0]), exchanges=sorted(self.exchanges, key=lambda x: x.t_ns),
                     modes=modes, energy=energy, energy_log_time_ns=e_lt, read=self.read,
                     notes=list(self.notes), vision_status=dict(self.vision_status),
                     lost_frames=self.lost_frames)
        self._model_check(rep)
        if rep.run_end is None and not self.read.truncated:
            rep.notes.append('no run_end status on /gait/events: the end of the run is not in the bag '
                             '(the recording stopped before the plant)')
        if self.read.dropped_states:
            rep.notes.append(f'{self.read.dropped_states} full-rate message(s) without the partner '
                             'topic of the same stamp were left out')
        if self.read.out_of_order:
            rep.notes.append(f'{self.read.out_of_order} state(s) older than one already taken were '
                             'left out')
        if self.clock_last is not None and t_last is not None and self.clock_last != t_last \
                and not self.read.truncated:
            rep.notes.append(f'the last /clock ({self.clock_last} ns) and the last state ({t_last} ns) '
                             'differ')
        return rep

    def _model_check(self, rep: Replay):
        """Does the model (config) fit the recorded robot?  The URDF and the plant's pelvis
        transforms (/tf world -> pelvis: the pelvis COM) against this model's kinematics."""
        mc: Dict[str, object] = {'sampling_time_ns': int(self.model.config.sampling_time_ns)}
        if rep.dt_ns != self.model.config.sampling_time_ns:
            rep.notes.append(f'the bag samples every {rep.dt_ns} ns, the model every '
                             f'{self.model.config.sampling_time_ns} ns')
        if self.urdf is not None:
            from biped_sim.urdf import urdf_string
            mc['urdf_matches'] = self.urdf == urdf_string(self.model)
            if not mc['urdf_matches']:
                rep.notes.append('/robot_description differs from the URDF of the model used for the '
                                 'kinematics (pass the run\'s model with --config)')
        if self.tf_pelvis and len(rep.log):
            t = rep.log[:, L_T]
            errs = []
            for st, (x, y, z) in self.tf_pelvis:
                k = int(np.searchsorted(t, st))
                if k < len(t) and t[k] == st:
                    errs.append(max(abs(rep.log[k, L_PELVY] - y), abs(rep.log[k, L_WAISTZ] - z)))
            if errs:
                mc['pelvis_tf_max_error_m'] = float(max(errs))
                mc['pelvis_tf_samples'] = len(errs)
                if max(errs) > 1e-6:
                    rep.notes.append(f'the pelvis from this model\'s kinematics differs from the '
                                     f'recorded /tf by up to {max(errs):.3g} m: the bag was recorded '
                                     'with another model (pass it with --config)')
        rep.model_check = mc


def progress_printer(stream=sys.stderr, *, min_bytes: int = 8 << 20):
    """A replay progress callback: percentage of the bag read and simulated time reached
    (only for bags of at least ``min_bytes``)."""
    tty = stream.isatty()
    state = {'last': -1.0}

    def cb(done: int, total: int, t_ns: Optional[int]):
        if total < min_bytes:
            return
        pct = 100.0 * done / total if total else 100.0
        if not tty and pct - state['last'] < 20 and pct < 100:
            return
        state['last'] = pct
        t = '' if t_ns is None else f', t = {t_ns * 1e-9:7.2f} s'
        msg = f'  reading bag: {pct:5.1f} % ({done / 1e6:.1f} / {total / 1e6:.1f} MB){t}'
        stream.write(('\r' + msg + ('\n' if pct >= 100 else '')) if tty else msg + '\n')
        stream.flush()
    return cb


def replay(path, model=None, *, progress=None) -> Replay:
    """Read a bag (directory or .mcap) in one streaming pass; see the module doc."""
    return BagReader(path, model, progress=progress).run()


# ------------------------------------------------------------- synthetic bags (tests)


def synthesize_bag(path, *, duration_s: float = 1.0, step_time_s: float = 0.1, multipliers=None,
                   e0=None, writer: str = 'stack', model=None, chunk_size: int = 1 << 20,
                   compression: str = 'zstd', custom_data: Optional[dict] = None) -> dict:
    """Write a kinematic bag with every topic of the table at the stack's rates, whose
    Poincare section follows a *known* linear return map (for tests and benchmarks; no
    dynamics: the joint trajectories are smooth functions of the step phase).

    Every ``step_time_s`` the support side changes.  The section state at exchange i (tree
    coordinates of the old support tree, as /gait/exchange_state records them) is
    ``x* + V e_i`` with ``e_{i+1} = M e_i``, M real with eigenvalues ``multipliers``
    (default 0.6 and 0.4 +- 0.3 i) and V a fixed 6 x 3 map into (q8, q8_dot, q4, q5, q4_dot,
    q5_dot).  ``writer``: 'stack' (BagRecorder) or 'rosbags' (``rosbags.rosbag2.Writer``
    with its own MCAP storage, as a third-party recorder).  Returns what was written
    (multipliers, steps, periods, messages).
    """
    from biped_sim.nodes.wire import SERIALIZERS, Wire

    if model is None:
        from biped_sim.model import load
        model = load()
    maps = TreeMaps(model)
    dt_ns = int(model.config.sampling_time_ns)
    n_per = int(round(duration_s * 1e9 / dt_ns))
    step_p = int(round(step_time_s * 1e9 / dt_ns))
    lam = np.asarray(multipliers if multipliers is not None else [0.6, 0.4 + 0.3j, 0.4 - 0.3j])
    # a real matrix with these eigenvalues: real blocks for real ones, rotation-scaling for pairs
    blocks, used = [], set()
    for i, l in enumerate(lam):
        if i in used:
            continue
        if abs(l.imag) < 1e-15:
            blocks.append(np.array([[l.real]]))
            used.add(i)
        else:
            j = next(k for k in range(len(lam)) if k not in used and k != i and abs(lam[k] - np.conj(l)) < 1e-12)
            used |= {i, j}
            blocks.append(np.array([[l.real, -abs(l.imag)], [abs(l.imag), l.real]]))
    d = sum(b.shape[0] for b in blocks)
    M = np.zeros((d, d))
    k = 0
    for b in blocks:
        M[k:k + b.shape[0], k:k + b.shape[0]] = b
        k += b.shape[0]
    rng = np.random.default_rng(7)
    S = rng.normal(size=(d, d)) + 2 * np.eye(d)
    M = S @ M @ np.linalg.inv(S)
    V = rng.normal(size=(6, d)) * np.array([[0.05], [0.5], [0.05], [0.05], [0.5], [0.5]])
    e = np.asarray(e0, float) if e0 is not None else np.ones(d)
    sect_idx = (8, 4, 5)
    x_star_q = np.zeros(18)
    x_star_q[2:8] = (0.1, 0.3, -0.2, 0.25, -0.3, 0.05)
    x_star_q[8] = 0.12
    x_star_qd = np.zeros(18)
    x_star_qd[8], x_star_qd[4], x_star_qd[5] = -0.4, 0.8, -1.1

    w = Wire()
    ser = {t: SERIALIZERS.get(T.topic(t).type) for t in T.TOPIC_BY_NAME}
    msgs = 0
    if writer == 'stack':
        from biped_sim.ros.recorder import BagRecorder
        rec = BagRecorder(path, T.recorded(), chunk_size=chunk_size, compression=compression,
                          custom_data=custom_data)

        def put(topic, msg, t):
            f = ser[topic]
            rec.write(topic, f(msg) if f is not None else msg, t)

        def close():
            rec.close()
    elif writer == 'rosbags':
        from rosbags.rosbag2 import StoragePlugin, Writer
        from biped_sim.ros.messages import typestore
        from biped_sim.ros.qos import to_rosbags

        ts = typestore()
        wr = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        for kk, vv in (custom_data or {}).items():
            wr.set_custom_data(str(kk), str(vv))
        wr.open()
        conns = {t.name: wr.add_connection(t.name, t.type, typestore=ts, offered_qos_profiles=[to_rosbags(t.qos)])
                 for t in T.TOPICS}

        def put(topic, msg, t):
            f = ser[topic]
            wr.write(conns[topic], t, f(msg) if f is not None else ts.serialize_cdr(msg, T.topic(topic).type))

        def close():
            wr.close()
    else:
        raise ValueError(f'writer must be stack or rosbags, got {writer!r}')

    def anat(r, q):
        return maps.sgn[r] * q[maps.perm[r]]

    try:
        from biped_sim.urdf import urdf_string
        put('/robot_description', w.string(urdf_string(model)), 0)
        side = 0               # 0 left, 1 right
        W = np.array([-0.135, 0.0, 0.0])
        foot_y = 0.0
        put('/gait/support_side', w.string('left'), 0)
        put('/gait/mode', w.string('flat-stick/air'), 0)
        put('/gait/footstep', w.point_stamped(0, 'world', (W[0], foot_y, 0.07)), 0)
        books = np.zeros(len(T.ENERGY_FIELDS))   # the rooted support never pulls here: pull fields 0
        books[11] = books[10] = 600.0
        steps = 0
        for k in range(n_per + 1):
            t = k * dt_ns
            kk = k % step_p
            if k and kk == 0:
                # support exchange at t: the state before re-rooting, then a new footstep
                steps += 1
                e = M @ e
                r_old = 2 * side
                x = V @ e
                q = x_star_q.copy()
                qd = x_star_qd.copy()
                q[list(sect_idx)] += x[[0, 2, 3]]
                qd[list(sect_idx)] += x[[1, 4, 5]]
                pos = np.concatenate((anat(r_old, q), (W[0], W[1], W[2], q[0], q[1])))
                vel = np.concatenate((anat(r_old, qd), (0.0, 0.0, 0.0, qd[0], qd[1])))
                put('/gait/exchange_state', w.joint_state(t, f"{('left', 'right')[side]}_toe",
                                                          T.JOINT_NAMES + T.SUPPORT_JOINT_NAMES, pos, vel,
                                                          np.zeros(21)), t)
                side = 1 - side
                foot_y += 0.3
                W = np.array([0.135 if side else -0.135, foot_y, 0.0])
                sname = ('left', 'right')[side]
                put('/gait/events', w.diagnostic(0, 'exchange', 'stick; pivot toe', 'plant',
                                                 {'t_ns': str(t), 'side': sname}), t)
                put('/gait/footstep', w.point_stamped(t, 'world', (W[0], foot_y, 0.07)), t)
                put('/gait/support_side', w.string(sname), t)
                put('/gait/mode', w.string('flat-stick/air'), t)
            if kk == step_p // 2:
                put('/gait/events', w.diagnostic(0, 'touchdown', 'heel', 'plant',
                                                 {'t_ns': str(t), 'side': ('right', 'left')[side]}), t)
                put('/gait/mode', w.string('toe-stick/heel-stick'), t)
            ph = kk / step_p
            r = 2 * side
            q = x_star_q.copy()
            q[2:9] += 0.2 * np.sin(2 * np.pi * ph + np.arange(7))
            qd = x_star_qd.copy()
            qd[2:9] += 0.2 * 2 * np.pi / step_time_s * np.cos(2 * np.pi * ph + np.arange(7))
            tau = 5.0 * np.sin(2 * np.pi * ph + np.arange(16))
            books[0] += float(np.dot(tau, anat(r, qd))) * dt_ns * 1e-9
            put('/clock', w.clock(t), t)
            final = k == n_per
            if final:
                put('/gait/events', w.diagnostic(0, 'run_end', 'duration', 'plant',
                                                 {'t_ns': str(t), 'side': ('left', 'right')[side],
                                                  'steps': str(steps), 'sim_time_s': repr(t * 1e-9)}), t)
            if k % 50 == 0 or final:
                put('/energy', w.float64_array(books.copy(), [(nm, 1, 1) for nm in T.ENERGY_FIELDS]), t)
                zy = maps.pelvis_zy(r, maps.tree_q(r, anat(r, q)[None, :], q[None, 0:2]), W[None, :])[0]
                put('/tf', w.tf([(t, 'world', 'pelvis', (W[0], zy[1], zy[0]), (0.0, 0.0, 0.0, 1.0))]), t)
            if k and (k % 10 == 0 or final):
                put('/contact/left_foot', w.wrench_stamped(t - dt_ns, 'world', (0.0, 1.0, 300.0)), t)
                put('/contact/right_foot', w.wrench_stamped(t - dt_ns, 'world', (0.0, 0.0, 0.0)), t)
            put('/head_pose/ground_truth', w.pose_stamped(t, 'world', (W[0], W[1] + 0.1, 1.6),
                                                          (0.0, 0.0, 0.0, 1.0)), t)
            put('/head_pose', w.pose_cov_stamped(t, 'world', (W[0], W[1] + 0.1, 1.6), (0.0, 0.0, 0.0, 1.0)), t)
            put('/support/joint_states', w.joint_state(
                t, f"{('left', 'right')[side]}_toe", T.SUPPORT_JOINT_NAMES,
                (W[0], W[1], W[2], q[0], q[1]), (0.0, 0.0, 0.0, qd[0], qd[1])), t)
            put('/joint_states', w.joint_state(t, '', T.JOINT_NAMES, anat(r, q), anat(r, qd),
                                               np.zeros(16) if k == 0 else tau), t)
            if not final:
                put(T.COMMAND_TOPIC, w.float64_array(tau, [('joints', 16, 1)]), t)
            msgs += 8
    finally:
        close()
    return {'multipliers': lam, 'steps': steps, 'periods': n_per, 'M': M, 'messages_approx': msgs}


__all__ = ['replay', 'BagReader', 'Replay', 'ReadInfo', 'BagEvent', 'ExchangeState', 'BagError',
           'MissingTopicsError', 'REQUIRED_TOPICS', 'NONEMPTY_TOPICS', 'OPTIONAL_TOPICS', 'resolve_bag', 'mode_code_of',
           'decode_joint_states', 'decode_pose_stamped', 'TreeMaps', 'progress_printer', 'synthesize_bag',
           'LOG_COLS', 'QLOG_EVERY']
