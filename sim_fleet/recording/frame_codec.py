"""Encodes a ``RobotFrame`` into the three protobuf messages of one recorded frame, and
decodes many of them at once, with numpy and no per-field Python work.

The message layout is fixed once the joint and object names are known. The only part that
changes length from frame to frame is the timestamp (its fields are varints), so for each
timestamp length there is one byte template with known offsets for the timestamp bytes, the
doubles and the bools. Encoding is one numpy gather from the template, the timestamp and the
frame's numbers. A batch of frames (``encode_batch``) is encoded per timestamp length into
rows of a reused buffer whose constant bytes are written once: the doubles go in as 8-byte
words, the timestamps' varints byte by byte. Decoding groups messages by length, views them
as a 2-D byte array and gathers the numbers back. The bytes are ordinary protobuf
(explicitly written zeros are valid), readable by any decoder with the descriptors of
``proto_schemas``.

Numbers are rounded to float32 before they are stored as doubles (7 significant digits:
0.1 µm at 1 m, 1e-7 rad), far below simulation noise; zstd then drops the zeroed low mantissa
bytes, which makes files markedly smaller.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import NamedTuple

import numpy as np

from sim_fleet.frames import FrameBatch, RobotFrame
from sim_fleet.recording.channels import EE_FRAMES, TARGET_FRAMES, WORLD_FRAME

_I64, _LEN = 1, 2  # protobuf wire types of doubles and of length-delimited fields
# Timestamp body lengths to expect: two tags, 1-10 byte seconds, 1-5 byte nanos.
_STAMP_LENGTHS = range(4, 18)


# Varints of at most 5 bytes: the seconds and nanos of any int64 time in [ns] >= 0.
_VARINT_LIMITS = np.array([1 << 7, 1 << 14, 1 << 21, 1 << 28], dtype=np.uint64)
_VARINT_SHIFTS = np.array([0, 7, 14, 21, 28], dtype=np.uint64)


def _stamp_varints(log_times_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The seconds and nanos varints of (n,) times in [ns], >= 0: (n, 2, 5) uint8 bytes
    (zero-padded past each varint's end) and the (n,) lengths of each, in [bytes]."""
    if log_times_ns.size and log_times_ns.min() < 0:
        raise ValueError(f"log times must be >= 0 ns, got {int(log_times_ns.min())}")
    values = np.stack(np.divmod(log_times_ns, 1_000_000_000), axis=1).astype(np.uint64)
    lengths = 1 + np.searchsorted(_VARINT_LIMITS, values, side="right")  # (n, 2)
    groups = ((values[..., None] >> _VARINT_SHIFTS) & 0x7F).astype(np.uint8)
    # The continuation bit on every byte but the last.
    groups |= (np.arange(5) < (lengths - 1)[..., None]).astype(np.uint8) << 7
    return groups, lengths[:, 0], lengths[:, 1]


class EncodedFrames(NamedTuple):
    """Frames of a batch whose timestamps have one length, encoded.

    Attributes:
        rows: (G,) indexes of the frames in the batch.
        messages: (G, W) uint8: each frame's ``/tf``, ``/joint_states`` and ``/arm_status``
            messages, each behind its prefix, joined; rows of the codec's own buffer, valid
            (and writable) until its next ``encode_batch``.
        starts: where each message's prefix starts in a row, in [bytes].
        sizes: the length of each message (without its prefix) in [bytes].
    """

    rows: np.ndarray
    messages: np.ndarray
    starts: tuple[int, ...]
    sizes: tuple[int, ...]


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _tag(number: int, wire_type: int) -> bytes:
    return _varint(number << 3 | wire_type)


def timestamp_body(log_time_ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` body for a time in [ns]: seconds and nanos fields."""
    sec, nsec = divmod(log_time_ns, 1_000_000_000)
    return b"\x08" + _varint(sec) + b"\x10" + _varint(nsec)


@dataclass
class _Piece:
    """Protobuf bytes under construction, with the offsets of the per-frame slots."""

    data: bytearray = field(default_factory=bytearray)
    stamps: list[int] = field(default_factory=list)  # offsets of timestamp bodies
    doubles: list[int] = field(default_factory=list)  # offsets of doubles, in message order
    bools: list[int] = field(default_factory=list)  # offsets of one-byte bools, in order

    def extend(self, *others: _Piece) -> _Piece:
        for other in others:
            base = len(self.data)
            self.data += other.data
            self.stamps += [base + o for o in other.stamps]
            self.doubles += [base + o for o in other.doubles]
            self.bools += [base + o for o in other.bools]
        return self


def _double(number: int) -> _Piece:
    tag = _tag(number, _I64)
    return _Piece(bytearray(tag + bytes(8)), doubles=[len(tag)])


def _string(number: int, text: str) -> _Piece:
    raw = text.encode()
    return _Piece(bytearray(_tag(number, _LEN) + _varint(len(raw)) + raw))


def _submessage(number: int, *fields: _Piece) -> _Piece:
    body = _Piece().extend(*fields)
    return _Piece(bytearray(_tag(number, _LEN) + _varint(len(body.data)))).extend(body)


def _stamp(stamp_len: int) -> _Piece:
    prefix = _tag(1, _LEN) + _varint(stamp_len)
    return _Piece(bytearray(prefix + bytes(stamp_len)), stamps=[len(prefix)])


def _packed(number: int, count: int, width: int) -> _Piece:
    prefix = _tag(number, _LEN) + _varint(width * count)
    slots = [len(prefix) + width * i for i in range(count)]
    piece = _Piece(bytearray(prefix + bytes(width * count)))
    if width == 8:
        piece.doubles = slots
    else:
        piece.bools = slots
    return piece


@dataclass(frozen=True)
class _Layout:
    """Byte template and slot indexes of one message type at one timestamp length."""

    template: np.ndarray  # (L,) uint8
    stamp_index: np.ndarray  # byte offsets of every copy of the timestamp body
    stamp_copies: int
    double_index: np.ndarray  # (n_doubles * 8,) byte offsets, doubles in message order
    bool_index: np.ndarray  # (n_bools,) byte offsets
    constant_index: np.ndarray  # offsets of the bytes shared by every message

    @classmethod
    def build(cls, piece: _Piece, stamp_len: int) -> _Layout:
        template = np.frombuffer(bytes(piece.data), dtype=np.uint8).copy()
        stamp_index = (
            np.array(piece.stamps, dtype=np.intp)[:, None] + np.arange(stamp_len)
        ).ravel()
        double_index = (np.array(piece.doubles, dtype=np.intp)[:, None] + np.arange(8)).ravel()
        bool_index = np.array(piece.bools, dtype=np.intp)
        variable = np.zeros(template.size, dtype=bool)
        variable[stamp_index] = variable[double_index] = variable[bool_index] = True
        return cls(
            template,
            stamp_index,
            len(piece.stamps),
            double_index,
            bool_index,
            np.flatnonzero(~variable),
        )


class _Layouts(NamedTuple):
    """The layouts of one frame's messages at one timestamp length.

    ``encode_gather`` builds all three messages, joined, in one numpy gather from the source
    vector [joined template | timestamp body | frame numbers as bytes | clamp flags]: every
    output byte names the source byte it copies, so the timestamp is stored once and the
    numbers need no reordering.
    """

    tf: _Layout
    joints: _Layout
    arm: _Layout
    encode_gather: np.ndarray  # (L_tf + L_joints + L_arm,) indexes into the source vector
    joined_template: np.ndarray


class _BatchPlan(NamedTuple):
    """How `FrameCodec.encode_batch` fills rows of prefixed messages whose seconds and
    nanos varints have given lengths: the template (tags and prefixes included), the doubles
    as 8-byte words grouped by their offset mod 8, the varint bytes."""

    template: np.ndarray  # (W,) uint8
    starts: tuple[int, ...]
    sizes: tuple[int, ...]
    columns: np.ndarray  # (n_doubles,) frame number of each double, in residue order
    double_runs: tuple[tuple[int, np.ndarray, slice], ...]  # residue, word slots, of columns
    sec_index: np.ndarray  # (stamp copies, seconds length) byte offsets
    nsec_index: np.ndarray  # (stamp copies, nanos length) byte offsets
    bool_index: np.ndarray


class _Scratch(NamedTuple):
    """Rows a codec encodes batches into: constant bytes are written once, and the unaligned
    word views of the doubles are built once."""

    plan: _BatchPlan
    rows: np.ndarray  # (capacity, W) uint8
    words: tuple[np.ndarray, ...]  # per double run: (capacity, n) uint64 view of ``rows``


@cache
def _shared_batch_plans(
    joint_names: tuple[str, ...], object_names: tuple[str, ...]
) -> dict[tuple[int, int, tuple[bytes, bytes, bytes]], _BatchPlan]:
    return {}


@cache
def _shared_layouts(
    joint_names: tuple[str, ...], object_names: tuple[str, ...]
) -> dict[int, _Layouts]:
    return {}


class FrameCodec:
    """Encodes and decodes the ``/tf``, ``/joint_states`` and ``/arm_status`` messages of
    one robot with fixed joint and object names.

    Args:
        joint_names: names of the ``qpos``/``qvel`` entries, in order.
        object_names: names of the ``object_pos``/``object_quat`` rows, in order.
    """

    def __init__(self, joint_names: Sequence[str], object_names: Sequence[str]) -> None:
        self.joint_names = tuple(joint_names)
        self.object_names = tuple(object_names)
        self.pose_names = (*EE_FRAMES, *TARGET_FRAMES, *self.object_names)
        n_poses, n_joints = len(self.pose_names), len(self.joint_names)
        # Frame numbers, concatenated: positions (n_poses, 3), quaternions (n_poses, 4) wxyz,
        # qpos (n_joints,), qvel (n_joints,), gripper (2,).
        quat0 = 3 * n_poses
        qpos0 = quat0 + 4 * n_poses
        gripper0 = qpos0 + 2 * n_joints
        self._numbers_len = gripper0 + 2
        pose = np.arange(n_poses)[:, None]
        tf_order = np.hstack(
            # Foxglove quaternions are (x, y, z, w); MuJoCo's are (w, x, y, z).
            (3 * pose + np.arange(3), quat0 + 4 * pose + np.array([1, 2, 3, 0]))
        )
        joint = np.arange(n_joints)[:, None]
        joint_order = qpos0 + joint + np.array([0, n_joints])  # position, velocity
        # Index into the frame numbers of each double, in the order the messages hold them.
        self._message_order = np.concatenate(
            (tf_order.ravel(), joint_order.ravel(), [gripper0, gripper0 + 1])
        )
        # Shared by every codec with these names: a shard's recorders build them once.
        self._layouts = _shared_layouts(self.joint_names, self.object_names)
        self._stamp_sec = -1
        self._stamp_sec_bytes = b""
        self._nsec_varints: dict[int, bytes] = {}
        # Per message kind: message size -> timestamp length, for decoding.
        self._stamp_len_by_size: dict[str, dict[int, int]] | None = None
        # Rows to encode batches into, per (seconds length, nanos length, row width).
        self._scratch: dict[tuple[int, int, int], _Scratch] = {}

    def encode(self, frame: RobotFrame, log_time_ns: int) -> tuple[bytes, bytes, bytes]:
        """Returns the ``/tf``, ``/joint_states`` and ``/arm_status`` messages of ``frame``.

        Raises:
            ValueError: if the frame's arrays do not match the joint and object names.
        """
        numbers = np.concatenate(
            (
                frame.ee_pos.ravel(),
                frame.target_pos.ravel(),
                frame.object_pos.ravel(),
                frame.ee_quat.ravel(),
                frame.target_quat.ravel(),
                frame.object_quat.ravel(),
                frame.qpos,
                frame.qvel,
                frame.gripper,
            )
        )
        if numbers.size != self._numbers_len:
            raise ValueError(
                f"frame has {numbers.size} numbers, expected {self._numbers_len} for "
                f"{len(self.joint_names)} joints and {len(self.object_names)} objects"
            )
        stamp = self._timestamp_body(log_time_ns)
        layouts = self._layouts_for(len(stamp))
        source = np.concatenate(
            (
                layouts.joined_template,
                np.frombuffer(stamp, dtype=np.uint8),
                numbers.astype(np.float32).astype(np.float64).view(np.uint8),
                frame.clamped.astype(np.uint8),
            )
        )
        data = source[layouts.encode_gather].tobytes()
        tf_end = layouts.tf.template.size
        joints_end = tf_end + layouts.joints.template.size
        return data[:tf_end], data[tf_end:joints_end], data[joints_end:]

    def encode_batch(
        self,
        frames: FrameBatch,
        log_times_ns: np.ndarray,
        prefixes: tuple[bytes, bytes, bytes] = (b"", b"", b""),
    ) -> list[EncodedFrames]:
        """`encode` of every frame of ``frames`` at once, row i at ``log_times_ns[i]`` [ns]:
        the same bytes, in one group per timestamp length.

        Args:
            frames: n frames.
            log_times_ns: (n,) int64 log times in [ns], >= 0.
            prefixes: bytes put in front of the ``/tf``, ``/joint_states`` and
                ``/arm_status`` message of every row (a record header the caller fills in).

        Raises:
            ValueError: if the batch's arrays do not match the joint and object names.
        """
        count = frames.t_s.shape[0]
        numbers = np.concatenate(
            [
                np.asarray(a).reshape(count, -1)
                for a in (
                    frames.ee_pos,
                    frames.target_pos,
                    frames.object_pos,
                    frames.ee_quat,
                    frames.target_quat,
                    frames.object_quat,
                    frames.qpos,
                    frames.qvel,
                    frames.gripper,
                )
            ],
            axis=1,
        )
        if numbers.shape[1] != self._numbers_len:
            raise ValueError(
                f"frames have {numbers.shape[1]} numbers, expected {self._numbers_len} for "
                f"{len(self.joint_names)} joints and {len(self.object_names)} objects"
            )
        words = numbers.astype(np.float32).astype(np.float64).view(np.uint64)
        clamped = np.asarray(frames.clamped).reshape(count, 2).astype(np.uint8)
        varints, sec_lens, nsec_lens = _stamp_varints(np.asarray(log_times_ns, dtype=np.int64))
        keys = sec_lens * 8 + nsec_lens
        kinds = np.flatnonzero(np.bincount(keys)).tolist()  # keys < 48; unique() costs more
        groups: list[EncodedFrames] = []
        for key in kinds:
            sec_len, nsec_len = divmod(key, 8)
            rows = np.flatnonzero(keys == key) if len(kinds) > 1 else np.arange(count)
            plan = self._batch_plan(sec_len, nsec_len, prefixes)
            scratch = self._scratch_for(plan, rows.size)
            out = scratch.rows[: rows.size]
            chosen = (
                words[rows[:, None], plan.columns] if len(kinds) > 1 else words[:, plan.columns]
            )
            for (_, slots, part), view in zip(plan.double_runs, scratch.words, strict=True):
                view[: rows.size, slots] = chosen[:, part]
            out[:, plan.sec_index] = varints[rows, None, 0, :sec_len]
            out[:, plan.nsec_index] = varints[rows, None, 1, :nsec_len]
            out[:, plan.bool_index] = clamped[rows]
            groups.append(EncodedFrames(rows, out, plan.starts, plan.sizes))
        return groups

    def _scratch_for(self, plan: _BatchPlan, count: int) -> _Scratch:
        key = (plan.sec_index.shape[1], plan.nsec_index.shape[1], plan.template.size)
        scratch = self._scratch.get(key)
        if scratch is None or scratch.plan is not plan or scratch.rows.shape[0] < count:
            width = plan.template.size
            rows = np.empty(
                (max(count, 2 * (0 if scratch is None else scratch.rows.shape[0])), width),
                dtype=np.uint8,
            )
            rows[:] = plan.template
            words = tuple(
                np.ndarray(
                    (rows.shape[0], (width - residue) // 8),
                    dtype=np.uint64,
                    buffer=rows,
                    offset=residue,
                    strides=(width, 8),
                )
                for residue, _, _ in plan.double_runs
            )
            scratch = self._scratch[key] = _Scratch(plan, rows, words)
        return scratch

    def _batch_plan(
        self, sec_len: int, nsec_len: int, prefixes: tuple[bytes, bytes, bytes]
    ) -> _BatchPlan:
        plans = _shared_batch_plans(self.joint_names, self.object_names)
        plan = plans.get((sec_len, nsec_len, prefixes))
        if plan is None:
            stamp_len = 2 + sec_len + nsec_len
            pieces = (
                self._tf_piece(stamp_len),
                self._joints_piece(stamp_len),
                self._arm_piece(stamp_len),
            )
            joined, starts = _Piece(), []
            for prefix, piece in zip(prefixes, pieces, strict=True):
                starts.append(len(joined.data))
                joined.extend(_Piece(bytearray(prefix)), piece)
            layout = _Layout.build(joined, stamp_len)
            stamps = layout.stamp_index.reshape(-1, stamp_len)
            template = layout.template.copy()
            template[stamps[:, 0]] = 0x08
            template[stamps[:, 1 + sec_len]] = 0x10
            offsets = layout.double_index.reshape(-1, 8)[:, 0]
            order = np.argsort(offsets % 8, kind="stable")
            runs, at = [], 0
            for residue in range(8):
                chosen = order[offsets[order] % 8 == residue]
                if chosen.size:
                    part = slice(at, at + chosen.size)
                    runs.append((residue, (offsets[chosen] - residue) // 8, part))
                    at += chosen.size
            plan = _BatchPlan(
                template=template,
                starts=tuple(starts),
                sizes=tuple(len(piece.data) for piece in pieces),
                columns=self._message_order[order],
                double_runs=tuple(runs),
                sec_index=stamps[:, 1 : 1 + sec_len],
                nsec_index=stamps[:, 2 + sec_len :],
                bool_index=layout.bool_index,
            )
            if len(plans) >= 64:  # a bound, should callers vary their prefixes
                plans.clear()
            plans[(sec_len, nsec_len, prefixes)] = plan
        return plan

    def decode(
        self, tf: Sequence[bytes], joints: Sequence[bytes], arm: Sequence[bytes]
    ) -> dict[str, np.ndarray]:
        """Decodes T frames' messages into arrays (see ``EpisodeData`` for names and shapes).

        Raises:
            ValueError: if a message does not have this codec's layout.
        """
        count = len(tf)
        n_poses, n_joints = len(self.pose_names), len(self.joint_names)
        poses, _ = self._gather_all(tf, "tf")
        values, _ = self._gather_all(joints, "joints")
        gripper, clamped = self._gather_all(arm, "arm")
        poses = poses.reshape(count, n_poses, 7)
        values = values.reshape(count, n_joints, 2)
        # Back to MuJoCo's (w, x, y, z) quaternion order.
        quats = poses[:, :, [6, 3, 4, 5]]
        return {
            "qpos": np.ascontiguousarray(values[:, :, 0]),
            "qvel": np.ascontiguousarray(values[:, :, 1]),
            "ee_pos": np.ascontiguousarray(poses[:, 0:2, :3]),
            "ee_quat": np.ascontiguousarray(quats[:, 0:2]),
            "target_pos": np.ascontiguousarray(poses[:, 2:4, :3]),
            "target_quat": np.ascontiguousarray(quats[:, 2:4]),
            "object_pos": np.ascontiguousarray(poses[:, 4:, :3]),
            "object_quat": np.ascontiguousarray(quats[:, 4:]),
            "gripper": gripper.reshape(count, 2),
            "target_clamped": clamped.reshape(count, 2).astype(bool),
        }

    def _gather_all(self, messages: Sequence[bytes], kind: str) -> tuple[np.ndarray, np.ndarray]:
        """(T, n_doubles) doubles and (T, n_bools) bools of one message kind (tf, joints or
        arm), in input order."""
        if self._stamp_len_by_size is None:
            self._stamp_len_by_size = {
                name: {getattr(self._layouts_for(n), name).template.size: n for n in _STAMP_LENGTHS}
                for name in ("tf", "joints", "arm")
            }
        stamp_len_by_size = self._stamp_len_by_size[kind]
        by_size: dict[int, list[int]] = {}
        for i, message in enumerate(messages):
            by_size.setdefault(len(message), []).append(i)
        sample: _Layout = getattr(self._layouts_for(_STAMP_LENGTHS[0]), kind)
        doubles = np.empty((len(messages), sample.double_index.size // 8), dtype=np.float64)
        bools = np.empty((len(messages), sample.bool_index.size), dtype=np.uint8)
        for size, rows in by_size.items():
            if size not in stamp_len_by_size:
                raise ValueError(
                    f"a {kind} message of {size} bytes does not fit the episode layout"
                )
            layout: _Layout = getattr(self._layouts_for(stamp_len_by_size[size]), kind)
            block = np.frombuffer(b"".join(messages[i] for i in rows), dtype=np.uint8)
            block = block.reshape(len(rows), size)
            constant = layout.constant_index
            if not (block[:, constant] == layout.template[constant]).all():
                raise ValueError(f"{kind} message bytes do not fit the episode layout")
            doubles[rows] = np.ascontiguousarray(block[:, layout.double_index]).view("<f8")
            bools[rows] = block[:, layout.bool_index]
        return doubles, bools

    def _timestamp_body(self, log_time_ns: int) -> bytes:
        """``timestamp_body`` with its two varints cached: the seconds change once a second
        and fixed-rate ticks repeat the same sub-second offsets every second."""
        sec, nsec = divmod(log_time_ns, 1_000_000_000)
        if sec != self._stamp_sec:
            self._stamp_sec = sec
            self._stamp_sec_bytes = b"\x08" + _varint(sec) + b"\x10"
        nsec_bytes = self._nsec_varints.get(nsec)
        if nsec_bytes is None:
            if len(self._nsec_varints) >= 4096:
                self._nsec_varints.clear()
            nsec_bytes = self._nsec_varints[nsec] = _varint(nsec)
        return self._stamp_sec_bytes + nsec_bytes

    def _layouts_for(self, stamp_len: int) -> _Layouts:
        layouts = self._layouts.get(stamp_len)
        if layouts is None:
            tf = self._tf_piece(stamp_len)
            joints = self._joints_piece(stamp_len)
            arm = self._arm_piece(stamp_len)
            joined = _Layout.build(_Piece().extend(tf, joints, arm), stamp_len)
            size = joined.template.size
            gather = np.arange(size)  # constant bytes copy the template
            gather[joined.stamp_index] = size + np.tile(np.arange(stamp_len), joined.stamp_copies)
            numbers0 = size + stamp_len
            gather[joined.double_index] = (
                numbers0 + 8 * self._message_order[:, None] + np.arange(8)
            ).ravel()
            gather[joined.bool_index] = numbers0 + 8 * self._numbers_len + np.arange(2)
            layouts = _Layouts(
                tf=_Layout.build(tf, stamp_len),
                joints=_Layout.build(joints, stamp_len),
                arm=_Layout.build(arm, stamp_len),
                encode_gather=gather,
                joined_template=joined.template,
            )
            self._layouts[stamp_len] = layouts
        return layouts

    def _tf_piece(self, stamp_len: int) -> _Piece:
        """``foxglove.FrameTransforms``: one ``FrameTransform`` per pose, parent ``world``."""
        message = _Piece()
        for name in self.pose_names:
            message.extend(
                _submessage(
                    1,
                    _stamp(stamp_len),
                    _string(2, WORLD_FRAME),
                    _string(3, name),
                    _submessage(4, _double(1), _double(2), _double(3)),
                    _submessage(5, _double(1), _double(2), _double(3), _double(4)),
                )
            )
        return message

    def _joints_piece(self, stamp_len: int) -> _Piece:
        """``foxglove.JointStates``: timestamp, then name, position, velocity per joint."""
        message = _stamp(stamp_len)
        for name in self.joint_names:
            message.extend(_submessage(2, _string(1, name), _double(2), _double(3)))
        return message

    def _arm_piece(self, stamp_len: int) -> _Piece:
        """``dfactory.ArmStatus``: timestamp, packed gripper openings, packed clamp flags."""
        return _stamp(stamp_len).extend(_packed(2, 2, 8), _packed(3, 2, 1))
