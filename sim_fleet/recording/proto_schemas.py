"""Protobuf schemas (``FileDescriptorSet`` bytes) of the per-frame channels.

Foxglove decodes a protobuf channel with the descriptor set stored in the file and recognizes
its own types by full name, so ``foxglove.FrameTransforms`` and ``foxglove.JointStates`` here
mirror Foxglove's published field names and numbers (https://docs.foxglove.dev/docs/sdk/schemas).
Only the fields the recorder writes are declared; the wire format is the same either way.
``dfactory.ArmStatus`` is the project's own per-arm status message.
"""

from __future__ import annotations

from functools import cache

from google.protobuf import descriptor_pb2, timestamp_pb2

_Field = descriptor_pb2.FieldDescriptorProto
_TIMESTAMP_FILE = "google/protobuf/timestamp.proto"


def _message(
    name: str, fields: list[tuple[str, int, int, str, bool]]
) -> descriptor_pb2.DescriptorProto:
    """A message of (name, number, type, message type name, repeated) fields.

    Message type names are fully qualified with a leading dot, as descriptors require.
    """
    message = descriptor_pb2.DescriptorProto(name=name)
    for field_name, number, field_type, type_name, repeated in fields:
        field = message.field.add(
            name=field_name,
            number=number,
            type=field_type,
            label=_Field.LABEL_REPEATED if repeated else _Field.LABEL_OPTIONAL,
            json_name=field_name,
        )
        if type_name:
            field.type_name = type_name
    return message


def _optional_doubles(message: descriptor_pb2.DescriptorProto, names: list[str]) -> None:
    """Marks fields as proto3 ``optional`` (explicit presence), like Foxglove's JointState."""
    for field in message.field:
        if field.name in names:
            field.proto3_optional = True
            field.oneof_index = len(message.oneof_decl)
            message.oneof_decl.add(name=f"_{field.name}")


def _file(
    name: str, package: str, messages: list[descriptor_pb2.DescriptorProto], deps: list[str]
) -> descriptor_pb2.FileDescriptorProto:
    file = descriptor_pb2.FileDescriptorProto(name=name, package=package, syntax="proto3")
    file.dependency.extend(deps)
    file.message_type.extend(messages)
    return file


def _timestamp_file() -> descriptor_pb2.FileDescriptorProto:
    file = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(file)
    return file


_DOUBLE = _Field.TYPE_DOUBLE
_MESSAGE = _Field.TYPE_MESSAGE


def _foxglove_files() -> dict[str, descriptor_pb2.FileDescriptorProto]:
    ts = ".google.protobuf.Timestamp"
    vector3 = _message(
        "Vector3", [(axis, i + 1, _DOUBLE, "", False) for i, axis in enumerate("xyz")]
    )
    quaternion = _message(
        "Quaternion", [(axis, i + 1, _DOUBLE, "", False) for i, axis in enumerate("xyzw")]
    )
    frame_transform = _message(
        "FrameTransform",
        [
            ("timestamp", 1, _MESSAGE, ts, False),
            ("parent_frame_id", 2, _Field.TYPE_STRING, "", False),
            ("child_frame_id", 3, _Field.TYPE_STRING, "", False),
            ("translation", 4, _MESSAGE, ".foxglove.Vector3", False),
            ("rotation", 5, _MESSAGE, ".foxglove.Quaternion", False),
        ],
    )
    frame_transforms = _message(
        "FrameTransforms", [("transforms", 1, _MESSAGE, ".foxglove.FrameTransform", True)]
    )
    joint_state = _message(
        "JointState",
        [
            ("name", 1, _Field.TYPE_STRING, "", False),
            ("position", 2, _DOUBLE, "", False),
            ("velocity", 3, _DOUBLE, "", False),
            ("acceleration", 4, _DOUBLE, "", False),
            ("effort", 5, _DOUBLE, "", False),
        ],
    )
    _optional_doubles(joint_state, ["position", "velocity", "acceleration", "effort"])
    joint_states = _message(
        "JointStates",
        [
            ("timestamp", 1, _MESSAGE, ts, False),
            ("joints", 2, _MESSAGE, ".foxglove.JointState", True),
        ],
    )
    return {
        "foxglove/Vector3.proto": _file("foxglove/Vector3.proto", "foxglove", [vector3], []),
        "foxglove/Quaternion.proto": _file(
            "foxglove/Quaternion.proto", "foxglove", [quaternion], []
        ),
        "foxglove/FrameTransform.proto": _file(
            "foxglove/FrameTransform.proto",
            "foxglove",
            [frame_transform],
            ["foxglove/Quaternion.proto", "foxglove/Vector3.proto", _TIMESTAMP_FILE],
        ),
        "foxglove/FrameTransforms.proto": _file(
            "foxglove/FrameTransforms.proto",
            "foxglove",
            [frame_transforms],
            ["foxglove/FrameTransform.proto"],
        ),
        "foxglove/JointState.proto": _file(
            "foxglove/JointState.proto", "foxglove", [joint_state], []
        ),
        "foxglove/JointStates.proto": _file(
            "foxglove/JointStates.proto",
            "foxglove",
            [joint_states],
            ["foxglove/JointState.proto", _TIMESTAMP_FILE],
        ),
    }


def _arm_status_file() -> descriptor_pb2.FileDescriptorProto:
    arm_status = _message(
        "ArmStatus",
        [
            ("timestamp", 1, _MESSAGE, ".google.protobuf.Timestamp", False),
            # Index 0 left arm, 1 right arm. Opening in [0, 1], 0 closed, 1 fully open.
            ("gripper_opening", 2, _DOUBLE, "", True),
            # True where the arm's target was clamped to the workspace this tick.
            ("target_clamped", 3, _Field.TYPE_BOOL, "", True),
        ],
    )
    return _file("dfactory/ArmStatus.proto", "dfactory", [arm_status], [_TIMESTAMP_FILE])


_ROOT_FILES = {
    "foxglove.FrameTransforms": "foxglove/FrameTransforms.proto",
    "foxglove.JointStates": "foxglove/JointStates.proto",
    "dfactory.ArmStatus": "dfactory/ArmStatus.proto",
}
PROTOBUF_SCHEMAS = tuple(_ROOT_FILES)


@cache
def descriptor_set(schema_name: str) -> bytes:
    """Serialized ``FileDescriptorSet`` for ``schema_name``, with its dependencies first.

    Raises:
        KeyError: for a name outside ``PROTOBUF_SCHEMAS``.
    """
    files = {
        _TIMESTAMP_FILE: _timestamp_file(),
        **_foxglove_files(),
        "dfactory/ArmStatus.proto": _arm_status_file(),
    }
    ordered: list[descriptor_pb2.FileDescriptorProto] = []

    def add(name: str) -> None:
        if any(f.name == name for f in ordered):
            return
        for dependency in files[name].dependency:
            add(dependency)
        ordered.append(files[name])

    add(_ROOT_FILES[schema_name])
    serialized: bytes = descriptor_pb2.FileDescriptorSet(file=ordered).SerializeToString()
    return serialized
