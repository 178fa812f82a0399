"""Read a recording back: all of it, or every intact chunk of a damaged or cut-off file.

The file is read front to back, record by record, checking every chunk's CRC. A chunk
that fails (a flipped byte, a bad compressed block) is skipped and the next one read: the
file's chunk index (its summary, when the writer finished it) says where the next chunk
starts, or the reader scans for the next chunk whose checksum holds. So a damaged chunk
loses only its own steps, and ``Recording.lost_chunks`` says which (bytes, steps). A file
cut off by a crash (no footer) yields every record before the cut. Bytes after the footer
(trailing garbage, or a second copy of a file appended) are reported, and such a file is
not called complete. ``Recording.problem`` says what is wrong, ``Recording.lost()`` what
was lost, in words.

``read_recording`` raises ``RecordingError``, one line a user can act on, for a file that
is not MCAP, is MCAP but not a swarm-mj recording, or is cut off before its metadata. It
reads both encodings of ``/swarm/step``: protobuf (format 2) and JSON (format 1).

Use::

    rec = read_recording("logs/episodes/run.mcap")
    rec.config, rec.metadata, rec.attachments["scene.xml"]
    for kind, message in rec.timeline: ...   # "reset" | "step" | "state" | "gap", file order
    [e for e in rec.episodes if e.complete]
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import breakup_chunk

from swarm_mj.record.arrays import LAYOUT_KEY, Layout
from swarm_mj.record.writer import (
    CHANNELS_METADATA,
    FORMAT,
    FORMAT_VERSION,
    METADATA_NAME,
    ROBOT_ATTACHMENT_PREFIX,
    SCENE_ATTACHMENT,
    TOPIC_EPISODE,
    TOPIC_RESET,
    TOPIC_STATE,
    TOPIC_STEP,
    RecordingError,
    decode_state,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
FLOAT32_FIELDS = {"obs", "final_obs"}
"""Format 1 (JSON) logged these from float32 arrays: read back as float32 (exact)."""
NESTED_FIELDS = {"reward_terms", "events", "contacts", "pose"}
REQUIRED_METADATA = (
    "format_version",
    "task",
    "task_version",
    "robot",
    "seed",
    "num_envs",
    "n_agents",
    "control_dt",
    "config",
    "versions",
)
_READERS: dict[int, Callable[[ReadDataStream], Any]] = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.METADATA: Metadata.read,
    Opcode.DATA_END: DataEnd.read,
}
"""Records this reader uses; the others (indexes, statistics) are skipped by length."""

__all__ = ["Episode", "LostChunk", "Recording", "RecordingError", "read_recording"]


class _NotOurs(Exception):
    """Data came before any swarm-mj metadata: another program's MCAP file."""


class _Damaged(Exception):
    """A record that does not parse: its bytes are damaged."""


@dataclass
class Episode:
    """One world's episode, as far as the file tells it."""

    episode: int
    world: int
    start_step: int
    label: str | None = None
    iteration: int | None = None
    seed: int | None = None
    steps: int = 0
    """Step messages of this episode in the file."""
    complete: bool = False
    """It ended (termination, time limit or divergence) and every step of it was read."""
    ended: bool = False
    """Its end message was read (complete or cut short by a reset or by the writer)."""
    reason: str | None = None
    episode_return: float | None = None
    length: int | None = None


@dataclass
class ChannelInfo:
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    messages: int = 0
    layout: Layout | None = None
    """How ``/swarm/step`` messages of format 2 are laid out (protobuf)."""


@dataclass
class LostChunk:
    """A chunk that failed its checks and was skipped."""

    offset: int
    end: int
    """Byte range of the skipped data: where the damage starts and where reading resumed."""
    why: str
    steps: tuple[int, int] | None = None
    """The control steps whose messages it held (from its header), when known."""

    def describe(self) -> str:
        span = f", steps {self.steps[0]}..{self.steps[1]}" if self.steps else ""
        return f"bytes {self.offset:,}..{self.end:,} ({self.why}{span})"


@dataclass
class Recording:
    """What a file holds; ``timeline`` keeps resets, steps and state snapshots in file order
    (and a ``"gap"`` where a damaged chunk was skipped)."""

    path: Path
    file_size: int
    metadata: dict[str, str]
    extra: dict[str, str]
    attachments: dict[str, bytes]
    channels: dict[str, ChannelInfo]
    timeline: list[tuple[str, dict[str, Any]]]
    episodes: list[Episode]
    complete: bool
    """The footer was read, every chunk was intact and nothing follows the file's end."""
    data_complete: bool
    """The end of the data section was read and no chunk was lost: every logged record is
    here (at most the index after it is missing or damaged)."""
    problem: str | None
    """What is wrong with the file, if anything."""
    config: dict[str, Any]
    """The resolved config: ``env.config_dict()`` of the recorded env."""
    versions: dict[str, str]
    """Package versions of the recording process."""
    bytes_read: int
    """Bytes up to the end of the last record read."""
    chunks: int
    """Intact chunks read."""
    lost_chunks: list[LostChunk] = field(default_factory=list)
    trailing_bytes: int = 0
    """Bytes after the file's closing magic (another file appended, or garbage)."""
    finished: bool = False
    """The writer finished the file: its end of data or footer was read (damaged or not)."""

    @property
    def damaged(self) -> bool:
        """Bytes inside the file or after its end are not the recording's."""
        return bool(self.lost_chunks or self.trailing_bytes)

    @property
    def steps(self) -> list[dict[str, Any]]:
        return [m for kind, m in self.timeline if kind == "step"]

    @property
    def resets(self) -> list[dict[str, Any]]:
        return [m for kind, m in self.timeline if kind == "reset"]

    @property
    def snapshots(self) -> list[dict[str, Any]]:
        return [m for kind, m in self.timeline if kind == "state"]

    @property
    def scene_xml(self) -> str:
        return self.attachments[SCENE_ATTACHMENT].decode()

    @property
    def robot_files(self) -> dict[str, str]:
        """File name -> text of every attached robot file (one per kind of a mixed team)."""
        return {
            name[len(ROBOT_ATTACHMENT_PREFIX) :]: data.decode()
            for name, data in self.attachments.items()
            if name.startswith(ROBOT_ATTACHMENT_PREFIX)
        }

    @property
    def robot_file(self) -> tuple[str, str]:
        """(file name, text) of the attached robot file."""
        for name, data in self.attachments.items():
            if name.startswith(ROBOT_ATTACHMENT_PREFIX):
                return name[len(ROBOT_ATTACHMENT_PREFIX) :], data.decode()
        raise RecordingError(f"{self.path}: no robot file attached")

    def lost(self) -> str | None:
        """What a damaged or cut-off file lost, in words; None for a sound file."""
        if self.complete:
            return None
        if self.data_complete and not self.trailing_bytes:
            return (
                f"Only the summary (index) at the end is missing or damaged ({self.problem}): "
                "every logged record is here, no episode data is lost."
            )
        steps = self.steps
        span = f" (steps {steps[0]['step']}..{steps[-1]['step']})" if steps else ""
        parts = [
            f"The file is {'damaged' if self.damaged else 'incomplete'}"
            f": {self.problem}. Recovered {self.chunks} intact chunks: "
            f"{sum(e.complete for e in self.episodes)} complete episode(s), {len(steps)} "
            f"control steps{span}."
        ]
        if self.lost_chunks:
            parts.append(
                f"Lost {len(self.lost_chunks)} damaged chunk(s), skipped: "
                + "; ".join(c.describe() for c in self.lost_chunks[:6])
                + ("; ..." if len(self.lost_chunks) > 6 else "")
                + "."
            )
        if self.trailing_bytes:
            parts.append(
                f"After the end of the recording come {self.trailing_bytes:,} more bytes, "
                "not read: cut them off (or, if they are a second recording, split the file)."
            )
        elif not self.finished and not (
            self.lost_chunks and self.lost_chunks[-1].end >= self.file_size
        ):
            parts.append(
                "Lost: what the writer logged after that and had not yet closed into a chunk "
                f"(at most one chunk; {self.file_size - self.bytes_read:,} of the file's "
                f"{self.file_size:,} bytes are unreadable)."
            )
        partial = [
            f"episode {e.episode} of world {e.world}, {e.steps} steps kept"
            for e in self.episodes
            if not e.complete
            and (not e.ended or (e.length is not None and e.steps < e.length))
            and e.reason not in ("reset", "recording stopped")
        ]
        if partial:
            parts.append(
                f"Incomplete: {'; '.join(partial[:4])}{'; ...' if len(partial) > 4 else ''}."
            )
        return " ".join(parts)


def _arrays(message: dict[str, Any]) -> dict[str, Any]:
    """Format 1: JSON lists to numpy arrays, float32 where the env's arrays were float32."""
    out: dict[str, Any] = {}
    for key, value in message.items():
        if key in NESTED_FIELDS and isinstance(value, dict):
            out[key] = {k: np.asarray(v) for k, v in value.items()}
        elif key in FLOAT32_FIELDS and isinstance(value, dict):  # a mixed team's groups
            out[key] = {k: np.asarray(v, dtype=np.float32) for k, v in value.items()}
        elif isinstance(value, list):
            out[key] = np.asarray(value, dtype=np.float32 if key in FLOAT32_FIELDS else None)
        else:
            out[key] = value
    return out


def _describe(err: Exception) -> str:
    if isinstance(err, json.JSONDecodeError | UnicodeDecodeError):
        return "a message is not valid JSON"
    text = f"{type(err).__name__}: {err}"
    if "crc" in text.lower():
        return "fails its checksum"
    if "zstd" in text.lower() or "decompress" in text.lower() or "frame" in text.lower():
        return "does not decompress"
    return f"unreadable ({text})"


def _parse(data: memoryview, pos: int) -> tuple[int, Any, int]:
    """The record at ``pos``: (opcode, record or None if unused, end offset)."""
    opcode = data[pos]
    length = int.from_bytes(data[pos + 1 : pos + 9], "little")
    end = pos + 9 + length
    if end > len(data):
        raise EOFError(pos)
    if opcode == Opcode.MESSAGE:
        stream = ReadDataStream(io.BytesIO(data[pos + 9 : end]))
        return opcode, Message.read(stream, length), end
    reader = _READERS.get(opcode)
    if reader is None:
        if not 0 < opcode <= 0x0F:
            raise _Damaged(f"no MCAP record starts here (opcode {opcode:#x})")
        return opcode, None, end
    try:
        record = reader(ReadDataStream(io.BytesIO(data[pos + 9 : end])))
    except Exception as err:
        raise _Damaged(f"a record does not parse ({type(err).__name__})") from None
    if opcode == Opcode.ATTACHMENT:
        crc = int.from_bytes(data[end - 4 : end], "little")
        if crc and zlib.crc32(data[pos + 9 : end - 4]) != crc:
            raise _Damaged(f"attachment {record.name!r} fails its checksum")
    return opcode, record, end


def _summary(data: memoryview) -> tuple[list[int], list[Any]]:
    """From the file's summary, if its end (footer, summary) is intact: the chunk offsets
    of its chunk index, and its schema and channel records (which the data section has
    inside chunks, so a damaged chunk may hide them)."""
    size = len(data)
    if size < 2 * len(MCAP_MAGIC) + 29 or bytes(data[-8:]) != MCAP_MAGIC:
        return [], []
    footer_at = size - 8 - 29
    try:
        opcode, footer, _ = _parse(data, footer_at)
        if opcode != Opcode.FOOTER or not 0 < footer.summary_start < footer_at:
            return [], []
        offsets, definitions, pos = [], [], footer.summary_start
        while pos < footer_at:
            opcode, record, pos = _parse(data, pos)
            if opcode == Opcode.CHUNK_INDEX:
                offsets.append(record.chunk_start_offset)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                definitions.append(record)
        return sorted(offsets), definitions
    except (EOFError, _Damaged, struct.error, ValueError):
        return [], []


def _next_chunk(data: memoryview, after: int, index: list[int]) -> int | None:
    """Where the next intact chunk after byte ``after`` starts: from the chunk index, or by
    scanning for a chunk record whose checksum holds."""
    for offset in index:
        if offset > after:
            return offset
    raw = data.obj if isinstance(data.obj, bytes) else bytes(data)
    at = raw.find(b"\x06", after + 1)
    while at >= 0:
        try:
            opcode, chunk, _ = _parse(data, at)
            if opcode == Opcode.CHUNK and chunk.compression in ("", "zstd", "lz4"):
                breakup_chunk(chunk, validate_crc=True)
                return at
        except Exception:
            pass
        at = raw.find(b"\x06", at + 1)
    return None


class _Collector:
    """Turns MCAP records into a Recording's parts as they stream by."""

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.channel_by_id: dict[int, ChannelInfo] = {}
        self.channels: dict[str, ChannelInfo] = {}
        self.metadata: dict[str, str] | None = None
        self.extra: dict[str, str] = {}
        self.attachments: dict[str, bytes] = {}
        self.timeline: list[tuple[str, dict[str, Any]]] = []
        self.episodes: dict[int, Episode] = {}
        self.complete = False
        self.data_ended = False
        self.chunks = 0
        self.table: dict[str, dict[str, str]] = {}
        """The writer's ``swarm_mj.channels`` table: what an unknown channel may be."""
        self.guessed: dict[int, ChannelInfo | None] = {}

    def record(self, record: Any) -> None:
        if self.metadata is None and isinstance(record, Chunk | Message):
            raise _NotOurs  # a recording has its metadata before any data
        if isinstance(record, Chunk):
            inner = breakup_chunk(record, validate_crc=True)  # all or nothing
            for each in inner:
                self.record(each)
            self.chunks += 1
        elif self.data_ended:  # the summary repeats schemas and channels: nothing new
            if isinstance(record, Footer):
                self.complete = True
        elif isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            if record.id in self.channel_by_id:
                return  # known from the summary already
            schema = self.schemas.get(record.schema_id)
            info = ChannelInfo(
                record.topic,
                schema.name if schema else "",
                schema.encoding if schema else "",
                record.message_encoding,
            )
            if record.topic == TOPIC_STEP and record.message_encoding == "protobuf":
                info.layout = Layout.from_json(record.metadata[LAYOUT_KEY])
            self.channel_by_id[record.id] = info
            self.channels[record.topic] = info
        elif isinstance(record, Message):
            self.message(record)
        elif isinstance(record, Metadata):
            if record.name == METADATA_NAME:
                self.metadata = dict(record.metadata)
            elif record.name == f"{METADATA_NAME}.extra":
                self.extra = dict(record.metadata)
            elif record.name == CHANNELS_METADATA:
                self.table = json.loads(record.metadata.get("channels", "{}"))
        elif isinstance(record, Attachment):
            self.attachments[record.name] = bytes(record.data)
        elif isinstance(record, DataEnd):
            self.data_ended = True
        elif isinstance(record, Footer):
            self.complete = True

    def _guess(self, record: Message) -> ChannelInfo | None:
        """The swarm-mj channel of a message whose channel record was lost with a damaged
        chunk, told by its contents and the writer's channel table; None: not ours."""
        topic = None
        try:
            value = orjson.loads(record.data)
        except orjson.JSONDecodeError:
            value = None
        if isinstance(value, dict):
            if "event" in value and "episode" in value:
                topic = TOPIC_EPISODE
            elif "reason" in value and "state" in value:
                topic = TOPIC_STATE
            elif "obs" in value and "seed" in value:
                topic = TOPIC_RESET
        elif TOPIC_STEP in self.table and self.table[TOPIC_STEP].get("encoding") == "protobuf":
            layout = Layout.from_json(self.table[TOPIC_STEP][LAYOUT_KEY])
            try:
                step = layout.decode(bytes(record.data))
                if step["obs"] is not None and step["actions"] is not None:
                    topic = TOPIC_STEP
            except (ValueError, IndexError, KeyError):
                pass
        if topic is None or topic not in self.table:
            return None
        entry = self.table[topic]
        info = ChannelInfo(topic, entry["schema"], "", entry["encoding"])
        if topic == TOPIC_STEP:
            info.layout = Layout.from_json(entry[LAYOUT_KEY])
        self.channels.setdefault(topic, info)
        return info

    def message(self, record: Message) -> None:
        info = self.channel_by_id.get(record.channel_id)
        if info is None:
            if not self.table:
                return
            if record.channel_id not in self.guessed:
                self.guessed[record.channel_id] = self._guess(record)
            info = self.guessed[record.channel_id]
            if info is None:
                return
        info.messages += 1
        topic = info.topic
        if topic not in (TOPIC_STEP, TOPIC_RESET, TOPIC_STATE, TOPIC_EPISODE):
            return  # the Foxglove views repeat what the step messages hold
        if topic == TOPIC_STATE:  # standard JSON: 128-bit generator integers
            message = json.loads(record.data)
            self.timeline.append(("state", {**message, "state": decode_state(message["state"])}))
            return
        if topic == TOPIC_STEP:
            if info.layout is not None:
                step = info.layout.decode(bytes(record.data))
            else:
                step = _arrays(orjson.loads(record.data))
            self.timeline.append(("step", step))
            for episode_id in np.asarray(step["episode"]).tolist():
                if episode_id in self.episodes:
                    self.episodes[episode_id].steps += 1
            return
        message = orjson.loads(record.data)
        if topic == TOPIC_RESET:
            self.timeline.append(("reset", _arrays(message)))
        elif message["event"] == "start":
            self.episodes[message["episode"]] = Episode(
                message["episode"],
                message["world"],
                message["step"],
                message.get("label"),
                message.get("iteration"),
                message.get("seed"),
            )
        else:
            episode = self.episodes.get(message["episode"])
            if episode is None:
                return
            episode.ended = True
            episode.reason = message.get("reason")
            episode.length = message.get("length")
            episode.episode_return = message.get("return")
            episode.complete = bool(message.get("complete")) and episode.steps == episode.length


def _steps_of(chunk: Any, metadata: dict[str, str] | None) -> tuple[int, int] | None:
    """The control steps a chunk's messages spanned, from its header times."""
    if not isinstance(chunk, Chunk) or metadata is None or "start_time_ns" not in metadata:
        return None
    try:
        start, dt = int(metadata["start_time_ns"]), round(float(metadata["control_dt"]) * 1e9)
    except ValueError:
        return None
    first = (chunk.message_start_time - start) // dt
    last = (chunk.message_end_time - start) // dt
    return (int(first), int(last)) if 0 <= first <= last < 1 << 40 else None


def _read(path: Path, data: memoryview, collector: _Collector) -> dict[str, Any]:
    """Every record of ``data`` into ``collector``, skipping damaged chunks."""
    size = len(data)
    index, definitions = _summary(data)
    for record in definitions:
        collector.record(record)
    lost: list[LostChunk] = []
    problem, pos, trailing = None, len(MCAP_MAGIC), 0
    while pos < size:
        try:
            opcode, record, end = _parse(data, pos)
        except (EOFError, _Damaged, struct.error) as err:
            if collector.data_ended:  # in the summary: every logged record is already here
                problem = f"its summary (index) is damaged or cut off at byte {pos:,}"
                break
            resume = _next_chunk(data, pos, index)
            if resume is None and isinstance(err, EOFError):
                problem = f"it ends inside a record at byte {pos:,}"
                break
            why = "a record's length is damaged" if isinstance(err, EOFError) else str(err)
            lost.append(LostChunk(pos, size if resume is None else resume, why))
            collector.timeline.append(("gap", {"offset": pos}))
            if resume is None:
                problem = f"it is damaged from byte {pos:,} on, with no intact chunk after"
                break
            pos = resume
            continue
        try:
            if record is not None:
                collector.record(record)
        except _NotOurs:
            raise RecordingError(
                f"{path} is an MCAP file but not a swarm-mj recording (no "
                f"{METADATA_NAME!r} metadata record before its data)"
            ) from None
        except Exception as err:  # a chunk whose checksum, compression or contents fail
            if not isinstance(record, Chunk):
                raise
            steps = _steps_of(record, collector.metadata)
            lost.append(LostChunk(pos, end, f"a chunk {_describe(err)}", steps))
            collector.timeline.append(("gap", {"offset": pos}))
        pos = end
        if opcode == Opcode.FOOTER:
            if bytes(data[pos : pos + 8]) != MCAP_MAGIC:
                problem = f"its footer at byte {end:,} is not followed by the MCAP magic"
                collector.complete = False
            else:
                pos += 8
            trailing = size - pos
            if trailing:
                second = bytes(data[pos : pos + 8]) == MCAP_MAGIC
                problem = f"{trailing:,} bytes follow its end at byte {pos:,}" + (
                    ": a second MCAP file appended" if second else " (garbage)"
                )
            break
    if collector.complete and problem is None and not lost:
        pos = size
    elif problem is None and lost:
        problem = f"{len(lost)} damaged chunk(s) skipped"
    elif problem is None and not collector.complete:
        problem = "it has no footer: the writer did not finish it"
    return {"lost": lost, "problem": problem, "bytes_read": pos, "trailing": trailing}


def read_recording(path: str | Path) -> Recording:
    """Everything readable in ``path``; raises ``RecordingError`` if it is not a recording."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise RecordingError(f"{path}: cannot open it ({err.strerror or err})") from None
    size = len(raw)
    head = raw[: len(MCAP_MAGIC)]
    if not head:
        raise RecordingError(f"{path} is empty: not an MCAP file (nothing to recover)")
    if MCAP_MAGIC.startswith(head) and head != MCAP_MAGIC:
        raise RecordingError(f"{path}: cut off inside the MCAP magic: nothing to recover")
    if head != MCAP_MAGIC:
        raise RecordingError(
            f"{path} is not an MCAP file (it starts with {head!r}, not the MCAP magic)"
        )
    collector = _Collector()
    found = _read(path, memoryview(raw), collector)
    problem, lost = found["problem"], found["lost"]
    metadata = collector.metadata
    if metadata is None:
        if problem is not None and not collector.attachments and not collector.chunks:
            raise RecordingError(
                f"{path}: cut off or corrupt before its swarm-mj metadata "
                f"({problem}); nothing to recover"
            )
        raise RecordingError(
            f"{path} is an MCAP file but not a swarm-mj recording (no "
            f"{METADATA_NAME!r} metadata record)"
        )
    if metadata.get("format") != FORMAT:
        raise RecordingError(
            f"{path}: its {METADATA_NAME!r} metadata is not of the {FORMAT!r} format"
        )
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise RecordingError(f"{path}: its {METADATA_NAME!r} metadata lacks {', '.join(missing)}")
    try:
        config, versions = json.loads(metadata["config"]), json.loads(metadata["versions"])
        version = int(metadata["format_version"])
        if not isinstance(config.get("env"), dict) or not isinstance(config.get("task"), dict):
            raise ValueError("config without env and task")
    except (ValueError, AttributeError):
        raise RecordingError(f"{path}: its {METADATA_NAME!r} metadata is corrupt") from None
    if version > FORMAT_VERSION:
        raise RecordingError(
            f"{path} was written in {FORMAT} version "
            f"{metadata['format_version']}; this swarm-mj reads up to "
            f"{FORMAT_VERSION}: upgrade swarm-mj"
        )
    if SCENE_ATTACHMENT not in collector.attachments:
        if not collector.complete and not collector.timeline:
            raise RecordingError(
                f"{path}: cut off or corrupt before its attachments ({problem}); nothing to recover"
            )
        raise RecordingError(f"{path}: the {SCENE_ATTACHMENT} attachment is missing or damaged")
    trailing = found["trailing"]
    complete = collector.complete and not lost and not trailing and problem is None
    return Recording(
        path=path,
        file_size=size,
        metadata=metadata,
        extra=collector.extra,
        attachments=collector.attachments,
        channels=collector.channels,
        timeline=collector.timeline,
        episodes=[collector.episodes[k] for k in sorted(collector.episodes)],
        complete=complete,
        data_complete=collector.data_ended and not lost,
        problem=None if complete else problem,
        config=config,
        versions=versions,
        bytes_read=found["bytes_read"],
        chunks=collector.chunks,
        lost_chunks=lost,
        trailing_bytes=trailing,
        finished=collector.data_ended or collector.complete,
    )
