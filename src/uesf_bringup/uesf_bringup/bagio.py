"""rosbag2 (MCAP storage, metadata version 9) writing, reading and recovery.

Plain Python, no rclpy: the recorder hands in raw CDR bytes exactly as they came
off DDS (``raw=True`` subscriptions); rclpy's ``serialize_message`` and rosbags'
CDR serialiser produce the same encoding (CDR little endian, encapsulation
header ``00 01 00 00``; the two differ only in the contents of alignment
padding bytes), so no per-field conversion is needed and any rosbag2 / MCAP
tool reads what we write.  Decoding for analysis uses rosbags' ROS 2 Jazzy
typestore.

Crash safety (what a SIGKILL leaves):
- rosbags' MCAP writer collects messages in an in-memory chunk and writes a
  chunk record (with its message indexes) to the file when the chunk passes
  ~1 MiB.  ``BagWriter`` additionally closes the pending chunk every
  ``flush_interval_s`` and flushes the file after every chunk, so at most that
  much (or one chunk) is lost, plus what BagSink still had queued.
- A killed bag directory holds ``<name>.mcap`` without summary section and
  footer, and no ``metadata.yaml`` (rosbags writes it on close), plus our
  sidecar ``custom_data.json``.  ``recover_bag`` streams the file with the
  mcap library's sequential (non-seeking) reader, chunk by chunk (a damaged
  chunk is skipped), stops cleanly at the first record it cannot frame and
  rewrites a valid MCAP and metadata.yaml.

Write failures (disk full, I/O error): ``BagWriter.salvage`` cuts the file
back to the last flushed chunk and closes it there, using disk space the bag
set aside when it opened (RESERVE_FILE), so the bag still opens.
"""
from __future__ import annotations

import collections
import errno
import io
import json
import os
import shutil
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .topics import LATCHED_DEPTH, RELIABLE_DEPTH, SENSOR_DEPTH

# ROS 2 Jazzy message definitions: type hashes for metadata.yaml and decoding.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
# rosbag2 metadata version written (the Jazzy default; spec: version 9).
BAG_VERSION = 9
# Close the pending MCAP chunk at least this often, so a killed recorder loses
# at most this much of low-rate topics (camera frames fill a chunk far sooner).
FLUSH_INTERVAL_S = 1.0
# Sidecar written when a bag opens, so a killed bag keeps its custom data.
CUSTOM_DATA_FILE = "custom_data.json"
# Disk space a bag sets aside when it opens (a file of this size in the bag folder)
# and gives back just before it writes its summary, footer and metadata.yaml, so a
# bag on a disk that filled up still closes: the summary of a 1-chunk-per-second
# recording grows ~0.2 KiB a chunk, so this covers ~20 min of chunks, and cutting
# the failed chunk off frees more.  Best effort: skipped where the disk is too full.
RESERVE_FILE = ".space_reserve"
RESERVE_BYTES = 256 * 2**10
METADATA_FILE = "metadata.yaml"
# Chunk compression choices.  zstd shrinks rendered 128x128 episodes ~25x
# (flat-shaded frames); noise-like real camera frames hardly compress.
COMPRESSIONS = ("none", "zstd")
# "Unspecified" QoS durations (rmw: 0 = the implementation default, infinite).
_NO_DURATION = QosTime(0, 0)


class BagError(Exception):
    """A bag cannot be opened, read or written: the message is one line with the fix."""


@dataclass(frozen=True)
class QosSpec:
    """The parts of a QoS profile that decide compatibility and replay."""

    reliability: str = "reliable"        # 'reliable' | 'best_effort'
    durability: str = "volatile"         # 'volatile' | 'transient_local'
    depth: int = RELIABLE_DEPTH

    def __post_init__(self):
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"reliability {self.reliability!r}: use 'reliable' or 'best_effort'")
        if self.durability not in ("volatile", "transient_local"):
            raise ValueError(f"durability {self.durability!r}: use 'volatile' or 'transient_local'")
        if self.depth < 1:
            raise ValueError(f"QoS depth {self.depth} must be >= 1")

    @classmethod
    def for_class(cls, qos_class: str) -> "QosSpec":
        """The default profile of a topics.QOS_CLASSES entry."""
        if qos_class == "sensor":
            return cls("best_effort", "volatile", SENSOR_DEPTH)
        if qos_class == "latched":
            return cls("reliable", "transient_local", LATCHED_DEPTH)
        if qos_class == "reliable":
            return cls("reliable", "volatile", RELIABLE_DEPTH)
        raise ValueError(f"unknown QoS class {qos_class!r}")

    def to_rosbags(self) -> Qos:
        return Qos(
            history=QosHistory.KEEP_LAST, depth=self.depth,
            reliability=QosReliability[self.reliability.upper()],
            durability=QosDurability[self.durability.upper()],
            deadline=_NO_DURATION, lifespan=_NO_DURATION,
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=_NO_DURATION,
            avoid_ros_namespace_conventions=False)

    @classmethod
    def from_rosbags(cls, qos: Qos) -> "QosSpec":
        rel = "best_effort" if qos.reliability == QosReliability.BEST_EFFORT else "reliable"
        dur = ("transient_local" if qos.durability == QosDurability.TRANSIENT_LOCAL
               else "volatile")
        return cls(rel, dur, max(1, int(qos.depth or 1)))

    @classmethod
    def from_dict(cls, d: dict) -> "QosSpec":
        """From one entry of metadata v9 ``offered_qos_profiles``."""
        rel = "best_effort" if str(d.get("reliability", "")).lower() == "best_effort" else "reliable"
        dur = ("transient_local" if str(d.get("durability", "")).lower() == "transient_local"
               else "volatile")
        return cls(rel, dur, max(1, int(d.get("depth") or 1)))


@dataclass
class BagMessage:
    """One stored message: raw CDR bytes and its receive time [ns]."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes

    def decode(self):
        """The message as a rosbags object (fields as in the .msg)."""
        return decode(self.msgtype, self.data, self.topic)


def decode(msgtype: str, data: bytes, topic: str = "?"):
    if msgtype not in TYPESTORE.types:
        raise BagError(f"cannot decode type {msgtype!r} on {topic}: not a ROS 2 Jazzy type "
                       "known to rosbags' typestore; leave the topic out with --topics")
    try:
        return TYPESTORE.deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises assorted struct/index errors
        raise BagError(f"message on {topic} does not decode as {msgtype} "
                       f"({type(exc).__name__}: {exc}); the bag is corrupt") from None


# The files that make a checkpoint (uesf_policy_node.model.checkpoint: CONFIG_FILE, WEIGHTS_FILE,
# TOKENIZER_FILE; named here so that recording never imports torch).  Anything else in
# the directory (a model card, training logs, resume state) does not change the model.
CHECKPOINT_FILES = ("config.json", "model.safetensors", "tokenizer.json")


def checkpoint_hash(checkpoint_dir: Path | str) -> str:
    """sha256 over a checkpoint's model files (CHECKPOINT_FILES: names + contents), hex.

    Stored in each recorded bag (custom_data 'checkpoint_sha256') so a replay
    check knows whether it runs against the checkpoint that recorded the bag.
    """
    import hashlib
    root = Path(checkpoint_dir)
    h = hashlib.sha256()
    for name in CHECKPOINT_FILES:
        f = root / name
        if not f.is_file():
            continue
        h.update(name.encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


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


def _mcap_files(path: Path) -> list[Path]:
    return sorted(p for p in path.glob("*.mcap"))


class BagReader:
    """Read a rosbag2 directory (rosbags' reader), with one-line errors."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist: give a rosbag2 directory "
                           "(the folder holding metadata.yaml)")
        if self.path.is_file():
            if self.path.name == METADATA_FILE or self.path.suffix == ".mcap":
                self.path = self.path.parent
            else:
                raise BagError(f"{self.path} is not a rosbag2 directory: give the folder that "
                               "holds metadata.yaml and the .mcap file")
        if not (self.path / METADATA_FILE).exists():
            if _mcap_files(self.path):
                raise BagError(
                    f"bag {self.path} has no {METADATA_FILE}: it was not closed (recorder killed?); "
                    f"recover it with `ros2 run uesf_bringup bag_recover {self.path}`")
            raise BagError(f"{self.path} is not a rosbag2 directory (no {METADATA_FILE}, no .mcap)")
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:
            raise BagError(
                f"bag {self.path} is truncated or corrupt ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0] if str(exc) else ''}); try "
                f"`ros2 run uesf_bringup bag_recover {self.path}`") from None
        self.topics: dict[str, str] = {}
        self.qos: dict[str, list[QosSpec]] = {}
        self.counts: dict[str, int] = {}
        for c in self._reader.connections:
            self.topics[c.topic] = c.msgtype
            profiles = getattr(c.ext, "offered_qos_profiles", []) or []
            self.qos[c.topic] = [QosSpec.from_rosbags(q) for q in profiles if isinstance(q, Qos)]
            self.counts[c.topic] = self.counts.get(c.topic, 0) + c.msgcount

    @property
    def custom_data(self) -> dict[str, str]:
        meta = getattr(self._reader.storage, "metadata", None)  # rosbags DirectoryReader
        return dict(getattr(meta, "custom", None) or {})

    @property
    def start_ns(self) -> int:
        return self._reader.start_time

    @property
    def duration_ns(self) -> int:
        return max(0, self._reader.end_time - self._reader.start_time)

    @property
    def message_count(self) -> int:
        return self._reader.message_count

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages in receive-time order (ties: file order)."""
        conns = self._reader.connections
        if topics is not None:
            wanted = set(topics)
            conns = [c for c in conns if c.topic in wanted]
        if not conns:
            return
        try:
            for conn, t_ns, data in self._reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, t_ns, bytes(data))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"bag {self.path} is truncated or corrupt while reading "
                           f"({type(exc).__name__}: {exc}); try "
                           f"`ros2 run uesf_bringup bag_recover {self.path}`") from None

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------- recovery
# Suffix of the damaged original kept beside an in-place recovery, and of the
# scratch bag an in-place recovery is written to before it is swapped in.
DAMAGED_SUFFIX = ".damaged"
SCRATCH_SUFFIX = ".recovering"


@dataclass
class RecoverReport:
    """What bag_recover found in a damaged MCAP file."""

    source: Path
    output: Path
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    had_footer: bool = False
    stopped_at: str = ""     # why reading stopped early ('' = clean end of file)
    chunks: int = 0          # chunks read
    skipped_chunks: list[str] = field(default_factory=list)   # 'offset N: why' per bad chunk

    def summary(self) -> str:
        state = "complete" if self.had_footer else f"truncated ({self.stopped_at})"
        if self.had_footer and self.stopped_at:
            state = f"complete, then {self.stopped_at}"
        skipped = (f"; {len(self.skipped_chunks)} of {self.chunks} chunks damaged and skipped "
                   f"({'; '.join(self.skipped_chunks[:3])})" if self.skipped_chunks else "")
        tops = ", ".join(f"{t}: {n}" for t, n in sorted(self.topics.items()))
        return (f"recovered {self.messages} messages from {self.source} [{state}] into "
                f"{self.output}{skipped}; {tops}")


def _qos_from_channel_metadata(meta: dict[str, str]) -> list[QosSpec]:
    text = meta.get("offered_qos_profiles", "")
    if not text:
        return []
    try:
        profiles = yaml.safe_load(text) or []
    except yaml.YAMLError:
        return []
    return [QosSpec.from_dict(p) for p in profiles if isinstance(p, dict)]


def _mcap_records(mcap_file: Path, report: RecoverReport | None = None):
    """Every record of an MCAP file in order, chunks opened one at a time.

    A chunk that does not decompress or parse (damaged zstd data, a bad CRC,
    garbage inside) is skipped and noted in ``report``; reading goes on with
    the next record, since its length field still says where that starts.
    Reading stops at the first record that cannot be framed (truncated file,
    damaged length), noted in ``report.stopped_at``.
    """
    from mcap.exceptions import McapError
    from mcap.records import Chunk, Footer
    from mcap.stream_reader import StreamReader, breakup_chunk
    from zstandard import ZstdError

    with open(mcap_file, "rb") as fh:
        # Records larger than the file are damage, not data: never allocate for them.
        limit = max(1, mcap_file.stat().st_size)
        reader = StreamReader(fh, emit_chunks=True, record_size_limit=limit)
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    if report is not None:
                        report.chunks += 1
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except (ZstdError, McapError, struct.error, EOFError, ValueError,
                            UnicodeDecodeError, MemoryError) as exc:
                        if report is not None:
                            report.skipped_chunks.append(
                                f"chunk at {rec.message_start_time} ns: {type(exc).__name__}")
                        continue
                    yield from inner
                else:
                    if isinstance(rec, Footer) and report is not None:
                        report.had_footer = True
                    yield rec
        except (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError,
                MemoryError) as exc:
            if report is not None:
                report.stopped_at = f"{type(exc).__name__} {exc}".strip()[:200]


def _find_source(src: Path) -> tuple[Path, Path]:
    """(bag directory, MCAP file to read).

    In a directory: <name>.mcap, or where an in-place recovery was interrupted
    between its two renames, the kept original <name>.mcap.damaged.
    """
    if not src.exists():
        raise BagError(f"{src} does not exist: give a bag directory or its .mcap file")
    if src.is_file():
        return src.parent, src
    files = _mcap_files(src) or sorted(src.glob(f"*.mcap{DAMAGED_SUFFIX}"))
    if not files:
        raise BagError(f"{src} holds no .mcap file: nothing to recover")
    if len(files) > 1:
        raise BagError(f"{src} holds {len(files)} .mcap files: give one of them")
    return src, files[0]


def _read_sidecar(bag_dir: Path) -> dict[str, str]:
    try:
        data = json.loads((bag_dir / CUSTOM_DATA_FILE).read_text())
        return {str(k): str(v) for k, v in data.items()}
    except (OSError, json.JSONDecodeError, AttributeError, UnicodeDecodeError):
        return {}


def recover_bag(src: Path | str, dst: Path | str | None = None) -> RecoverReport:
    """Rewrite a (possibly killed or damaged) bag's MCAP as a valid, closed rosbag2 bag.

    src: a bag directory (or its .mcap).  dst: the new bag directory; None =
    in place: the original is kept beside the result as <name>.mcap.damaged.
    Never deletes the input, nor the output of a recovery that stops half-way
    (what it wrote is closed as a bag and the error names it).  An in-place
    recovery interrupted at any point can be rerun: every step is an atomic
    rename, the rerun reads whichever of <name>.mcap / <name>.mcap.damaged is
    there (both hold the same messages), and it replaces only its own scratch
    bag <dir>.recovering.
    """
    from mcap.records import Channel, Message, Schema

    src = Path(src)
    bag_dir, mcap_file = _find_source(src)
    in_place = dst is None
    if in_place:
        out = bag_dir.with_name(bag_dir.name + SCRATCH_SUFFIX)
        if out.exists():
            shutil.rmtree(out)        # our own scratch of an interrupted run; the input is intact
    else:
        out = Path(dst)
        if out.exists():
            raise BagError(f"output {out} exists already: remove it or choose another")

    # Schemas and channels wherever they are (chunks, or the summary of a closed file),
    # so a damaged first chunk does not lose the topics it defined.
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    scan = RecoverReport(source=mcap_file, output=out)
    seen: set[int] = set()            # channel ids of the messages found
    for rec in _mcap_records(mcap_file, scan):
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            channels.setdefault(rec.id, rec)
        elif isinstance(rec, Message):
            seen.add(rec.channel_id)
    # Nothing readable (not an MCAP file, its header damaged, no message left): refuse
    # before anything is written, rather than leave an empty bag that looks recovered.
    if not any(c in channels and channels[c].schema_id in schemas for c in seen):
        why = scan.stopped_at or (f"{len(scan.skipped_chunks)} of {scan.chunks} chunks damaged"
                                  if scan.skipped_chunks else "it holds no message")
        raise BagError(f"no message can be read from {mcap_file} ({why}): nothing to recover; "
                       "the input is untouched")

    custom = _read_sidecar(bag_dir)
    custom["recovered_from"] = mcap_file.name
    report = RecoverReport(source=mcap_file, output=bag_dir if in_place else out)
    writer = BagWriter(out)
    try:
        for rec in _mcap_records(mcap_file, report):
            if not isinstance(rec, Message):
                continue
            ch = channels.get(rec.channel_id)
            if ch is None or ch.schema_id not in schemas:
                continue
            if ch.topic not in writer.counts:
                writer.add_topic(ch.topic, schemas[ch.schema_id].name,
                                 _qos_from_channel_metadata(ch.metadata))
            writer.write(ch.topic, rec.log_time, rec.data)
            report.messages += 1
        if not report.had_footer and not report.stopped_at:
            report.stopped_at = "end of file before footer"
        for k, v in custom.items():
            writer.set_custom(k, v)
        writer.close()
    except BaseException as exc:
        note = writer.salvage(f"recovery stopped: {type(exc).__name__}: {exc}")
        if isinstance(exc, Exception):
            raise BagError(f"recovery of {mcap_file} stopped ({type(exc).__name__}: {exc}); "
                           f"the input is untouched; {note}") from None
        raise
    report.topics = dict(writer.counts)
    if in_place:
        _swap_in(bag_dir, mcap_file, out)
    return report


def _swap_in(bag_dir: Path, mcap_file: Path, scratch: Path) -> None:
    """Put a recovered scratch bag in place of the damaged one; each step atomic, rerunnable.

    The first original stays as <name>.mcap.damaged for good: a later
    recovery of the same bag replaces only the (derived) <name>.mcap.
    """
    name = mcap_file.name
    if name.endswith(DAMAGED_SUFFIX):
        name = name[:-len(DAMAGED_SUFFIX)]
    damaged = bag_dir / (name + DAMAGED_SUFFIX)
    if not damaged.exists():
        mcap_file.replace(damaged)                 # the original, kept
    new_mcap = scratch / f"{scratch.name}.mcap"
    # metadata.yaml names the file: keep the bag's own name for it.
    text = (scratch / METADATA_FILE).read_text().replace(new_mcap.name, name)
    new_mcap.replace(bag_dir / name)
    tmp = bag_dir / (METADATA_FILE + ".tmp")
    tmp.write_text(text)
    tmp.replace(bag_dir / METADATA_FILE)
    (scratch / CUSTOM_DATA_FILE).replace(bag_dir / CUSTOM_DATA_FILE)
    (bag_dir / RESERVE_FILE).unlink(missing_ok=True)   # disk the killed writer set aside
    shutil.rmtree(scratch)            # holds nothing but what it was written for


# ------------------------------------------------------------ threaded recorder
# Bytes the recorder may hold in memory before it drops: ~9 s of 640x480 rgb8
# at 30 Hz (921,600 B a frame), far more than a disk write stall should need.
DEFAULT_QUEUE_BYTES = 256 * 2**20
# The writer thread takes queued messages in batches of about this many bytes
# (one MCAP chunk) per lock, so a backlog drains chunk by chunk.
DRAIN_BATCH_BYTES = 2**20
# close(): wall seconds to drain the queue before the rest is dropped, then
# seconds more for the writer to finish the bag (summary, metadata.yaml).
# Together below procs.STOP_TIMEOUT_S (15 s, SIGINT to SIGKILL), so a healthy recorder is never killed.
CLOSE_DRAIN_S = 8.0
CLOSE_FINISH_S = 4.0
# Prefix of the per-episode bag directories when splitting on episodes.
EPISODE_BAG_PREFIX = "episode_"


def episode_event(data: bytes) -> dict | None:
    """The JSON dict of a raw /uesf/episode std_msgs/String message, or None."""
    try:
        text = TYPESTORE.deserialize_cdr(data, "std_msgs/msg/String").data
        event = json.loads(text)
    except Exception:  # a malformed event is recorded, never acted on
        return None
    return event if isinstance(event, dict) else None


@dataclass
class SinkStats:
    received: int = 0
    written: int = 0          # in the bags as closed
    dropped: int = 0          # never written: queue full, after a failure, or left at close
    lost: int = 0             # handed to the writer but cut off by a failed write
    max_queued_bytes: int = 0  # high-water mark of the queue (what a SIGKILL could lose)
    bags: list[str] = field(default_factory=list)
    error: str = ""           # the writer failure, '' when none
    close_note: str = ""      # what close() did

    def line(self) -> str:
        text = (f"{len(self.bags)} bag(s) {self.bags}: {self.written} messages written, "
                f"{self.dropped} dropped, {self.lost} lost in the failed write; queue peak "
                f"{self.max_queued_bytes / 2**20:.1f} MiB; {self.close_note}")
        return text + (f"; writer failed: {self.error}" if self.error else "")


class BagSink:
    """Records raw messages into rosbag2 bags from a background thread.

    ``put`` never blocks the caller (a DDS callback): it appends to a queue
    bounded in bytes and counts a drop when the queue is full or the writer has
    failed (then it returns False).  The writer thread drains the queue in
    batches of DRAIN_BATCH_BYTES into a BagWriter.  A write error (disk full,
    I/O error) is reported once through ``on_error`` when it happens; the bag
    is then closed with everything flushed before the error (BagWriter.salvage)
    and every later message is counted as dropped.  With split_on_episode,
    ``out`` is a folder of bags episode_000, episode_001, ...: after the
    /uesf/episode "end" event the bag stays open for the episode's tail (the
    policy's last, zero command) until the next episode announces itself - its
    instruction (the bridge publishes it first) or its "start" event - which
    opens the next bag.  Without it, ``out`` is the bag.

    What a SIGKILL of the process loses: the messages still queued (at most
    max_queue_bytes; ``stats.max_queued_bytes`` is the run's peak) plus the
    pending chunk (at most flush_interval_s of messages or one 1 MiB chunk).
    """

    def __init__(self, out: Path | str, *, split_on_episode: bool = False,
                 episode_topic: str = "/uesf/episode",
                 instruction_topic: str = "/uesf/instruction",
                 custom_data: dict[str, str] | None = None,
                 max_queue_bytes: int = DEFAULT_QUEUE_BYTES,
                 flush_interval_s: float = FLUSH_INTERVAL_S, compression: str = "none",
                 on_error=None):
        import threading
        if max_queue_bytes < 2**20:
            raise ValueError(f"max_queue_bytes={max_queue_bytes}: give at least 1 MiB")
        self.out = Path(out)
        if self.out.exists() and (not split_on_episode or any(self.out.iterdir())):
            raise BagError(f"output {self.out} exists already: choose another --out or remove it")
        self.split = split_on_episode
        self.episode_topic = episode_topic
        self.instruction_topic = instruction_topic
        self._ended = False           # the open bag has seen its episode's end event
        self.custom_data = dict(custom_data or {})
        self.max_queue_bytes = max_queue_bytes
        self.flush_interval_s = flush_interval_s
        if compression not in COMPRESSIONS:
            raise BagError(f"compression {compression!r}: use one of {', '.join(COMPRESSIONS)}")
        self.compression = compression
        self.on_error = on_error or (lambda line: print(f"[bag writer] {line}", flush=True))
        self.stats = SinkStats()
        self._topics: dict[str, tuple[str, list[QosSpec]]] = {}
        self._queue: collections.deque = collections.deque()
        self._queued_bytes = 0
        self._cv = threading.Condition()
        self._closing = False
        self._abandon = False         # close() ran out of time: drop the rest of the queue
        self._failed = False          # the writer hit an error: accept nothing more
        self._writer: BagWriter | None = None
        self._episode_ids: list[str] = []
        self._handed = 0              # messages given to the open writer (or to opening one)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()

    # --- producer side (any thread) ---------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos: list[QosSpec]) -> None:
        with self._cv:
            self._queue.append(("topic", topic, msgtype, list(qos)))
            self._cv.notify()

    def put(self, topic: str, t_ns: int, data: bytes) -> bool:
        """Queue one message; False (and a counted drop) when the queue is full,
        the sink is closing or the writer has failed."""
        with self._cv:
            self.stats.received += 1
            if (self._failed or self._closing
                    or self._queued_bytes + len(data) > self.max_queue_bytes):
                self.stats.dropped += 1
                return False
            self._queue.append(("msg", topic, t_ns, data))
            self._queued_bytes += len(data)
            self.stats.max_queued_bytes = max(self.stats.max_queued_bytes, self._queued_bytes)
            self._cv.notify()
        return True

    def close(self, drain_s: float = CLOSE_DRAIN_S, finish_s: float = CLOSE_FINISH_S) -> SinkStats:
        """Write what is queued (for at most drain_s, the rest is dropped), close the bag(s).

        Returns the stats; ``stats.close_note`` says what happened and
        ``stats.error`` holds a writer failure.  Idempotent.
        """
        t0 = time.monotonic()
        with self._cv:
            self._closing = True
            queued = sum(1 for item in self._queue if item[0] == "msg")
            self._cv.notify()
        self._thread.join(drain_s)
        if self._thread.is_alive():
            with self._cv:
                self._abandon = True
                self._cv.notify()
            self._thread.join(finish_s)
        took = time.monotonic() - t0
        if self._thread.is_alive():
            self.stats.close_note = (
                f"the writer did not finish within {drain_s + finish_s:.0f} s (stuck in a "
                f"write?): the last bag is not closed; recover it with bag_recover")
            if not self.stats.error:
                self.stats.error = "writer thread still busy at exit"
        elif self._abandon:
            self.stats.close_note = (f"queue not drained within {drain_s:.0f} s: the rest "
                                     f"was dropped; closed in {took:.1f} s")
        else:
            self.stats.close_note = f"drained {queued} queued messages and closed in {took:.1f} s"
        return self.stats

    @property
    def error(self) -> BaseException | None:
        return self._error

    @property
    def failed(self) -> bool:
        return self._failed

    # --- writer thread -----------------------------------------------------
    def _bag_path(self) -> Path:
        if not self.split:
            return self.out
        self.out.mkdir(parents=True, exist_ok=True)
        return self.out / f"{EPISODE_BAG_PREFIX}{len(self.stats.bags):03d}"

    def _open(self) -> BagWriter:
        w = BagWriter(self._bag_path(), self.custom_data, self.flush_interval_s,
                      self.compression)
        for topic, (msgtype, qos) in self._topics.items():
            w.add_topic(topic, msgtype, qos)
        self.stats.bags.append(str(w.path))
        self._episode_ids = []
        self._handed = 0
        return w

    def _close_bag(self) -> None:
        if self._writer is None:
            return
        w = self._writer
        w.set_custom("recorder_dropped", self.stats.dropped)
        if self._episode_ids:
            w.set_custom("episode_ids", ",".join(self._episode_ids))
        w.close()
        self._writer = None
        self.stats.written += sum(w.counts.values())

    def _handle(self, item) -> None:
        if item[0] == "topic":
            _, topic, msgtype, qos = item
            self._topics[topic] = (msgtype, qos)
            if self._writer is not None:
                self._writer.add_topic(topic, msgtype, qos)
            return
        _, topic, t_ns, data = item
        event = (episode_event(data) or {}) if topic == self.episode_topic else {}
        if self.split and self._ended and (
                topic == self.instruction_topic or event.get("event") == "start"):
            self._close_bag()             # the next episode begins
        if self._writer is None:
            self._handed = 1              # a failed _open drops this message
            self._writer = self._open()
            self._ended = False
            self._handed = 0
        self._handed += 1
        self._writer.append(topic, t_ns, data)
        if event.get("event") == "start" and event.get("episode_id"):
            self._episode_ids.append(str(event["episode_id"]))
            self._writer.set_custom("episode_id", str(event["episode_id"]))
        elif event.get("event") == "end":
            self._ended = True
        self._writer.sync()

    def _take(self) -> list | None:
        """The next batch of queue items (about DRAIN_BATCH_BYTES), or None when done."""
        with self._cv:
            while not self._queue and not self._closing:
                self._cv.wait(timeout=self.flush_interval_s)
                if not self._queue and self._writer is not None:
                    return []             # idle: let the caller flush a due chunk
            if self._abandon or (not self._queue and self._closing):
                return None
            batch, size = [], 0
            while self._queue and size < DRAIN_BATCH_BYTES:
                item = self._queue.popleft()
                if item[0] == "msg":
                    self._queued_bytes -= len(item[3])
                    size += len(item[3])
                batch.append(item)
            return batch

    def _drop_queue(self) -> None:
        with self._cv:
            self.stats.dropped += sum(1 for item in self._queue if item[0] == "msg")
            self._queue.clear()
            self._queued_bytes = 0

    def _fail(self, exc: BaseException) -> None:
        """A write failed: stop accepting, close the bag with what is on disk, say so now."""
        with self._cv:
            self._failed = True
        self._error = exc
        self.stats.error = f"{type(exc).__name__}: {exc}"
        self._drop_queue()
        note = ""
        w, self._writer = self._writer, None
        if w is not None:
            accepted = sum(w.counts.values())
            self.stats.dropped += self._handed - accepted    # the message being appended
            self.stats.lost += accepted - w.durable_messages
            self.stats.written += w.durable_messages
            note = w.salvage(self.stats.error)
        else:
            self.stats.dropped += self._handed
        self.on_error(f"bag writer failed ({self.stats.error}); every later message is "
                      f"dropped; {note or 'no bag was open'}")

    def _run(self) -> None:
        batch: list = []
        done = 0                          # items of the batch handled
        try:
            while True:
                batch, done = self._take(), 0
                if batch is None:
                    break
                if not batch:
                    self._writer.flush_if_due()
                for item in batch:
                    done += 1             # from here on, _fail accounts for it
                    self._handle(item)
            self._drop_queue()            # what close() gave up on (abandon)
            self._close_bag()
        except Exception as exc:
            # The rest of the batch was never handed to the writer.
            self.stats.dropped += sum(1 for item in (batch or [])[done:] if item[0] == "msg")
            self._fail(exc)
