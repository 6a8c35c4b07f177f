"""Streaming replay of a recorded run: a rosbag2 MCAP bag -> the per-period log and the events.

:func:`replay` reads a bag directory (``metadata.yaml`` + ``*.mcap``, split bags included)
or a bare ``.mcap`` file, written by this stack (:class:`~vla_biped.ros.recorder.BagRecorder`)
or by any other MCAP writer (``ros2 bag record -s mcap``, ``rosbags.rosbag2.Writer``, the
``mcap`` library's writer) with the topics of :mod:`vla_biped.nodes.topics`, and rebuilds
from the recorded messages alone what :func:`biped_control.summary.summarize` and the plots
need:

* the closed-loop log, one row per sampling period ``k`` (columns ``LOG_NAMES[:16]`` of
  :mod:`biped_sim.log`: t, q8, q8_dot, head z, waist z, power (signed, absolute,
  positive part), gait-mode code, support side, pelvis y, head y, pivot, tree root x/y/z),
  from the state at ``t_k`` (``/joint_states``: the 16 joints and the floating root's
  virtual joints, frame_id the support pivot -> the tree coordinates q, q_dot of
  ``model.tree(Root(side, pivot))``, tree angle = sign * anatomical angle), the effort of
  the ``/joint_states`` at ``t_k+1`` (the torque applied over period k) and the forward
  kinematics of the pelvis centre of mass and of psi's head point (:mod:`.pelvis`: the
  plant's values to the bit; ``/head_pose/ground_truth``, decimated, where it has the
  period, and to tell which head point the run used);
* the previous layout (before the state was one message: ``/joint_states`` with the 16
  joints, the floating root on ``/support/joint_states``, the ground truth every period)
  is read too;
* the hybrid events (``/gait/events``), footsteps (``/gait/footstep``), the states at the
  support exchanges (``/gait/exchange_state``, the Poincare section of the cycle analysis),
  the gait modes on change (``/gait/mode``), the last energy books (``/energy``), the final
  time (the last ``/clock`` or state) and the run's end (``run_end``).

Reading is :mod:`.bagfiles` (the ``mcap`` library: framing, chunks, schemas, channels per
file), decoding :mod:`.cdr` (the full-rate topics in bulk).  The states of the full-rate
topics are paired by their header **stamps**, not by log time, file or chunk order, so the
result does not depend on the layout (compression, chunk size, index, split files, the
order of messages within what has not been paired yet).  Topics the analysis does not use
are counted and skipped.  What is kept grows only with the outputs: 16 floats per period
for the log, the tree coordinates every ``QLOG_EVERY`` periods, one record per event,
footstep and exchange.

Bad input
---------
* not a bag (no such path, no MCAP magic, a directory without ``.mcap``, sqlite3 storage):
  :class:`BagError`;
* a bag without the needed topics: :class:`MissingTopicsError` naming them;
* what cannot be used is analysed up to where it stops and said (``ReadInfo.stop_reason``,
  ``ReadInfo.problems``; ``biped analyze`` exits 3): a truncated file (no footer, a partial
  record or chunk, a CRC mismatch), a split file ``metadata.yaml`` lists that is missing
  (the files before it are read), states that come more than ``REORDER_WINDOW_NS`` (0.1 s
  of stamps) after later ones (out of order beyond what streaming can place) and duplicate
  messages.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from biped_sim.log import L_HEADY, L_HEADZ, L_LEN, L_MODE, L_PABS, L_PELVY, L_PIN, L_PIVTOE, L_PPOS, \
    L_Q, L_Q8, L_QD8, L_ROOT, L_SIDE, L_T, L_WAISTZ, FREE_CONTACT, SUPPORT_CONTACT
from biped_control.cycle import QLOG_EVERY  # periods between rows of the tree-coordinate log
from vla_biped.nodes import topics as T
from biped_sim.tree import Root

from .bagfiles import YAML_LOADER, BagError, McapScan, resolve_bag
from .cdr import CdrError, decode_joint_state, decode_joint_states, decode_pose_stamped, deserialize, stamps
from .pelvis import ROOT_CODE, ROOTS, TreeMaps
from .streams import REORDER_WINDOW_NS, Growing as _Growing, Stream as _Stream

LOG_COLS = L_ROOT + 3            # the 16 log columns a replay rebuilds (LOG_NAMES[:16])
#: states gathered before they are paired and turned into log rows (the kinematics are
#: vectorised over them: fewer, larger batches)
EMIT_BLOCK = 8192

#: topics the summary cannot do without
REQUIRED_TOPICS = ('/clock', '/joint_states', '/energy', '/gait/footstep', '/gait/events',
                   '/gait/mode')
#: of those, the ones without which nothing can be computed (the others may be silent: no
#: event yet in a truncated bag)
NONEMPTY_TOPICS = ('/joint_states', '/energy', '/gait/footstep', '/gait/mode')
#: topics used where present: head heights, the Poincare section, model checks
OPTIONAL_TOPICS = ('/head_pose/ground_truth', '/gait/exchange_state', '/robot_description', '/tf',
                   '/head_pose/status', '/support/joint_states')
#: the previous layout's floating root (read where /joint_states has only the 16 joints)
LEGACY_SUPPORT_TOPIC = '/support/joint_states'
#: /gait/events kinds the plant node adds to the plant's own events (not in Plant.events)
NODE_EVENT_KINDS = ('run_end', 'command_timeout', 'bad_command')
_ROOT_CODE = ROOT_CODE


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
    truncated: bool = False           #: the bag stops early: a cut or damaged file, a missing file
    stop_reason: Optional[str] = None
    stopped_at_byte: Optional[int] = None   #: in the file named by ``stopped_in``
    stopped_in: Optional[str] = None
    last_log_time_ns: Optional[int] = None  #: the last message read before the stop
    topics: List[str] = field(default_factory=list)   #: every topic with a channel in the bag
    counts: Dict[str, int] = field(default_factory=dict)
    types: Dict[str, str] = field(default_factory=dict)
    dropped_states: int = 0           #: full-rate states without their partner topic
    out_of_order: int = 0             #: full-rate messages too late to be placed (REORDER_WINDOW_NS): not used
    duplicates: int = 0               #: messages recorded twice (the copies are not used)
    log_time_disorder: int = 0        #: messages logged before an earlier one of their topic (used)
    head_from_kinematics: int = 0     #: log rows whose head point is the kinematics' (no ground truth then)
    missing_files: List[str] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def problems(self) -> List[str]:
        """What the bag holds and the analysis could not use (besides a stop)."""
        out = []
        if self.out_of_order:
            out.append(f'{self.out_of_order} state message(s) out of order (more than '
                       f'{REORDER_WINDOW_NS * 1e-9:g} s of stamps older than one before them) were not used')
        if self.duplicates:
            out.append(f'{self.duplicates} duplicate message(s) (the same stamp or the same record twice) '
                       'were not used')
        return out

    @property
    def complete(self) -> bool:
        return not self.truncated and not self.problems

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d['problems'] = self.problems
        return d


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


def _event_index(e: BagEvent) -> int:
    """The plant's ordinal of a hybrid event (-1 for a status without one)."""
    try:
        return int(e.values.get('index', -1))
    except ValueError:
        return -1


@dataclass
class ExchangeState:
    """The state at a support exchange, before re-rooting (/gait/exchange_state), in the
    tree coordinates of the old support tree ``root``."""
    t_ns: int
    root: Root
    q: np.ndarray
    qd: np.ndarray

    @property
    def side(self) -> str:
        """The old support side, as :class:`biped_control.cycle.ExchangeSample` has it."""
        return self.root.side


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

    def first_event(self, kind: str) -> Optional[BagEvent]:
        return next((e for e in self.events if e.kind == kind), None)

    @property
    def fall(self) -> Optional[BagEvent]:
        return self.first_event('fall')

    @property
    def simulator_failure(self) -> Optional[BagEvent]:
        return self.first_event('simulator_failure')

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
    """The log's gait-mode code (``biped_sim.log.mode_code``) of a /gait/mode name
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



# ---------------------------------------------------------------------- the reader


def kinematics_model(path, model=None):
    """The model for the kinematics of the bag at ``path``: ``model`` when the caller gives
    one, else the model file the bag carries, else the installed one
    (:func:`vla_biped.analysis.bag_model.model_for_bag`, whose note says which)."""
    if model is not None:
        return model
    from .bag_model import model_for_bag
    return model_for_bag(path).model


class BagReader:
    """One pass over a bag (see the module doc); :meth:`run` returns the :class:`Replay`."""

    def __init__(self, path, model=None, *, progress: Optional[Callable[[int, int, Optional[int]], None]] = None):
        from vla_biped.ros.messages import typestore

        self.path = Path(path)
        self.bag = resolve_bag(self.path)
        self.files, self.meta = self.bag.files, self.bag.meta
        self.model = model = kinematics_model(self.path, model)
        self.maps = TreeMaps(model)
        self.progress = progress
        self.ts = typestore()
        self.read = ReadInfo(files=[str(f) for f in self.files],
                             file_bytes=sum(f.stat().st_size for f in self.files),
                             missing_files=[str(f) for f in self.bag.missing])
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
        self._modes_sorted = True
        self.energy_raw: Optional[Tuple[int, bytes, str]] = None
        self.urdf: Optional[str] = None
        self.tf_pelvis: List[Tuple[int, Tuple[float, float, float]]] = []
        self.notes: List[str] = []
        self.dt_ns: Optional[int] = None
        self._waist = T.JOINT_NAMES.index('waist')
        self._bytes_base = 0
        self._topics = set()
        self._last_lt: Dict[str, int] = {}
        self._rare_seen = set()
        self._t_prog = time.perf_counter()
        self._psi: Optional[str] = None
        self._sup_in_state = False   # the floating root came in /joint_states (one message)

    # ------------------------------------------------------------------ records
    def _metadata(self, name: str, kv: Dict[str, str]):
        if name != 'rosbag2':
            return
        text = kv.get('serialized_metadata')
        if text:
            import yaml
            try:
                doc = yaml.load(text, Loader=YAML_LOADER) or {}
                doc = doc.get('rosbag2_bagfile_information', doc)
                self._mcap_meta_custom.update(doc.get('custom_data') or {})
            except (yaml.YAMLError, AttributeError, TypeError):
                pass

    def _progress(self, pos):
        self.read.bytes_read = self._bytes_base + pos
        if self.progress is not None and time.perf_counter() - self._t_prog > 0.5:
            self._t_prog = time.perf_counter()
            self.progress(self.read.bytes_read, self.read.file_bytes, self._last_emitted)

    # ------------------------------------------------------------------ batches
    def _batch(self, buf, by):
        buf8 = np.frombuffer(buf, np.uint8)
        rare = []
        for ch, O in by.items():
            topic, typ, enc = ch.topic, ch.type, ch.encoding
            self.read.counts[topic] = self.read.counts.get(topic, 0) + len(O)
            self.read.types[topic] = typ
            if topic not in REQUIRED_TOPICS and topic not in OPTIONAL_TOPICS:
                continue
            if enc != 'cdr':
                raise BagError(f'{self.path}: topic {topic} is encoded as {enc!r}; expected cdr')
            ln = buf8[(O + 1)[:, None] + np.arange(8)].copy().view('<u8')[:, 0].astype(np.int64)
            lt = buf8[(O + 15)[:, None] + np.arange(8)].copy().view('<u8')[:, 0].astype(np.int64)
            D = O + 31
            DL = ln - 22
            # log-time order: the analysis does not need it (states by stamp, events sorted)
            prev = self._last_lt.get(topic)
            seq = lt if prev is None else np.concatenate(([prev], lt))
            runmax = np.maximum.accumulate(seq)
            self.read.log_time_disorder += int(np.sum(seq[1:] < runmax[:-1]))
            self._last_lt[topic] = int(runmax[-1])
            if len(lt) > 1 and np.any(lt[1:] < lt[:-1]):
                o = np.argsort(lt, kind='stable')
                O, D, DL, lt = O[o], D[o], DL[o], lt[o]
            last = int(lt[-1])
            if self.read.last_log_time_ns is None or last > self.read.last_log_time_ns:
                self.read.last_log_time_ns = last
            try:
                self._topic_batch(topic, typ, buf8, D, DL, lt, rare)
            except CdrError as exc:
                raise BagError(f'{self.path}: a {topic} message ({typ}) cannot be decoded: {exc}') from None
        rare.sort(key=lambda r: r[0])
        for lt_, topic, typ, raw in rare:
            self._rare(lt_, topic, typ, raw)
        if self.js.pending >= EMIT_BLOCK:
            self._emit()

    def _topic_batch(self, topic, typ, buf8, D, DL, lt, rare):
        if topic == '/joint_states':
            st, pos, vel, eff, fr = decode_joint_states(buf8, D, DL, T.STATE_JOINT_NAMES, frames=True)
            nj = len(T.JOINT_NAMES)
            self.js.add(st, pos=pos[:, :nj], vel=vel[:, :nj], eff=eff[:, :nj])
            full = ~np.isnan(pos[:, nj:]).any(axis=1)
            if full.any():         # the full state (the floating root in the same message)
                g = np.nonzero(full)[0]
                try:
                    code = np.array([_ROOT_CODE[fr[i]] for i in g], dtype=np.int64)
                except KeyError as exc:
                    raise BagError(f'{self.path}: /joint_states frame_id {exc.args[0]!r} is '
                                   'not a support pivot frame (left_toe ...)') from None
                self.sup.add(st[g], pos=pos[g, nj:], vel=vel[g, nj:], root=code)
                self._sup_in_state = True
        elif topic == '/support/joint_states':
            st, pos, vel, _eff, fr = decode_joint_states(buf8, D, DL, T.SUPPORT_JOINT_NAMES, frames=True)
            try:
                code = np.array([_ROOT_CODE[f] for f in fr], dtype=np.int64)
            except KeyError as exc:
                raise BagError(f'{self.path}: /support/joint_states frame_id {exc.args[0]!r} is '
                               'not a support pivot frame (left_toe ...)') from None
            self.sup.add(st, pos=pos, vel=vel, root=code)
        elif topic == '/head_pose/ground_truth':
            st, xyz = decode_pose_stamped(buf8, D, DL)
            self.head.add(st, xyz=xyz)
        elif topic == '/clock':
            st = stamps(buf8, D)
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
                raw = buf8[D[i]:D[i] + DL[i]].tobytes()
                key = (topic, int(lt[i]), raw)
                if key in self._rare_seen:         # the same record twice: counted, not used
                    self.read.duplicates += 1
                    continue
                self._rare_seen.add(key)
                rare.append((int(lt[i]), topic, typ, raw))

    def _deser(self, raw, typ, topic):
        try:
            return deserialize(self.ts, raw, typ)
        except Exception as exc:  # noqa: BLE001 -- any decoding failure is a bad message
            raise BagError(f'{self.path}: a {topic} message ({typ}) cannot be decoded: {exc}') from None

    def _rare(self, lt, topic, typ, raw):
        if topic == '/gait/exchange_state':
            try:
                self._exchange(*decode_joint_state(raw))
            except CdrError as exc:
                raise BagError(f'{self.path}: a {topic} message ({typ}) cannot be decoded: {exc}') from None
            return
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
        elif topic == '/gait/mode':
            # on change; every one is kept and the repeats are dropped after sorting by log
            # time (dropping them in arrival order loses a change back when messages come
            # out of order: A, A (later), B (between) would lose the second A)
            if self.modes and lt < self.modes[-1][0]:
                self._modes_sorted = False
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

    def _exchange(self, st, frame, names, pos, vel, _eff):
        try:
            r = _ROOT_CODE[frame]
        except KeyError:
            self.notes.append(f'/gait/exchange_state with frame_id {frame!r} ignored')
            return
        try:
            ai = [names.index(nm) for nm in T.JOINT_NAMES]
            si = [names.index(nm) for nm in T.SUPPORT_JOINT_NAMES]
        except ValueError:
            self.notes.append('/gait/exchange_state without the joint names ignored')
            return
        if len(pos) != len(names) or len(vel) != len(names):
            self.notes.append('/gait/exchange_state without positions and velocities of every joint ignored')
            return
        q = self.maps.tree_q(r, pos[ai][None, :], pos[si][None, 3:5])[0]
        qd = self.maps.tree_q(r, vel[ai][None, :], vel[si][None, 3:5])[0]
        self.exchanges.append(ExchangeState(st, ROOTS[r], q, qd))

    # ------------------------------------------------------------------ pairing
    def _emit(self, final: bool = False):
        js, sup, head = self.js, self.sup, self.head
        if final:
            h = None
        else:
            if js.max_seen is None or sup.max_seen is None:
                return
            # states are paired once both topics are REORDER_WINDOW_NS past them: a message
            # may come that much (of stamps) after later ones and still be placed
            h = min(js.max_seen, sup.max_seen) - REORDER_WINDOW_NS
            if head.present and head.max_seen >= h - 1_000_000_000:
                h = min(h, head.max_seen)      # (a head pose stream that stopped does not hold the rest)
        st1, c1 = js.take_upto(h)
        st2, c2 = sup.take_upto(h)
        sth, ch = head.take_upto(h)
        if self._last_emitted is not None:
            # states at or before one already paired cannot be placed any more
            late1, late2 = st1 <= self._last_emitted, st2 <= self._last_emitted
            # (one message per state: its two streams are counted once)
            self.read.out_of_order += int(np.sum(late1) + (0 if self._sup_in_state else np.sum(late2)))
            st1, c1 = st1[~late1], {k: v[~late1] for k, v in c1.items()}
            st2, c2 = st2[~late2], {k: v[~late2] for k, v in c2.items()}
        both, i1, i2 = np.intersect1d(st1, st2, assume_unique=True, return_indices=True)
        self.read.dropped_states += (len(st1) - len(both)) + (len(st2) - len(both))
        if not len(both):
            return
        hxyz = np.full((len(both), 3), np.nan)      # NaN: from the kinematics (_rows_of)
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

    def _psi_point(self, S, m) -> str:
        """The head point of the run (``psi_point``): the one whose kinematics give the
        recorded ground truth, at its first sample; without one, the model's choice."""
        if self._psi is not None:
            return self._psi
        choice = str(self.model.config.choice('psi_point'))
        cands = (choice,) + tuple(p for p in ('head_top', 'head_centre') if p != choice)
        hit = np.nonzero(~np.isnan(S['head'][:m, 0]))[0]
        if not len(hit):
            return choice           # not fixed yet: a later batch may have a sample
        i = int(hit[0])
        r = int(S['root'][i])
        Q = self.maps.tree_q(r, S['pos'][i:i + 1], S['spos'][i:i + 1, 3:5])
        W = S['spos'][i:i + 1, 0:3]
        for c in cands:
            if np.array_equal(self.maps.head_point(r, Q, W, c)[0], S['head'][i]):
                self._psi = c
                return c
        self._psi = choice
        self.notes.append(f'the recorded /head_pose/ground_truth is neither head point of the model '
                          f'(the head heights are the kinematics of {choice})')
        return choice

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
        head = S['head'][:m]
        rows[:, L_HEADZ] = head[:, 2]
        rows[:, L_HEADY] = head[:, 1]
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
            miss = np.isnan(head[g, 0])
            if miss.any():
                gm = g[miss]
                P = mp.head_point(r, Q[miss], spos[gm][:, 0:3], self._psi_point(S, m))
                rows[gm, L_HEADZ] = P[:, 2]
                rows[gm, L_HEADY] = P[:, 1]
                self.read.head_from_kinematics += len(gm)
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
    def _stop(self, f, pos, why):
        if self.read.stop_reason is None:
            self.read.truncated = True
            self.read.stop_reason = why
            self.read.stopped_at_byte = pos
            self.read.stopped_in = str(f)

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

    def _scan(self):
        n = len(self.files)
        for i, f in enumerate(self.files):
            if self.bag.missing_before == i:
                gone = self.bag.missing[0]
                self._stop(gone, 0, f'{gone.name}, a file metadata.yaml lists, is missing; the files '
                                    'after it are not read')
                if n - i:
                    self.notes.append(f'{n - i} file(s) of the bag after the missing one not read')
                return
            scan = McapScan(f, self._batch, self._metadata, self._progress)
            try:
                stop = scan.run()
            finally:
                self._topics |= {c.topic for c in scan.channels.values()}
                self.read.chunks += scan.chunks
            size = f.stat().st_size
            self.read.bytes_read = self._bytes_base + scan.bytes_read
            self._bytes_base += size
            if stop is not None:
                self._stop(f, stop[0], stop[1] if n == 1 else f'{f.name}: {stop[1]}')
                if i < n - 1:
                    self.notes.append(f'{n - i - 1} later file(s) of the bag not read')
                return
        if self.bag.missing_before == n:
            gone = self.bag.missing[0]
            self._stop(gone, 0, f'{", ".join(m.name for m in self.bag.missing)}, listed in metadata.yaml '
                                'after the files read, missing')

    def run(self) -> Replay:
        t0 = time.perf_counter()
        self._early_topic_check()
        self._scan()
        self._emit(final=True)
        one = self._sup_in_state      # the support stream is part of the state messages
        self.read.duplicates += self.js.duplicates + (0 if one else self.sup.duplicates) + self.head.duplicates
        self.read.out_of_order += self.js.late + (0 if one else self.sup.late) + self.head.late
        if self.progress is not None:
            self.progress(self.read.bytes_read, self.read.file_bytes, self._last_emitted)
        self.read.topics = sorted(self._topics)
        missing = [t for t in REQUIRED_TOPICS if t not in self._topics]
        if missing:
            raise MissingTopicsError(self.path, missing, 'not in the bag' if not self.read.truncated
                                     else 'not in what could be read of the truncated bag')
        empty = [t for t in NONEMPTY_TOPICS if not self.read.counts.get(t)]
        if empty:
            raise MissingTopicsError(self.path, empty, 'without any message')
        if self._prev is None:
            raise BagError(f'{self.path}: no complete state (/joint_states with the floating '
                           'root, or its /support/joint_states of the same stamp)')
        self.read.wall_s = time.perf_counter() - t0
        return self._result()

    def _result(self) -> Replay:
        log = self.log.array()
        qlog = self.qlog.array()
        modes = []
        for m in sorted(self.modes, key=lambda m: m[0]):
            if not modes or modes[-1][1] != m[1]:
                modes.append(m)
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
        if t_last is not None and t_end is not None and t_last > t_end:
            t_end = t_last         # /clock is decimated: the last state is later
        if self.read.truncated and t_last is not None:
            t_end = t_last
        custom = dict(self._mcap_meta_custom)
        custom.update(self.custom_data)
        # the plant's ordinal (``index``) keeps events of one instant in the order they
        # happened, however the recorder interleaved their messages
        events = sorted(self.events, key=lambda e: (e.log_time_ns, _event_index(e)))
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
        if self.read.log_time_disorder:
            rep.notes.append(f'{self.read.log_time_disorder} message(s) logged out of log-time order '
                             '(placed by their stamps)')
        if self.clock_last is not None and t_last is not None and self.clock_last > t_last \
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



def replay(path, model=None, *, progress=None) -> Replay:
    """Read a bag (directory or .mcap) in one streaming pass; see the module doc."""
    return BagReader(path, model, progress=progress).run()



__all__ = ['replay', 'BagReader', 'Replay', 'ReadInfo', 'BagEvent', 'ExchangeState', 'BagError',
           'MissingTopicsError', 'REQUIRED_TOPICS', 'NONEMPTY_TOPICS', 'OPTIONAL_TOPICS', 'resolve_bag', 'mode_code_of',
           'decode_joint_states', 'decode_pose_stamped', 'TreeMaps', 'ROOTS', 'LOG_COLS',
           'QLOG_EVERY']
