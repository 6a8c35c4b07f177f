"""The bag reader against the layouts MCAP and rosbag2 allow: one walk's bag rewritten by the
``mcap`` library's writer (compressions, chunk sizes from 4 KiB, no index or summary,
unchunked, split files with renumbered channels, with and without metadata.yaml, messages
shuffled) gives the identical log and summary; what cannot be used (a missing split file,
messages out of order beyond streaming, duplicates, a cut file) exits 3 with a warning
naming it; rosbag2's own test bags (test/data/rosbag2, Apache-2.0) are read with the
library's message counts and give the missing-topic error; CDR written by rclpy / Fast-CDR
decodes."""

import dataclasses
import json
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream
from mcap.writer import CompressionType, IndexType, Writer

from biped_control.params import control_params
from vla_biped.analysis.bagfiles import McapScan, _record_of, chunk_message_offsets
from vla_biped.analysis.cdr import decode_joint_states, decode_pose_stamped, deserialize
from vla_biped.analysis.replay import MissingTopicsError, replay
from vla_biped.analysis.report import summary_of
from vla_biped.cli import main
from vla_biped.nodes.graph import run_graph
from vla_biped.nodes.wire import SERIALIZERS, Wire
from vla_biped.ros.messages import typestore

DATA = Path(__file__).parent / 'data'
DURATION_NS = 200_000_000        # 0.2 s: 1000 periods, every topic


@pytest.fixture(scope='module')
def walk(model, tmp_path_factory):
    base = control_params(model.config, case=5)
    params = dataclasses.replace(base, kp=tuple(k * 0.1 for k in base.kp), d=base.d * 0.5)
    out = tmp_path_factory.mktemp('layout_walk')
    _summary, res = run_graph(model, params, DURATION_NS, out, case=5, handle_signals=False)
    with open(next(Path(res.bag).glob('*.mcap')), 'rb') as fh:
        r = make_reader(fh)
        msgs = [(s, c, m) for s, c, m in r.iter_messages(log_time_order=False)]
        records = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
    meta = yaml.safe_load((Path(res.bag) / 'metadata.yaml').read_text())
    _METADATA[:] = records
    return {'bag': Path(res.bag), 'msgs': msgs, 'meta': meta, 'records': records, 'rep': replay(res.bag, model)}


_METADATA = []       # the source's Metadata records (rosbag2's: the run's custom data), set below


def _write(path: Path, msgs, *, order=None, channels_of=None, **opts):
    """The messages through the mcap writer; every channel registered up front (so with
    small chunks a Channel record stands chunks before its channel's first message), in
    ``order`` of the topics (another order numbers the channels otherwise)."""
    with open(path, 'wb') as fh:
        w = Writer(fh, **opts)
        w.start(profile='ros2')
        topics = {}
        for s, c, _m in (channels_of or msgs):
            topics.setdefault(c.topic, (s, c))
        names = list(topics) if order is None else order(list(topics))
        ids = {}
        for name in names:
            s, c = topics[name]
            sid = w.register_schema(s.name, s.encoding, s.data)
            ids[name] = w.register_channel(c.topic, c.message_encoding, sid, c.metadata)
        for _s, c, m in msgs:
            w.add_message(ids[c.topic], m.log_time, m.data, m.publish_time, m.sequence)
        for name, kv in _METADATA:
            w.add_metadata(name, kv)
        w.finish()
    return path


def _split(dst: Path, msgs, meta, n: int, *, with_yaml=True):
    dst.mkdir()
    k = len(msgs) // n
    names = []
    for i in range(n):
        part = msgs[i * k:(i + 1) * k if i < n - 1 else len(msgs)]
        # each file numbers its channels anew (rosbag2 does); here in another order per file
        # every file has every channel (as rosbag2 writes them), numbered anew
        _write(dst / f'split_{i}.mcap', part, chunk_size=16 << 10, channels_of=msgs,
               order=lambda ts, i=i: ts[i:] + ts[:i] if i % 2 == 0 else ts[::-1])
        names.append(f'split_{i}.mcap')
    if with_yaml:
        m = json.loads(json.dumps(meta))
        m['rosbag2_bagfile_information']['relative_file_paths'] = names
        (dst / 'metadata.yaml').write_text(yaml.safe_dump(m))
    return dst


def _shuffle_within(msgs, w, seed=3):
    """Messages in another order within windows of ``w`` (what a recorder taking several
    subscriptions' queues may write): log times out of order, nothing lost."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(0, len(msgs), w):
        blk = msgs[i:i + w]
        out += [blk[j] for j in rng.permutation(len(blk))]
    return out


READABLE = {
    'none_4k': dict(compression=CompressionType.NONE, chunk_size=4 << 10),
    'zstd_64k': dict(compression=CompressionType.ZSTD, chunk_size=64 << 10),
    'lz4_1m': dict(compression=CompressionType.LZ4, chunk_size=1 << 20),
    'zstd_4k_no_index_no_summary': dict(compression=CompressionType.ZSTD, chunk_size=4 << 10,
                                        index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                                        use_statistics=False, use_summary_offsets=False),
    'unchunked': dict(use_chunking=False, index_types=IndexType.NONE),
}


def _same(rep, want):
    assert np.array_equal(rep.log, want.log)
    assert np.array_equal(rep.qlog, want.qlog)
    assert summary_of(rep) == summary_of(want)
    assert [(e.t_ns, e.kind) for e in rep.events] == [(e.t_ns, e.kind) for e in want.events]
    assert rep.read.complete and not rep.read.truncated


@pytest.mark.parametrize('layout', sorted(READABLE))
def test_every_readable_layout_gives_the_same_result(model, walk, tmp_path, layout):
    f = _write(tmp_path / f'{layout}.mcap', walk['msgs'], **READABLE[layout])
    rep = replay(f, model)
    _same(rep, walk['rep'])
    if layout == 'none_4k':
        assert rep.read.chunks > 50


@pytest.mark.parametrize('with_yaml', [True, False])
def test_split_bag_with_renumbered_channels_gives_the_unsplit_result(model, walk, tmp_path, with_yaml):
    bag = _split(tmp_path / 'split', walk['msgs'], walk['meta'], 3, with_yaml=with_yaml)
    # the files do number the channels otherwise
    ids = []
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            ids.append({c.topic: c.id for c in make_reader(fh).get_summary().channels.values()})
    assert ids[0] != ids[1] and ids[1] != ids[2]
    rep = replay(bag, model)
    _same(rep, walk['rep'])
    assert len(rep.read.files) == 3


@pytest.mark.parametrize('emit_block', [8192, 64])
def test_messages_shuffled_within_a_window_give_the_same_result(model, walk, tmp_path, monkeypatch, emit_block):
    """Also with the states paired in small blocks (64: many pairings during the read, where
    the reorder window of the pairing horizon matters; the default pairs this short bag at
    its end)."""
    import vla_biped.analysis.replay as R
    monkeypatch.setattr(R, 'EMIT_BLOCK', emit_block)
    f = _write(tmp_path / 'shuffled.mcap', _shuffle_within(walk['msgs'], 40), chunk_size=8 << 10)
    rep = replay(f, model)
    _same(rep, walk['rep'])
    assert rep.read.log_time_disorder > 0 and any('log-time order' in n for n in rep.notes)


def _analyze(capsys, path, out):
    code = main(['analyze', str(path), '--out', str(out), '--no-plots', '--quiet'])
    return code, capsys.readouterr().err


def test_a_missing_split_file_is_named_and_exits_3(model, walk, tmp_path, capsys):
    bag = _split(tmp_path / 'split', walk['msgs'], walk['meta'], 3)
    (bag / 'split_1.mcap').unlink()
    code, err = _analyze(capsys, bag, tmp_path / 'o')
    assert code == 3, err
    assert 'warning' in err and 'split_1.mcap' in err and 'missing' in err
    rep = replay(bag, model)
    # what is used is the first file: the run's first part, exactly
    n = len(rep.log)
    assert 0 < n < len(walk['rep'].log) and np.array_equal(rep.log, walk['rep'].log[:n])
    # compare says it too
    code = main(['compare', str(bag), '--out', str(tmp_path / 'c'), '--no-plots', '--quiet'])
    assert code == 3 and 'split_1.mcap' in capsys.readouterr().err


def test_messages_out_of_order_beyond_streaming_exit_3(model, walk, tmp_path, capsys):
    msgs = walk['msgs']
    late = [x for x in msgs if x[1].topic == '/joint_states' and x[2].log_time < 20_000_000]
    rest = [x for x in msgs if not (x[1].topic == '/joint_states' and x[2].log_time < 20_000_000)]
    f = _write(tmp_path / 'late.mcap', rest + late, chunk_size=16 << 10)
    code, err = _analyze(capsys, f, tmp_path / 'o')
    assert code == 3, err
    assert 'warning' in err and 'out of order' in err and f'{len(late)} state message(s)' in err


def test_duplicate_messages_exit_3(model, walk, tmp_path, capsys):
    msgs = walk['msgs']
    i = next(k for k, x in enumerate(msgs) if x[1].topic == '/gait/events')
    j = next(k for k, x in enumerate(msgs) if x[1].topic == '/joint_states' and k > len(msgs) // 2)
    dup = [y for k, x in enumerate(msgs) for y in ([x, x] if k in (i, j) else [x])]
    assert len(dup) == len(msgs) + 2
    f = _write(tmp_path / 'dup.mcap', dup, chunk_size=16 << 10)
    code, err = _analyze(capsys, f, tmp_path / 'o')
    assert code == 3, err
    assert 'warning' in err and '2 duplicate message(s)' in err


def test_a_cut_file_of_small_chunks_exits_3_and_compare_too(model, walk, tmp_path, capsys):
    f = _write(tmp_path / 'full.mcap', walk['msgs'], chunk_size=4 << 10)
    data = f.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    code, err = _analyze(capsys, cut, tmp_path / 'o')
    assert code == 3 and 'truncated' in err
    rep = replay(cut, model)
    n = len(rep.log)
    assert 0 < n and np.array_equal(rep.log, walk['rep'].log[:n])
    code = main(['compare', str(cut), '--out', str(tmp_path / 'c'), '--no-plots', '--quiet'])
    assert code == 3 and 'truncated' in capsys.readouterr().err


def test_a_path_that_does_not_exist_exits_1(tmp_path, capsys):
    code, err = _analyze(capsys, tmp_path / 'nothing', tmp_path / 'o')
    assert code == 1 and 'not a bag' in err
    assert main(['compare', str(tmp_path / 'nothing'), '--out', str(tmp_path / 'c')]) == 1


# ------------------------------------------------------------- the fast path vs the library


def _layout_files(walk, tmp_path):
    files = [_write(tmp_path / f'{k}.mcap', walk['msgs'], **v) for k, v in READABLE.items()]
    files += sorted(_split(tmp_path / 'split', walk['msgs'], walk['meta'], 3).glob('*.mcap'))
    files += sorted((DATA / 'rosbag2').glob('*/*.mcap'))
    return files


def test_chunk_walk_agrees_with_the_library(walk, tmp_path):
    """chunk_message_offsets (the reader's fast path) finds, in every chunk of every layout
    and of rosbag2's bags, the messages, channels and schemas of mcap's breakup_chunk."""
    n_chunks = 0
    for f in _layout_files(walk, tmp_path):
        with open(f, 'rb') as fh:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if not isinstance(rec, Chunk):
                    continue
                n_chunks += 1
                lib = breakup_chunk(rec, validate_crc=True)
                stream, n = get_chunk_data_stream(rec)
                buf = stream.read(n) if n else b''
                others = []
                offs = chunk_message_offsets(buf, lambda op, body: others.append(
                    _record_of(Schema, body) if op == 3 else _record_of(Channel, body) if op == 4 else None))
                mine = [Message.read(_stream(buf[o + 9:]), int.from_bytes(buf[o + 1:o + 9], 'little'))
                        for o in offs]
                assert mine == [r for r in lib if isinstance(r, Message)], f
                assert [r for r in others if r is not None] == [r for r in lib if not isinstance(r, Message)], f
    assert n_chunks > 100


def _stream(b):
    from mcap.data_stream import ReadDataStream
    return ReadDataStream(BytesIO(b))


# ------------------------------------------------------------------- rosbag2's test bags


def _counts(bag: Path):
    """Messages per topic as the reader's scan sees them, over every file of a bag."""
    counts = {}

    def on_batch(_buf, by):
        for ch, offs in by.items():
            counts[ch.topic] = counts.get(ch.topic, 0) + len(offs)
    for f in sorted(bag.glob('*.mcap')):
        assert McapScan(f, on_batch).run() is None
    return counts


def _library_counts(bag: Path):
    counts = {}
    for f in sorted(bag.glob('*.mcap')):
        with open(f, 'rb') as fh:
            for _s, c, _m in make_reader(fh).iter_messages():
                counts[c.topic] = counts.get(c.topic, 0) + 1
    return counts


@pytest.mark.parametrize('name', ['wbag', 'talker', 'multiple_files'])
def test_rosbag2_test_bags_counts_and_missing_topics(model, name, tmp_path, capsys):
    bag = DATA / 'rosbag2' / name
    got = _counts(bag)
    assert got == _library_counts(bag)
    if (bag / 'metadata.yaml').exists():
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert got == {t['topic_metadata']['name']: t['message_count'] for t in meta['topics_with_message_count']
                       if t['message_count']}
    if name == 'wbag':       # the split bag of 5 files that numbers its channels anew in each
        assert got['EEE'] == 804 and got['HHH'] == 726
    with pytest.raises(MissingTopicsError) as ei:
        replay(bag, model)
    assert '/joint_states' in ei.value.topics
    code, err = _analyze(capsys, bag, tmp_path / 'o')
    assert code == 1 and 'needed topic(s)' in err and '/joint_states' in err and 'Traceback' not in err


# --------------------------------------------------------------------- CDR from rclpy


def test_cdr_written_by_rclpy_decodes():
    """JointState / PoseStamped bytes serialised by rclpy 7.1.6 (Fast-CDR, the Jazzy wheels;
    test/data/rclpy_cdr.json): an empty array leaves extra bytes at the end (and the gaps
    hold stale bytes), which the decoders must walk past, not reject."""
    cases = json.loads((DATA / 'rclpy_cdr.json').read_text())
    w = Wire()
    for key in ('js_empty_effort', 'js_empty_velocity', 'js_full'):
        c = cases[key]
        raw = bytes.fromhex(c['hex'])
        ours = SERIALIZERS['sensor_msgs/msg/JointState'](
            w.joint_state(c['stamp_ns'], c['frame_id'], c['names'], c['position'], c['velocity'], c['effort']))
        if key == 'js_empty_effort':
            assert len(raw) > len(ours)          # what issue 12 found: the sizes differ
        b8 = np.frombuffer(raw, np.uint8)
        st, pos, vel, eff, fr = decode_joint_states(b8, np.array([0]), np.array([len(raw)]),
                                                    tuple(c['names']), frames=True)
        assert st[0] == c['stamp_ns'] and fr[0] == c['frame_id']
        for got, want in ((pos, c['position']), (vel, c['velocity']), (eff, c['effort'])):
            assert np.array_equal(got[0], want) if want else np.all(np.isnan(got[0]))
        # the typestore agrees (allowing the extra bytes), and two messages of one layout
        # with different stale padding decode in one group
        m = deserialize(typestore(), raw, 'sensor_msgs/msg/JointState')
        assert list(m.name) == c['names'] and np.array_equal(m.position, c['position'])
        two = np.frombuffer(raw + raw, np.uint8)
        st2, pos2, *_ = decode_joint_states(two, np.array([0, len(raw)]), np.array([len(raw)] * 2),
                                            tuple(c['names']))
        assert np.array_equal(pos2[1], pos[0]) and st2[1] == st[0]
    # layouts told apart in one buffer: the same sizes, the joints in another order (only the
    # name bytes differ), next to rclpy's messages of other layouts
    c = cases['js_full']
    J = c['names']
    a = SERIALIZERS['sensor_msgs/msg/JointState'](w.joint_state(1, 'x', J, c['position'], c['velocity'], c['effort']))
    b = SERIALIZERS['sensor_msgs/msg/JointState'](w.joint_state(2, 'x', J[::-1], c['position'][::-1],
                                                                c['velocity'][::-1], c['effort'][::-1]))
    parts = [a, b, bytes.fromhex(cases['js_empty_effort']['hex']), bytes.fromhex(c['hex']), b]
    buf = b''.join(parts)
    D = np.cumsum([0] + [len(x) for x in parts[:-1]])
    st, pos, vel, eff, fr = decode_joint_states(np.frombuffer(buf, np.uint8), D, np.array([len(x) for x in parts]),
                                                tuple(J), frames=True)
    for k in (0, 1, 3, 4):
        assert np.array_equal(pos[k], c['position']) and np.array_equal(eff[k], c['effort']), k
    assert list(st) == [1, 2, cases['js_empty_effort']['stamp_ns'], c['stamp_ns'], 2] and fr[2] == ''
    assert np.all(np.isnan(eff[2])) and np.array_equal(vel[2], cases['js_empty_effort']['velocity'])
    p = cases['pose']
    raw = bytes.fromhex(p['hex'])
    st, xyz = decode_pose_stamped(np.frombuffer(raw, np.uint8), np.array([0]), np.array([len(raw)]))
    assert st[0] == p['stamp_ns'] and np.array_equal(xyz[0], p['xyz'])
