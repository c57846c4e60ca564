"""Topics, schemas and metadata names of an episode file.

Channels use Foxglove's well-known schemas where one fits, so a file opens in Foxglove with
no plugin; the rest are project schemas. Foxglove recognizes its own types by schema name.

The three per-frame channels are protobuf (descriptors in ``proto_schemas``): they carry
nearly all the bytes and are written and read with numpy templates (``frame_codec``). The
sparse channels are JSON with a JSON Schema, so free-form payloads stay readable.

===================  ========================  ========  ====================================
topic                schema                    encoding  one message per
===================  ========================  ========  ====================================
/tf                  foxglove.FrameTransforms  protobuf  frame: end effectors, targets and
                                                         objects, parent frame ``world``
/joint_states        foxglove.JointStates      protobuf  frame: each joint's position, velocity
/arm_status          dfactory.ArmStatus        protobuf  frame: gripper opening, clamp flags
/commands            dfactory.Command          json      applied operator or policy command
/task/subtask        dfactory.EpisodeEvent     json      subtask marker
/task/outcome        dfactory.EpisodeEvent     json      outcome (success / failure / ...)
/task/intervention   dfactory.EpisodeEvent     json      supervisor intervention start or end
/control_mode        dfactory.EpisodeEvent     json      control mode change
/log                 foxglove.Log              json      event, as a readable line
/camera/{name}       foxglove.CompressedImage  json      camera frame (JPEG / PNG), if enabled
/camera/{name}/raw   foxglove.RawImage         json      raw RGB camera frame, if enabled
===================  ========================  ========  ====================================
"""

from __future__ import annotations

from typing import Any

import orjson

from sim_fleet.recording.proto_schemas import PROTOBUF_SCHEMAS, descriptor_set

FORMAT_VERSION = "dfactory.episode/1"
WORLD_FRAME = "world"
EE_FRAMES = ("left_ee", "right_ee")
TARGET_FRAMES = ("left_target", "right_target")

TF_TOPIC = "/tf"
JOINT_STATES_TOPIC = "/joint_states"
ARM_STATUS_TOPIC = "/arm_status"
COMMANDS_TOPIC = "/commands"
LOG_TOPIC = "/log"
FRAME_TOPICS = (TF_TOPIC, JOINT_STATES_TOPIC, ARM_STATUS_TOPIC)

# Event kind -> topic. Kinds outside this table are refused so that every event has a home.
EVENT_TOPICS = {
    "subtask": "/task/subtask",
    "outcome": "/task/outcome",
    "intervention": "/task/intervention",
    "mode": "/control_mode",
}

# Metadata record names.
EPISODE_METADATA = "episode"
EPISODE_END_METADATA = "episode_end"
RECOVERY_METADATA = "recovery"

IMAGE_FORMATS = ("jpeg", "png", "webp", "avif")


def camera_topic(camera_name: str, raw: bool = False) -> str:
    """Topic of a camera's frames: ``/camera/{name}`` or ``/camera/{name}/raw``."""
    return f"/camera/{camera_name}/raw" if raw else f"/camera/{camera_name}"


_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string", "enum": list(IMAGE_FORMATS)},
        },
    },
    "foxglove.RawImage": {
        "title": "foxglove.RawImage",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer"},
            "height": {"type": "integer"},
            "encoding": {"type": "string"},
            "step": {"type": "integer"},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
    },
    "foxglove.Log": {
        "title": "foxglove.Log",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
        },
    },
    "dfactory.Command": {
        "title": "dfactory.Command",
        "description": "A command applied to the robot at t_s.",
        "type": "object",
        "properties": {
            "t_s": {"type": "number", "description": "simulation time of application [s]"},
            "seq": {"type": "integer", "description": "sender's sequence number"},
            "session": {"type": "string", "description": "teleop or policy session id"},
            "arrival_time_s": {"type": "number", "description": "arrival at the shard [s]"},
            "payload": {"type": "object"},
        },
    },
    "dfactory.EpisodeEvent": {
        "title": "dfactory.EpisodeEvent",
        "description": "A task event: subtask marker, outcome, intervention or mode change.",
        "type": "object",
        "properties": {
            "t_s": {"type": "number", "description": "simulation time of the event [s]"},
            "kind": {"type": "string", "enum": list(EVENT_TOPICS)},
            "data": {"type": "object"},
        },
    },
}


def schema_record(name: str) -> tuple[str, bytes]:
    """(schema encoding, schema data) of ``name`` as stored in the file's schema record."""
    if name in PROTOBUF_SCHEMAS:
        return "protobuf", descriptor_set(name)
    return "jsonschema", orjson.dumps(SCHEMAS[name])


def message_encoding(schema_name: str) -> str:
    """The channel message encoding that goes with a schema: protobuf or json."""
    return "protobuf" if schema_name in PROTOBUF_SCHEMAS else "json"
