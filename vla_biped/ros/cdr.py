"""Walking CDR messages (XCDR1, little endian as ROS 2 writes it): the encapsulation check,
alignment, and the field layout of a ``sensor_msgs/JointState``.  One walker for the nodes'
raw decoders (:mod:`vla_biped.nodes.wire`) and the bag reader (:mod:`vla_biped.analysis.cdr`).

Offsets are absolute in the message; the CDR body, and so its alignment, starts after the
4-byte encapsulation header.  Padding bytes are never read: writers differ in what they
leave there (rclpy / Fast-CDR leaves whatever the buffer held).
"""

from __future__ import annotations

import struct
from typing import List, Tuple

from . import MessageError

_U32 = struct.Struct('<I').unpack_from
_LE_HEADERS = (b'\x00\x01', b'\x00\x03')        # CDR_LE, PL_CDR_LE


class CdrError(MessageError, ValueError):
    """A message does not decode (message says why)."""


def check_encapsulation(data) -> None:
    if bytes(data[:2]) not in _LE_HEADERS:
        raise CdrError(f'CDR encapsulation {bytes(data[:2]).hex()} is not little-endian CDR')


def align(p: int, a: int) -> int:
    """Absolute data offset ``p`` aligned to ``a`` (the CDR body starts at 4)."""
    return p + ((-(p - 4)) % a)


def need(data, end: int, what: str) -> None:
    if end > len(data):
        raise CdrError(f'{what} runs past the end of the message ({end} > {len(data)} bytes)')


def js_layout(data) -> Tuple[List[str], List[Tuple[int, int, int]], List[Tuple[int, int]]]:
    """The fields of one CDR JointState, walked: its names, ``[(count offset, data offset,
    count)]`` of position / velocity / effort, and the byte regions that define the layout
    (frame id length, names count, each name's length and bytes, the array counts), without
    the padding between them.  Bytes after the effort array are allowed."""
    check_encapsulation(data)
    need(data, 16, 'the header')
    flen, = _U32(data, 12)
    need(data, 16 + flen, 'the frame id')
    regions = [(12, 4)]
    p = align(16 + flen, 4)
    need(data, p + 4, 'the name count')
    n, = _U32(data, p)
    regions.append((p, 4))
    p += 4
    names = []
    for _ in range(n):
        p = align(p, 4)
        need(data, p + 4, 'a name')
        ln, = _U32(data, p)
        need(data, p + 4 + ln, 'a name')
        if ln < 1 or data[p + 4 + ln - 1] != 0:
            raise CdrError(f'a joint name at byte {p} is not a NUL-terminated string')
        names.append(bytes(data[p + 4:p + 4 + ln - 1]).decode('utf-8'))
        regions.append((p, 4 + ln))
        p += 4 + ln
    arrays = []
    for what in ('position', 'velocity', 'effort'):
        p = align(p, 4)
        need(data, p + 4, f'the {what} count')
        c, = _U32(data, p)
        regions.append((p, 4))
        cp = p
        p += 4
        if c:
            p = align(p, 8)
        need(data, p + 8 * c, f'the {what} array')
        arrays.append((cp, p, c))
        p += 8 * c
    return names, arrays, regions


def frame_id(data) -> str:
    """The header's frame id of a CDR message whose first field is a std_msgs/Header."""
    flen, = _U32(data, 12)
    return bytes(data[16:16 + max(flen - 1, 0)]).decode('utf-8', 'replace')


__all__ = ['CdrError', 'check_encapsulation', 'align', 'need', 'js_layout', 'frame_id']
