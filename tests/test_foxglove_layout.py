"""The Foxglove layout in docs/foxglove opens a recorded episode: every topic it names is a
channel of a real episode file, and every message path it plots or charts resolves to a value
in that file's messages (joint names, gripper indices, event fields)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bots.demonstrations import record_demonstrations

LAYOUT = Path(__file__).resolve().parents[1] / "docs/foxglove/dfactory-episode-layout.json"
_SEGMENT = re.compile(r"\.(\w+)|\[(\d+)\]|\[:\]\{(\w+)==['\"]([^'\"]*)['\"]\}")


def _paths(layout: dict[str, Any]) -> tuple[set[str], list[str]]:
    """(topics named, message paths) of the layout's panels."""
    topics: set[str] = set()
    paths: list[str] = []
    for panel_id, config in layout["configById"].items():
        kind = panel_id.split("!")[0]
        if kind == "3D":
            topics |= set(config["topics"])
        elif kind in ("Plot", "StateTransitions"):
            paths += [p["value"] for p in config["paths"]]
        elif kind == "RosOut":
            topics.add(config["topicToRender"])
        elif kind == "RawMessages":
            topics.add(config["topicPath"])
        else:
            raise AssertionError(f"a panel this test does not check: {panel_id}")
    return topics, paths


def _resolve(message: Any, rest: str) -> Any:
    """Follow a Foxglove message path (``.field``, ``[i]``, ``[:]{name=='x'}``) in a decoded
    protobuf message or a JSON object."""
    value = message
    for field, index, key, wanted in _SEGMENT.findall(rest):
        if field:
            value = value[field] if isinstance(value, dict) else getattr(value, field)
        elif index:
            value = value[int(index)]
        else:
            matches = [v for v in value if getattr(v, key, None) == wanted]
            assert len(matches) == 1, f"{rest}: {key}=={wanted!r} matches {len(matches)} items"
            value = matches[0]
    assert "".join(m.group(0) for m in _SEGMENT.finditer(rest)) == rest, rest
    return value


def test_the_layouts_topics_and_paths_exist_in_a_recorded_episode(tmp_path: Path) -> None:
    layout = json.loads(LAYOUT.read_text())
    assert isinstance(layout["layout"], dict)
    referenced = {leaf for node in [layout["layout"]] for leaf in _leaves(node)}
    assert referenced == set(layout["configById"]), "every panel is placed, and only those"
    (demo,) = record_demonstrations(tmp_path, 1, ["pick_place"], [None])
    with (tmp_path / str(demo.finished["file_path"])).open("rb") as stream:
        reader = make_reader(stream)
        channels = {c.topic: c for c in reader.get_summary().channels.values()}  # type: ignore[union-attr]
        protobuf = DecoderFactory()
        first: dict[str, Any] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic in first:
                continue
            if channel.message_encoding == "json":
                first[channel.topic] = json.loads(message.data)
            else:
                decode = protobuf.decoder_for(channel.message_encoding, schema)
                assert decode is not None and schema is not None, channel.topic
                first[channel.topic] = decode(message.data)
    topics, paths = _paths(layout)
    for path in paths:
        topic = max((t for t in channels if path.startswith(t + ".")), key=len, default=None)
        assert topic is not None, f"{path} names no topic of the file; it has {sorted(channels)}"
        topics.add(topic)
        if topic in first:  # /task/intervention has no message in a bot's demonstration
            value = _resolve(first[topic], path[len(topic) :])
            assert isinstance(value, float | int | str), f"{path} is not a plottable value"
    assert topics <= set(channels), f"missing: {sorted(topics - set(channels))}"
    assert {"/tf", "/joint_states", "/arm_status", "/task/subtask", "/log"} <= topics


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])
