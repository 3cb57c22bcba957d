"""uesf_bringup.bags: rosbag2 bags (MCAP storage, metadata version 9) and the tools that use them.

Modules, each depending only on those above it:

* ``format``       - what a bag is: the Jazzy typestore, a bag directory's files,
  ``BagError``, ``QosSpec``, ``BagMessage``, ``decode``, ``checkpoint_hash``;
* ``writer``       - ``BagWriter``: one bag directory, flushed chunk by chunk;
* ``reader``       - ``BagReader``: topics, QoS, custom data and messages, one-line errors;
* ``recovery``     - ``recover_bag``: a killed or damaged bag rewritten as a valid one;
* ``sink``         - ``BagSink``: the threaded recorder (queue bounded in bytes, a bag per episode);
* ``record``       - ``ros2 run uesf_bringup record``: the recorder node around ``BagSink``;
* ``replay``       - ``ros2 run uesf_bringup replay``: a bag published again with its QoS;
* ``replay_check`` - ``ros2 run uesf_bringup replay_check``: a bag's commands recomputed by
  a checkpoint and compared (replay regression);
* ``bag_recover``  - ``ros2 run uesf_bringup bag_recover``: ``recover_bag`` on the command line.

The first five are plain Python, no rclpy (only ``record`` and ``replay`` import
it), and this package exports their public API; the four tools are imported by
name.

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
set aside when it opened (writer.RESERVE_FILE), so the bag still opens.
"""

from .format import CHECKPOINT_FILES, TYPESTORE, BagError, BagMessage, QosSpec, checkpoint_hash, decode
from .reader import BagReader
from .recovery import RecoverReport, recover_bag
from .sink import BagSink, SinkStats
from .writer import BagWriter

__all__ = [
    "CHECKPOINT_FILES",
    "TYPESTORE",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagSink",
    "BagWriter",
    "QosSpec",
    "RecoverReport",
    "SinkStats",
    "checkpoint_hash",
    "decode",
    "recover_bag",
]
