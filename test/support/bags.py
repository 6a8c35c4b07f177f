"""Reading a bag back for comparisons: every message decoded by rosbags, per topic."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path


def read_topics(bag) -> dict:
    """{topic: [(log time [ns], decoded message)]} of a bag, through rosbags' reader."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = defaultdict(list)
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for c, t, raw in r.messages():
            out[c.topic].append((t, r.deserialize(raw, c.msgtype)))
    return out


def differences(a: dict, b: dict, topics) -> list:
    """Where two read bags differ: per topic, the message counts, then the first message
    whose log time or decoded fields (repr: floats exactly) differ."""
    out = []
    for name in topics:
        ma, mb = a.get(name, []), b.get(name, [])
        if len(ma) != len(mb):
            out.append(f'{name}: {len(ma)} messages against {len(mb)}')
            continue
        for i, ((ta, xa), (tb, xb)) in enumerate(zip(ma, mb)):
            if ta != tb or repr(xa) != repr(xb):
                out.append(f'{name}: message {i} differs: {ta} {repr(xa)[:300]} | {tb} {repr(xb)[:300]}')
                break
    return out
