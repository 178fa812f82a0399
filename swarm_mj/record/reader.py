"""Read a recording back: all of it, or every complete chunk of a file whose writer died.

The file is read front to back as a stream (no index needed), so a file without footer or
summary, cut off by a crash, yields every record before the cut; reading stops at the
first record that is incomplete or fails its checksum, and ``Recording.problem`` says
where and why. ``read_recording`` raises ``RecordingError``, one line a user can act on,
for a file that is not MCAP, is MCAP but not a swarm-mj recording, or is cut off before
its metadata.

Use::

    rec = read_recording("logs/episodes/run.mcap")
    rec.config, rec.metadata, rec.attachments["scene.xml"]
    for kind, message in rec.timeline: ...      # "reset" | "step" | "state", file order
    [e for e in rec.episodes if e.complete]
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from swarm_mj.record.writer import (
    FORMAT,
    FORMAT_VERSION,
    METADATA_NAME,
    ROBOT_ATTACHMENT_PREFIX,
    SCENE_ATTACHMENT,
    TOPIC_EPISODE,
    TOPIC_RESET,
    TOPIC_STATE,
    TOPIC_STEP,
    decode_state,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
FLOAT32_FIELDS = {"obs", "final_obs"}
"""Logged from float32 arrays: read back as float32 (exactly the values written)."""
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


class _NotOurs(Exception):
    """Data came before any swarm-mj metadata: another program's MCAP file."""


class RecordingError(Exception):
    """A file that cannot be read as a recording; the message names the file and why."""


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


@dataclass
class Recording:
    """What a file holds; ``timeline`` keeps resets, steps and state snapshots in file order."""

    path: Path
    file_size: int
    metadata: dict[str, str]
    extra: dict[str, str]
    attachments: dict[str, bytes]
    channels: dict[str, ChannelInfo]
    timeline: list[tuple[str, dict[str, Any]]]
    episodes: list[Episode]
    complete: bool
    """The footer was read: the writer finished the file."""
    data_complete: bool
    """The end of the data section was read: every logged record is here (at most the index
    after it is missing)."""
    problem: str | None
    """Why reading stopped before the end, if it did."""
    config: dict[str, Any]
    """The resolved config: ``env.config_dict()`` of the recorded env."""
    versions: dict[str, str]
    """Package versions of the recording process."""
    bytes_read: int
    """Bytes up to the end of the last record read."""
    chunks: int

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
    def robot_file(self) -> tuple[str, str]:
        """(file name, text) of the attached robot file."""
        for name, data in self.attachments.items():
            if name.startswith(ROBOT_ATTACHMENT_PREFIX):
                return name[len(ROBOT_ATTACHMENT_PREFIX) :], data.decode()
        raise RecordingError(f"{self.path}: no robot file attached")

    def lost(self) -> str | None:
        """What a cut-off file lost, in words; None for a finished file."""
        if self.complete:
            return None
        if self.data_complete:
            return (
                f"Only the summary (index) at the end is cut off ({self.problem}): every "
                "logged record is here, no episode data is lost."
            )
        steps = self.steps
        span = f" (steps 0..{steps[-1]['step']})" if steps else ""
        cut = [
            f"episode {e.episode} of world {e.world}, {e.steps} steps kept"
            for e in self.episodes
            if not e.ended
        ]
        cut_off = f" Cut off mid-way: {'; '.join(cut[:4])}{'; ...' if len(cut) > 4 else ''}."
        return (
            f"The file is incomplete: {self.problem}. Recovered {self.chunks} complete chunks: "
            f"{sum(e.complete for e in self.episodes)} complete episode(s), {len(steps)} "
            f"control steps{span}. Lost: what the writer logged after that and had not yet "
            f"closed into a chunk (at most one chunk; {self.file_size - self.bytes_read:,} of "
            f"the file's {self.file_size:,} bytes are unreadable)." + (cut_off if cut else "")
        )


def _arrays(message: dict[str, Any]) -> dict[str, Any]:
    """JSON lists to numpy arrays, float32 where the env's arrays were float32."""
    out: dict[str, Any] = {}
    for key, value in message.items():
        if key in NESTED_FIELDS and isinstance(value, dict):
            out[key] = {k: np.asarray(v) for k, v in value.items()}
        elif isinstance(value, list):
            out[key] = np.asarray(value, dtype=np.float32 if key in FLOAT32_FIELDS else None)
        else:
            out[key] = value
    return out


def _describe(err: Exception, offset: int, size: int) -> str:
    if isinstance(err, EndOfFile | struct.error):
        if offset == size:
            return "it ends after a complete record, without the footer"
        return f"it ends inside a record at byte {offset:,}"
    if isinstance(err, CRCValidationError):
        return f"a chunk at byte {offset:,} fails its checksum (corrupt data)"
    if isinstance(err, RecordLengthLimitExceeded):
        return f"a record at byte {offset:,} claims more bytes than the file has"
    if isinstance(err, json.JSONDecodeError | UnicodeDecodeError):
        return f"a message at byte {offset:,} is not valid JSON"
    name = type(err).__name__
    if "zstd" in name.lower() or "zstd" in str(err).lower():
        return f"a chunk at byte {offset:,} does not decompress (corrupt or cut off)"
    return f"unreadable record at byte {offset:,} ({name}: {err})"


class _Collector:
    """Turns MCAP records into a Recording's parts as they stream by."""

    def __init__(self):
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

    def record(self, record: Any) -> None:
        if self.metadata is None and isinstance(record, Chunk | Message):
            raise _NotOurs  # a recording has its metadata before any data
        if isinstance(record, Chunk):
            for inner in breakup_chunk(record, validate_crc=True):
                self.record(inner)
            self.chunks += 1
        elif self.data_ended:  # the summary repeats schemas and channels: nothing new
            if isinstance(record, Footer):
                self.complete = True
        elif isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            schema = self.schemas.get(record.schema_id)
            info = ChannelInfo(
                record.topic,
                schema.name if schema else "",
                schema.encoding if schema else "",
                record.message_encoding,
            )
            self.channel_by_id[record.id] = info
            self.channels[record.topic] = info
        elif isinstance(record, Message):
            self.message(record)
        elif isinstance(record, Metadata):
            if record.name == METADATA_NAME:
                self.metadata = dict(record.metadata)
            elif record.name == f"{METADATA_NAME}.extra":
                self.extra = dict(record.metadata)
        elif isinstance(record, Attachment):
            self.attachments[record.name] = bytes(record.data)
        elif isinstance(record, DataEnd):
            self.data_ended = True
        elif isinstance(record, Footer):
            self.complete = True

    def message(self, record: Message) -> None:
        info = self.channel_by_id.get(record.channel_id)
        if info is None:
            return
        info.messages += 1
        topic = info.topic
        if topic not in (TOPIC_STEP, TOPIC_RESET, TOPIC_STATE, TOPIC_EPISODE):
            return  # the Foxglove scene repeats what the step messages hold
        if topic == TOPIC_STATE:  # standard JSON: 128-bit generator integers
            message = json.loads(record.data)
            self.timeline.append(("state", {**message, "state": decode_state(message["state"])}))
            return
        message = orjson.loads(record.data)
        if topic == TOPIC_STEP:
            step = _arrays(message)
            self.timeline.append(("step", step))
            for episode_id in step["episode"].tolist():
                if episode_id in self.episodes:
                    self.episodes[episode_id].steps += 1
        elif topic == TOPIC_RESET:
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


def read_recording(path: str | Path) -> Recording:
    """Everything readable in ``path``; raises ``RecordingError`` if it is not a recording."""
    path = Path(path)
    try:
        size = path.stat().st_size
        stream = open(path, "rb")
    except OSError as err:
        raise RecordingError(f"{path}: cannot open it ({err.strerror or err})") from None
    collector = _Collector()
    problem, bytes_read = None, 0
    with stream:
        head = stream.read(len(MCAP_MAGIC))
        if not head:
            raise RecordingError(f"{path} is empty: not an MCAP file (nothing to recover)")
        if MCAP_MAGIC.startswith(head) and head != MCAP_MAGIC:
            raise RecordingError(f"{path}: cut off inside the MCAP magic: nothing to recover")
        if head != MCAP_MAGIC:
            raise RecordingError(
                f"{path} is not an MCAP file (it starts with {head!r}, not the MCAP magic)"
            )
        stream.seek(0)
        records = StreamReader(
            stream, emit_chunks=True, validate_crcs=True, record_size_limit=size
        ).records
        while True:
            try:
                record = next(records)
                collector.record(record)
            except StopIteration:
                break
            except _NotOurs:
                raise RecordingError(
                    f"{path} is an MCAP file but not a swarm-mj recording (no "
                    f"{METADATA_NAME!r} metadata record before its data)"
                ) from None
            except Exception as err:
                # a damaged file can fail anywhere (short read, checksum, zstd, JSON): the
                # records before this one are intact, and this is where the damage starts
                problem = _describe(err, bytes_read, size)
                break
            bytes_read = stream.tell()
    if collector.complete:
        bytes_read = size
    elif problem is None:
        problem = "it has no footer: the writer did not finish it"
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
        raise RecordingError(f"{path}: the {SCENE_ATTACHMENT} attachment is missing")
    return Recording(
        path=path,
        file_size=size,
        metadata=metadata,
        extra=collector.extra,
        attachments=collector.attachments,
        channels=collector.channels,
        timeline=collector.timeline,
        episodes=[collector.episodes[k] for k in sorted(collector.episodes)],
        complete=collector.complete,
        data_complete=collector.data_ended,
        problem=None if collector.complete else problem,
        config=config,
        versions=versions,
        bytes_read=bytes_read,
        chunks=collector.chunks,
    )
