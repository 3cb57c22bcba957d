"""``recover_bag``: a killed or damaged bag's MCAP rewritten as a valid, closed rosbag2 bag.

A killed recorder leaves ``<name>.mcap`` without summary section and footer,
and no metadata.yaml; ``recover_bag`` streams the file with the mcap library's
sequential (non-seeking) reader, chunk by chunk (a damaged chunk is skipped),
stops cleanly at the first record it cannot frame and rewrites a valid MCAP and
metadata.yaml, keeping the custom data of the sidecar custom_data.json.
``ros2 run uesf_bringup bag_recover`` (bag_recover.py) is its command line.
"""
from __future__ import annotations

import json
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .format import CUSTOM_DATA_FILE, METADATA_FILE, BagError, QosSpec, mcap_files
from .writer import RESERVE_FILE, BagWriter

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
    files = mcap_files(src) or sorted(src.glob(f"*.mcap{DAMAGED_SUFFIX}"))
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
