"""``BagWriter``: one rosbag2 directory (MCAP storage, metadata version 9), written crash-safe.

The writer closes the pending MCAP chunk at least every ``flush_interval_s`` and
flushes the file after every chunk, so a killed process loses at most that
much; a failed write (disk full, I/O error) is closed by ``salvage`` at the last
flushed chunk.  What either leaves, and how it is read back: the package
docstring (uesf_bringup.bags).
"""
from __future__ import annotations

import collections
import errno
import io
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from .format import BAG_VERSION, CUSTOM_DATA_FILE, TYPESTORE, BagError, QosSpec

# Close the pending MCAP chunk at least this often, so a killed recorder loses
# at most this much of low-rate topics (camera frames fill a chunk far sooner).
FLUSH_INTERVAL_S = 1.0
# Disk space a bag sets aside when it opens (a file of this size in the bag folder)
# and gives back just before it writes its summary, footer and metadata.yaml, so a
# bag on a disk that filled up still closes: the summary of a 1-chunk-per-second
# recording grows ~0.2 KiB a chunk, so this covers ~20 min of chunks, and cutting
# the failed chunk off frees more.  Best effort: skipped where the disk is too full.
RESERVE_FILE = ".space_reserve"
RESERVE_BYTES = 256 * 2**10
# Chunk compression choices.  zstd shrinks rendered 128x128 episodes ~25x
# (flat-shaded frames); noise-like real camera frames hardly compress.
COMPRESSIONS = ("none", "zstd")


@dataclass(frozen=True)
class _DurablePoint:
    """The writer's state at the last flush: where a salvage cuts the file back to."""

    offset: int                       # file size, on a record boundary
    n_chunks: int                     # chunk index records for the summary
    conn_counts: dict[int, int]       # rosbags Writer.counts (metadata.yaml)
    topic_counts: dict[str, int]
    min_ts: int
    max_ts: int


class BagWriter:
    """Writes one rosbag2 directory (MCAP, v9).  Not thread safe: one writer thread.

    >>> w = BagWriter("out/bag"); w.add_topic("/a", "std_msgs/msg/String", [QosSpec()])
    >>> w.write("/a", t_ns, raw_cdr); w.close()
    """

    def __init__(self, path: Path | str, custom_data: dict[str, str] | None = None,
                 flush_interval_s: float = FLUSH_INTERVAL_S, compression: str = "none"):
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"bag {self.path} exists already: choose another --out or remove it")
        if flush_interval_s <= 0:
            raise ValueError("flush_interval_s must be > 0")
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: use one of {COMPRESSIONS}")
        self.flush_interval_s = flush_interval_s
        self.custom_data: dict[str, str] = {}
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            # MCAP chunk compression (rosbag2 "storage" mode: metadata says no
            # bag-level compression; every MCAP reader decompresses chunks).
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._reserve = _reserve_space(self.path / RESERVE_FILE, RESERVE_BYTES)
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._last_fsync = self._last_flush
        self._n_chunks = 0
        self.closed = False
        self._durable: _DurablePoint | None = None
        self._writer.storage.bio.flush()      # the MCAP header: the first durable point
        self._commit()
        for k, v in (custom_data or {}).items():
            self.set_custom(k, v)

    @property
    def topics(self) -> list[str]:
        return list(self._connections)

    def set_custom(self, key: str, value) -> None:
        """Key/value in metadata.yaml custom_data (and the crash-safe sidecar)."""
        self.custom_data[str(key)] = str(value)
        tmp = self.path / (CUSTOM_DATA_FILE + ".tmp")
        tmp.write_text(json.dumps(self.custom_data, indent=1, sort_keys=True))
        tmp.replace(self.path / CUSTOM_DATA_FILE)

    def add_topic(self, topic: str, msgtype: str, qos: Iterable[QosSpec] = ()) -> None:
        if topic in self._connections:
            return
        if msgtype not in TYPESTORE.types:
            raise BagError(f"cannot record {topic}: type {msgtype!r} is not a ROS 2 Jazzy type "
                           "known to rosbags; leave it out with --topics")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=TYPESTORE,
            offered_qos_profiles=[q.to_rosbags() for q in qos])
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """append() then sync()."""
        self.append(topic, t_ns, data)
        self.sync()

    def append(self, topic: str, t_ns: int, data: bytes) -> None:
        """Add one message to the bag (in memory until the chunk is written)."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic} was not added to bag {self.path}")
        self._writer.write(conn, int(t_ns), data)
        self.counts[topic] += 1

    def sync(self) -> None:
        """Push a chunk rosbags closed to the disk; close the pending one when due."""
        storage = self._writer.storage
        # rosbags closes a chunk itself past 1 MiB: push it to the disk now.
        if len(storage.chunks) != self._n_chunks:
            self._n_chunks = len(storage.chunks)
            storage.bio.flush()
            self._commit()
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Close the pending chunk and flush when flush_interval_s has passed."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Write the pending chunk to disk (rosbags internals: McapWriter.close_chunk)."""
        storage = self._writer.storage
        if storage is None:
            return
        if storage.chunk.bio.tell():
            storage.close_chunk()
            self._n_chunks = len(storage.chunks)
        storage.bio.flush()
        self._commit()

    def _commit(self) -> None:
        """Record the file as flushed: everything up to here survives the process.

        Called only right after a successful flush, when the file ends on a
        record boundary (header, or a chunk and its message indexes).  fsync
        (power loss, not needed for a killed process) at most every
        flush_interval_s.
        """
        storage = self._writer.storage
        now = time.monotonic()
        self._last_flush = now
        if now - self._last_fsync >= self.flush_interval_s:
            os.fsync(storage.bio.fileno())
            self._last_fsync = now
        w = self._writer
        self._durable = _DurablePoint(storage.bio.tell(), len(storage.chunks), dict(w.counts),
                                      dict(self.counts), w.min_timestamp, w.max_timestamp)

    @property
    def durable_messages(self) -> int:
        """Messages in the part of the file already flushed (what a crash keeps)."""
        return sum(self._durable.topic_counts.values()) if self._durable else 0

    def salvage(self, reason: str) -> str:
        """Close the bag after a failed write, keeping everything flushed before it.

        Cuts the MCAP back to the last flushed record boundary (dropping the
        chunk being written when the failure came, which also frees its disk
        space), then writes summary, footer and metadata.yaml as close() does,
        so the bag opens with any MCAP reader.  Returns one line saying what it
        kept; if even the summary cannot be written, the file is left as a
        killed recorder leaves it (bag_recover reads it).
        """
        if self.closed:
            return f"bag {self.path} was already closed"
        self.closed = True
        try:
            self._release_reserve()
        except OSError:
            pass
        w, point = self._writer, self._durable
        storage = w.storage
        if storage is None:           # failed after the MCAP was finished
            return (f"bag {self.path}: the MCAP is complete ({sum(self.counts.values())} "
                    f"messages); metadata.yaml may be missing (bag_recover writes it)")
        mcap_path = storage.path
        lost = sum(self.counts.values()) - sum(point.topic_counts.values())
        try:
            # The buffered file may hold bytes of the failed chunk: drop them
            # unwritten by closing the raw file under the buffer.
            storage.bio.raw.close()
            try:
                storage.bio.close()
            except (OSError, ValueError):
                pass
            bio = open(mcap_path, "r+b")
            bio.truncate(point.offset)
            bio.seek(point.offset)
            storage.bio = bio
            del storage.chunks[point.n_chunks:]
            storage.chunk = type(storage.chunk)(2**63 - 1, 0, io.BytesIO(),
                                                collections.defaultdict(list))
            w.counts = dict(point.conn_counts)
            w.min_timestamp, w.max_timestamp = point.min_ts, point.max_ts
            self.counts = dict(point.topic_counts)
            self.custom_data["recorder_error"] = reason
            for k, v in self.custom_data.items():
                w.set_custom_data(k, v)
            w.close()
        except Exception as exc:  # the disk refuses even the summary
            try:
                w.abort()
            except Exception:
                pass
            return (f"bag {self.path} keeps {self.durable_messages} messages ({lost} lost) but "
                    f"could not be closed ({type(exc).__name__}: {exc}); recover it with "
                    f"`ros2 run uesf_bringup bag_recover {self.path} --out DIR` on a disk with space")
        try:
            self.set_custom("recorder_error", reason)     # the sidecar, if there is room
        except OSError:
            pass
        return (f"bag {self.path} closed with the {self.durable_messages} messages flushed "
                f"before the failure ({lost} written after the last flush lost)")

    def close(self) -> None:
        """Finish the MCAP (summary, footer) and write metadata.yaml."""
        if self.closed:
            return
        self._release_reserve()
        for k, v in self.custom_data.items():
            self._writer.set_custom_data(k, v)
        self._writer.close()
        self.closed = True

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            self._reserve.unlink(missing_ok=True)
            self._reserve = None


def _reserve_space(path: Path, size: int) -> Path | None:
    """Allocate `size` bytes of disk in a file at `path`; None (and no file) if the disk
    cannot give them."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError:
        return None
    try:
        try:
            os.posix_fallocate(fd, 0, size)
        except (AttributeError, OSError) as exc:
            if getattr(exc, "errno", None) == errno.ENOSPC:
                raise
            os.write(fd, bytes(size))      # no fallocate on this file system
        return path
    except OSError:
        path.unlink(missing_ok=True)
        return None
    finally:
        os.close(fd)
