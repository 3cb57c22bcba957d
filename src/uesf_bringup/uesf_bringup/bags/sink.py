"""``BagSink``: the recorder's logic, rosbag2 bags written from a background thread.

``put`` never blocks its caller (a DDS callback): messages wait in a queue
bounded in bytes, a writer thread drains it into a BagWriter, and with
split_on_episode each episode of /uesf/episode gets its own bag.  The rclpy
node around it is record.py.
"""
from __future__ import annotations

import collections
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .format import TYPESTORE, BagError, QosSpec
from .writer import COMPRESSIONS, FLUSH_INTERVAL_S, BagWriter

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
