"""``BagReader``: a rosbag2 directory's topics, QoS, custom data and messages, with one-line errors.

A bag that was never closed (no metadata.yaml) or is damaged is refused with a
line that names ``bag_recover``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Iterator

from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader

from .format import METADATA_FILE, BagError, BagMessage, QosSpec, mcap_files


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
            if mcap_files(self.path):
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

