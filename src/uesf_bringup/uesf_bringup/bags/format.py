"""What a bag is: the Jazzy typestore, a bag directory's files, QoS, stored messages, decoding.

The recorder hands in raw CDR bytes exactly as they came off DDS (``raw=True``
subscriptions); rclpy's ``serialize_message`` and rosbags' CDR serialiser
produce the same encoding (CDR little endian, encapsulation header
``00 01 00 00``; the two differ only in the contents of alignment padding
bytes), so no per-field conversion is needed and any rosbag2 / MCAP tool reads
what we write.  Decoding for analysis uses rosbags' ROS 2 Jazzy typestore.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.typesys import Stores, get_typestore

from ..topics import LATCHED_DEPTH, RELIABLE_DEPTH, SENSOR_DEPTH

# ROS 2 Jazzy message definitions: type hashes for metadata.yaml and decoding.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
# rosbag2 metadata version written (the Jazzy default; spec: version 9).
BAG_VERSION = 9
# Sidecar written when a bag opens, so a killed bag keeps its custom data.
CUSTOM_DATA_FILE = "custom_data.json"
METADATA_FILE = "metadata.yaml"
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


def mcap_files(path: Path) -> list[Path]:
    """The MCAP files in a bag directory, by name."""
    return sorted(p for p in path.glob("*.mcap"))
