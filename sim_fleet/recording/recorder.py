"""Writes one crash-safe MCAP file per episode.

The file is written as ``{episodes_dir}/{yyyy}/{mm}/{dd}/{episode_id}.mcap.partial`` while the
episode runs. Closed chunks are flushed to the OS as they fill, so a killed process leaves a
partial file that ``recover_partials`` turns into a valid episode. ``finish`` writes the
summary, fsyncs the file, renames it to ``.mcap`` and fsyncs the directory, so a finished
file is either complete on disk or not there at all.

While recording, the partial file holds an exclusive ``flock``; recovery skips locked files,
so a shard never recovers an episode that another live process is still writing.
"""

from __future__ import annotations

import base64
import datetime as dt
import fcntl
import os
import random
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import orjson

from sim_fleet.frames import FrameBatch, RobotFrame
from sim_fleet.recording import channels as ch
from sim_fleet.recording.frame_codec import FrameCodec
from sim_fleet.recording.mcap_writer import (
    ChunkedMcapWriter,
    fill_message_headers,
    message_header,
)
from sim_fleet.recording.storage import (
    PARTIAL_SUFFIX,
    as_utc,
    episode_relpath,
    fsync_directory,
    unix_ns,
)

_LOG_INFO = 2
_NUMPY = orjson.OPT_SERIALIZE_NUMPY


class RecordingError(RuntimeError):
    """The recorder was used out of order (writing after ``finish`` or ``abort``)."""


@dataclass(frozen=True, slots=True)
class RecordedFile:
    """A finished episode file.

    Attributes:
        episode_id: the episode's id (the file's stem).
        path: absolute path of the ``.mcap`` file.
        relpath: path relative to the episodes directory, with ``/`` separators.
        bytes: file size in [bytes].
        sha256: hex SHA-256 of the file.
        frame_count: robot frames recorded.
        message_count: messages on all channels.
        duration_s: time between the first and the last frame in [s].
        outcome: the outcome given to ``finish`` (or ``None``).
    """

    episode_id: str
    path: Path
    relpath: str
    bytes: int
    sha256: str
    frame_count: int
    message_count: int
    duration_s: float
    outcome: str | None


def metadata_strings(metadata: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata holds strings: str values stay, ``None`` becomes "", others become JSON."""
    out: dict[str, str] = {}
    for key, value in metadata.items():
        if isinstance(value, str):
            out[key] = value
        elif value is None:
            out[key] = ""
        else:
            out[key] = orjson.dumps(value, option=_NUMPY).decode()
    return out


def command_message(
    t_s: float, seq: int, session: str, arrival_time_s: float, payload: Mapping[str, Any]
) -> bytes:
    """The ``/commands`` message of `EpisodeRecorder.write_command` (JSON).

    Raises:
        TypeError: if ``payload`` is not JSON-serializable (``orjson.JSONEncodeError``).
    """
    message = {
        "t_s": t_s,
        "seq": seq,
        "session": session,
        "arrival_time_s": arrival_time_s,
        "payload": payload,
    }
    return orjson.dumps(message, option=_NUMPY)


def check_event_kind(kind: str) -> None:
    """Raises ValueError unless ``kind`` is an event kind `EpisodeRecorder.write_event` records."""
    if kind not in ch.EVENT_TOPICS:
        raise ValueError(f"unknown event kind {kind!r}; expected one of {list(ch.EVENT_TOPICS)}")


class EpisodeRecorder:
    """Records one episode of one robot. Build it with ``EpisodeRecorder.open``.

    Message log times are ``started_at`` plus the frame's simulation time, in [ns] since the
    Unix epoch, so Foxglove shows wall-clock dates and ``t_s`` is recovered exactly.
    """

    def __init__(
        self,
        episodes_dir: Path,
        episode_id: str,
        relpath: str,
        stream: BinaryIO,
        writer: ChunkedMcapWriter,
        codec: FrameCodec,
        start_ns: int,
        max_chunk_duration_s: float,
    ) -> None:
        self.episode_id = episode_id
        self.episodes_dir = episodes_dir
        self.relpath = relpath
        self.path = episodes_dir / relpath
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        self._stream = stream
        self._writer = writer
        self._codec = codec
        self._start_ns = start_ns
        self._max_chunk_duration_ns = int(max_chunk_duration_s * 1e9)
        # Chunk ages are drawn per chunk so that the recorders of a fleet, started together,
        # do not all compress in the same tick.
        self._chunk_ages = random.Random(episode_id)
        self._chunk_age_limit_ns = self._next_chunk_age_limit()
        self._topic_ids: dict[str, int] = {}
        self._schema_ids: dict[str, int] = {}
        self._tf = self._channel(ch.TF_TOPIC, "foxglove.FrameTransforms")
        self._joints = self._channel(ch.JOINT_STATES_TOPIC, "foxglove.JointStates")
        self._arm = self._channel(ch.ARM_STATUS_TOPIC, "dfactory.ArmStatus")
        self._frame_channels = (self._tf, self._joints, self._arm)
        self._commands = self._channel(ch.COMMANDS_TOPIC, "dfactory.Command")
        self._log = self._channel(ch.LOG_TOPIC, "foxglove.Log")
        self._events = {
            kind: self._channel(topic, "dfactory.EpisodeEvent")
            for kind, topic in ch.EVENT_TOPICS.items()
        }
        self.frame_count = 0
        self._first_t_s: float | None = None
        self._last_t_s = 0.0
        self._outcome: str | None = None
        self._closed = False

    @classmethod
    def open(
        cls,
        episodes_dir: str | os.PathLike[str],
        episode_id: str,
        metadata: Mapping[str, Any],
        joint_names: Sequence[str],
        object_names: Sequence[str],
        started_at: dt.datetime,
        *,
        chunk_size: int = 1 << 20,
        zstd_level: int = 1,
        max_chunk_duration_s: float = 5.0,
    ) -> EpisodeRecorder:
        """Creates the partial file and writes the header and the ``episode`` metadata.

        Args:
            episodes_dir: root of the episode store.
            episode_id: unique id, used as the file name.
            metadata: robot, task, seed, tutor, mode, model_version, code_version, ...
                Values are stored as strings (see ``metadata_strings``). The recorder adds
                episode_id, started_at, started_at_ns, joint_names, object_names and format,
                which override keys of the same name.
            joint_names: names of ``RobotFrame.qpos`` entries.
            object_names: names of ``RobotFrame.object_pos`` rows.
            started_at: wall-clock start of the episode (naive means UTC); picks the
                date folder and is the time origin of the file.
            chunk_size: uncompressed chunk size in [bytes]; bounds the data lost in a crash.
            zstd_level: chunk compression level.
            max_chunk_duration_s: a chunk is closed once it spans between half and all of
                this much episode time in [s] (drawn per chunk), so a crash loses at most
                this much of the episode.

        Raises:
            ValueError: for an unsafe episode id.
            FileExistsError: if a file for this episode already exists.
        """
        root = Path(episodes_dir)
        relpath = episode_relpath(episode_id, started_at)
        final_path = root / relpath
        if final_path.exists():
            raise FileExistsError(f"episode file {final_path} already exists")
        final_path.parent.mkdir(parents=True, exist_ok=True)
        partial_path = final_path.with_name(final_path.name + PARTIAL_SUFFIX)
        stream = open(partial_path, "xb")  # noqa: SIM115 - owned by the recorder until finish
        fcntl.flock(stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        start_ns = unix_ns(started_at)
        writer = ChunkedMcapWriter(stream, chunk_size=chunk_size, zstd_level=zstd_level)
        writer.start()
        episode_metadata = {
            **metadata_strings(metadata),
            "episode_id": episode_id,
            "started_at": as_utc(started_at).isoformat(),
            "started_at_ns": str(start_ns),
            "joint_names": orjson.dumps(list(joint_names)).decode(),
            "object_names": orjson.dumps(list(object_names)).decode(),
            "format": ch.FORMAT_VERSION,
        }
        # Written before any chunk, so even a header-only partial keeps it.
        writer.add_metadata(ch.EPISODE_METADATA, episode_metadata)
        codec = FrameCodec(joint_names, object_names)
        return cls(root, episode_id, relpath, stream, writer, codec, start_ns, max_chunk_duration_s)

    def write_frame(self, frame: RobotFrame) -> None:
        """Records one control tick: poses on ``/tf``, joints, gripper and clamp flags."""
        self._check_open()
        log_time = self._start_ns + round(frame.t_s * 1e9)
        tf, joints, arm = self._codec.encode(frame, log_time)
        writer = self._writer
        writer.add_message(self._tf, log_time, tf, log_time, self.frame_count)
        writer.add_message(self._joints, log_time, joints, log_time, self.frame_count)
        writer.add_message(self._arm, log_time, arm, log_time, self.frame_count)
        self.frame_count += 1
        if self._first_t_s is None:
            self._first_t_s = frame.t_s
        self._last_t_s = frame.t_s
        self._after_write(log_time)

    @staticmethod
    def write_frames(
        recorders: Sequence[EpisodeRecorder], frames: FrameBatch
    ) -> dict[int, Exception]:
        """`write_frame` of row i of ``frames`` to ``recorders[i]``, for every row at once:
        each file gets the bytes ``write_frame`` writes, with one numpy encoding for the
        batch and a few Python steps per row.

        Returns:
            The rows whose frame was recorded but whose chunk could not be written (an
            ``OSError``, say), with the exception: ``write_frame`` would have raised it.

        Raises:
            ValueError: if the batch's rows do not match the recorders (one row per
                recorder, each recorder once, all with the same joint and object names).
            RecordingError: if one of the recorders is finished or aborted.
            Nothing is written when either is raised.
        """
        count = len(recorders)
        if frames.t_s.shape != (count,) or len({id(r) for r in recorders}) != count:
            raise ValueError(
                f"expected one row per recorder, each recorder once: {count} recorders "
                f"({len({id(r) for r in recorders})} distinct), {frames.t_s.shape} rows"
            )
        if count == 0:
            return {}
        first = recorders[0]
        codec, channels = first._codec, first._frame_channels
        for recorder in recorders:
            recorder._check_open()
            if recorder._codec._layouts is not codec._layouts:
                raise ValueError("the recorders of one batch must share joint and object names")
            if recorder._frame_channels != channels:
                raise ValueError("the recorders of one batch must share their frame channels")
        t_s = np.asarray(frames.t_s, dtype=np.float64)
        # round() of each t_s * 1e9 as `write_frame` takes it: rint rounds half to even too.
        log_times = np.array([r._start_ns for r in recorders], dtype=np.int64) + np.rint(
            t_s * 1e9
        ).astype(np.int64)
        sequences = np.array([r.frame_count for r in recorders], dtype=np.int64)
        times, stamps = t_s.tolist(), log_times.tolist()
        failed: dict[int, Exception] = {}
        headers = (
            message_header(channels[0]),
            message_header(channels[1]),
            message_header(channels[2]),
        )
        for group in codec.encode_batch(frames, log_times, headers):
            rows = group.rows
            fill_message_headers(
                group.messages, group.starts, group.sizes, log_times[rows], sequences[rows]
            )
            # Bytes, not views: each file's chunk keeps only its own rows alive.
            data, width, starts = group.messages.tobytes(), group.messages.shape[1], group.starts
            for k, row in enumerate(rows.tolist()):
                recorder, log_time, t = recorders[row], stamps[row], times[row]
                writer = recorder._writer
                writer.add_message_records(
                    data[k * width : (k + 1) * width], channels, log_time, starts
                )
                recorder.frame_count += 1
                if recorder._first_t_s is None:
                    recorder._first_t_s = t
                recorder._last_t_s = t
                try:  # `_after_write`, inlined: this loop runs for every robot's frame
                    if writer.close_chunk_if_due(log_time, recorder._chunk_age_limit_ns):
                        recorder._chunk_age_limit_ns = recorder._next_chunk_age_limit()
                except Exception as exc:  # this file's chunk; the other rows go on
                    failed[row] = exc
        return failed

    def write_command(
        self,
        t_s: float,
        seq: int,
        session: str,
        arrival_time_s: float,
        payload: Mapping[str, Any],
    ) -> None:
        """Records a command applied at simulation time ``t_s`` [s].

        Args:
            seq: the sender's sequence number.
            session: teleop or policy session id.
            arrival_time_s: when the shard received it, on the shard's clock [s].
            payload: the command as applied (JSON-serializable; numpy arrays allowed).
        """
        self._check_open()
        data = command_message(t_s, seq, session, arrival_time_s, payload)
        self.write_command_message(t_s, seq, data)

    def write_command_message(self, t_s: float, seq: int, message: bytes) -> None:
        """`write_command` of a command already encoded by `command_message`: the same bytes.

        Args:
            t_s: the ``t_s`` the message was encoded with, in [s].
            seq: its ``seq``.
            message: ``command_message(t_s, seq, ...)``.
        """
        self._check_open()
        log_time = self._start_ns + round(t_s * 1e9)
        self._writer.add_message(self._commands, log_time, message, log_time, seq & 0xFFFFFFFF)
        self._after_write(log_time)

    def write_event(self, t_s: float, kind: str, data: Mapping[str, Any]) -> None:
        """Records a task event at simulation time ``t_s`` [s] on its kind's channel.

        Kinds: ``subtask`` (marker), ``outcome``, ``intervention``, ``mode``. Each event is
        also written to ``/log`` as a readable line.

        Raises:
            ValueError: for an unknown kind.
        """
        self._check_open()
        check_event_kind(kind)
        channel = self._events[kind]
        log_time = self._start_ns + round(t_s * 1e9)
        body = orjson.dumps({"t_s": t_s, "kind": kind, "data": data}, option=_NUMPY)
        self._writer.add_message(channel, log_time, body, log_time)
        sec, nsec = divmod(log_time, 1_000_000_000)
        line = {
            "timestamp": {"sec": sec, "nsec": nsec},
            "level": _LOG_INFO,
            "message": f"{kind}: {orjson.dumps(data, option=_NUMPY).decode()}",
            "name": self.episode_id,
            "file": "",
            "line": 0,
        }
        self._writer.add_message(self._log, log_time, orjson.dumps(line), log_time)
        if kind == "outcome":
            self._outcome = str(data.get("outcome", "")) or None
        self._after_write(log_time)

    def write_image(self, t_s: float, camera_name: str, image: bytes, format: str) -> None:
        """Records a compressed camera frame (``format`` jpeg, png, webp or avif).

        Raises:
            ValueError: for another format.
        """
        self._check_open()
        if format not in ch.IMAGE_FORMATS:
            raise ValueError(f"image format {format!r} is not one of {list(ch.IMAGE_FORMATS)}")
        topic = ch.camera_topic(camera_name)
        channel = self._topic_ids.get(topic) or self._channel(topic, "foxglove.CompressedImage")
        log_time = self._start_ns + round(t_s * 1e9)
        sec, nsec = divmod(log_time, 1_000_000_000)
        message = {
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": camera_name,
            "data": base64.b64encode(image).decode(),
            "format": format,
        }
        self._writer.add_message(channel, log_time, orjson.dumps(message), log_time)
        self._after_write(log_time)

    def write_raw_image(self, t_s: float, camera_name: str, rgb: np.ndarray) -> None:
        """Records an uncompressed (H, W, 3) uint8 RGB camera frame."""
        self._check_open()
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
        topic = ch.camera_topic(camera_name, raw=True)
        channel = self._topic_ids.get(topic) or self._channel(topic, "foxglove.RawImage")
        log_time = self._start_ns + round(t_s * 1e9)
        sec, nsec = divmod(log_time, 1_000_000_000)
        height, width, _ = rgb.shape
        message = {
            "timestamp": {"sec": sec, "nsec": nsec},
            "frame_id": camera_name,
            "width": width,
            "height": height,
            "encoding": "rgb8",
            "step": width * 3,
            "data": base64.b64encode(np.ascontiguousarray(rgb).tobytes()).decode(),
        }
        self._writer.add_message(channel, log_time, orjson.dumps(message), log_time)
        self._after_write(log_time)

    def finish(self, outcome: str | None = None) -> RecordedFile:
        """Closes the episode: writes the outcome and the summary, fsyncs, renames to ``.mcap``.

        Args:
            outcome: e.g. "success" or "failure"; written as an ``outcome`` event at the last
                frame unless an outcome event was written already (whose value then stands
                when ``outcome`` is None).
        """
        self._check_open()
        if outcome is not None and self._outcome is None:
            self.write_event(self._last_t_s, "outcome", {"outcome": outcome})
        outcome = outcome or self._outcome
        self._writer.add_metadata(
            ch.EPISODE_END_METADATA,
            {
                "outcome": outcome or "",
                "ended_at": dt.datetime.now(dt.UTC).isoformat(),
                "frame_count": str(self.frame_count),
                "duration_s": repr(self.duration_s),
            },
        )
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        self._closed = True
        os.rename(self.partial_path, self.path)
        fsync_directory(self.path.parent)
        return RecordedFile(
            episode_id=self.episode_id,
            path=self.path.resolve(),
            relpath=self.relpath,
            bytes=self._writer.bytes_written,
            sha256=self._writer.sha256_hex,
            frame_count=self.frame_count,
            message_count=self._writer.message_count,
            duration_s=self.duration_s,
            outcome=outcome,
        )

    def abort(self) -> None:
        """Discards the episode: closes and deletes the partial file. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stream.close()
        self.partial_path.unlink(missing_ok=True)

    @property
    def duration_s(self) -> float:
        """Time between the first and the last recorded frame in [s]."""
        return 0.0 if self._first_t_s is None else self._last_t_s - self._first_t_s

    def _channel(self, topic: str, schema_name: str) -> int:
        schema_id = self._schema_ids.get(schema_name)
        if schema_id is None:
            encoding, data = ch.schema_record(schema_name)
            schema_id = self._writer.register_schema(schema_name, encoding, data)
            self._schema_ids[schema_name] = schema_id
        channel_id = self._writer.register_channel(
            topic, ch.message_encoding(schema_name), schema_id
        )
        self._topic_ids[topic] = channel_id
        return channel_id

    def _after_write(self, log_time: int) -> None:
        if self._writer.close_chunk_if_due(log_time, self._chunk_age_limit_ns):
            self._chunk_age_limit_ns = self._next_chunk_age_limit()

    def _next_chunk_age_limit(self) -> int:
        return int(self._max_chunk_duration_ns * self._chunk_ages.uniform(0.5, 1.0))

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(f"episode {self.episode_id} is already finished or aborted")
