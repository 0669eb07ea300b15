"""Streaming access to a bag: an index pass that keeps only stamps, then reads of single
messages by their position in their topic, again from the bag.

The index pass (``index_bag``) reads every message of the wanted topics once and keeps, for
the bulky topics (scans, images), the header stamp and the bag time of each message (parsed
from the first bytes of the serialized message: nothing else is decoded or kept); the small
messages (tf, odometry, CameraInfo) go to a callback. ``BagStreams.message(topic, k)`` then
reads message ``k`` of a topic: one open reader per topic, whose message generator is advanced
when reads come in order (the usual case: every scan, every N-th image) and restarted at the
message's bag time otherwise. Memory is therefore bounded by one message (one decompressed
chunk for ROS 1) per topic, whatever the length of the bag.
"""
from __future__ import annotations

import struct
import threading
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .recording import RecordingError

#: Reads at most this many messages ahead in a topic's generator before restarting it.
LOOKAHEAD = 8


def open_reader(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for unreadable bags
        raise RecordingError(path, f"cannot open bag: {exc}") from None
    return reader


def header_of(raw: bytes, is2: bool) -> tuple[float, str]:
    """(header stamp in s, frame_id) of a message whose first field is std_msgs/Header,
    read from its serialized bytes (ROS 1 or CDR); ValueError when they do not parse."""
    b = memoryview(raw)
    if is2:
        if len(b) < 16 or b[0] != 0:
            raise ValueError("not a CDR message")
        end = "<" if b[1] & 1 else ">"
        sec, nsec, n = struct.unpack_from(end + "iII", b, 4)
        off = 16
    else:
        _seq, sec, nsec, n = struct.unpack_from("<IIII", b, 0)
        off = 16
    if n > 4096 or off + n > len(b):
        raise ValueError("frame_id length out of range")
    frame = bytes(b[off: off + n]).split(b"\0", 1)[0].decode("utf-8", "replace")
    return float(sec) + 1e-9 * float(nsec), frame


@dataclass
class TopicIndex:
    """Header stamps (s) and bag times (ns) of one topic's messages, in bag order."""

    topic: str
    msgtype: str
    stamps: list = field(default_factory=list)
    bag_ns: list = field(default_factory=list)
    frame_id: str = ""

    def finish(self) -> None:
        self.stamps = np.asarray(self.stamps, np.float64)
        self.bag_ns = np.asarray(self.bag_ns, np.int64)

    def __len__(self) -> int:
        return len(self.stamps)


def index_bag(reader, bulky: dict[str, str], small: set[str], on_small) -> dict[str, TopicIndex]:
    """One pass over the bag: TopicIndex per bulky topic ({topic: msgtype}); every message of
    the ``small`` topics is deserialized and given to ``on_small(topic, msgtype, msg)``."""
    index = {t: TopicIndex(t, mt) for t, mt in bulky.items()}
    wanted = [c for c in reader.connections if c.topic in bulky or c.topic in small]
    is2 = reader.is2
    for conn, ns, raw in reader.messages(connections=wanted):
        ix = index.get(conn.topic)
        if ix is None:
            on_small(conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype))
            continue
        try:
            st, frame = header_of(raw, is2)
        except (ValueError, struct.error):
            msg = reader.deserialize(raw, conn.msgtype)
            s = msg.header.stamp
            st, frame = float(s.sec) + 1e-9 * float(s.nanosec), msg.header.frame_id
        if not ix.stamps:
            ix.frame_id = frame
        ix.stamps.append(st)
        ix.bag_ns.append(ns)
    for ix in index.values():
        ix.finish()
    return index


class BagStreams:
    """Reads message ``k`` of a topic (see the module notes); thread-safe."""

    def __init__(self, path: Path, index: dict[str, TopicIndex]):
        self.path = path
        self.index = index
        self._readers: dict[str, object] = {}
        self._cursors: dict[str, list] = {}
        self._lock = threading.Lock()
        self.restarts = 0  # generator (re)starts: a measure of how sequential the reads were
        weakref.finalize(self, BagStreams._close_all, self._readers)

    @staticmethod
    def _close_all(readers: dict) -> None:
        for r in readers.values():
            try:
                r.close()
            except Exception:  # closing at exit: nothing useful to report
                pass
        readers.clear()

    def close(self) -> None:
        with self._lock:
            self._cursors.clear()
            BagStreams._close_all(self._readers)

    def message(self, topic: str, k: int):
        ix = self.index[topic]
        with self._lock:
            reader = self._readers.get(topic)
            if reader is None:
                reader = self._readers[topic] = open_reader(self.path)
            cur = self._cursors.get(topic)
            if cur is None or not cur[1] <= k <= cur[1] + LOOKAHEAD:
                if cur is not None:
                    cur[0].close()
                ns = int(ix.bag_ns[k])
                conns = [c for c in reader.connections if c.topic == topic]
                cur = [reader.messages(connections=conns, start=ns),
                       int(np.searchsorted(ix.bag_ns, ns))]
                self.restarts += 1
            gen, pos = cur
            try:
                while True:
                    conn, _, raw = next(gen)
                    if pos == k:
                        break
                    pos += 1
            except StopIteration:
                self._cursors.pop(topic, None)
                raise RecordingError(f"{self.path}:{topic}", f"message {k} not found "
                                     "(the bag changed since it was opened?)") from None
            self._cursors[topic] = [gen, k + 1]
            return reader.deserialize(raw, conn.msgtype)
