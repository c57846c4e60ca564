"""The fleet bus contract: what parses, and what a malformed message is told."""

from __future__ import annotations

import orjson
import pytest

from sim_fleet import bus, contract


def _entry(kind: str, body: object) -> dict[bytes, bytes]:
    return {b"kind": kind.encode(), b"body": orjson.dumps(body)}


def test_a_control_request_round_trips_through_its_stream_entry() -> None:
    request = contract.Assign(task="pick_place", seed=3, session="S1", tutor_id=7)
    fields = contract.to_fields(request)
    parsed = contract.parse_control({k.encode(): v for k, v in fields.items()})
    assert parsed == request


def test_a_reset_without_a_task_keeps_the_robots_and_one_with_none_parks() -> None:
    keep = contract.parse_control(_entry("reset", {"reason": "fault"}))
    park = contract.parse_control(_entry("reset", {"task": None}))
    assert isinstance(keep, contract.Reset) and keep.keeps_task
    assert isinstance(park, contract.Reset) and not park.keeps_task
    sent = bus.encode_control("reset", reason="fault")
    assert "task" not in orjson.loads(sent["body"])


@pytest.mark.parametrize(
    ("fields", "says"),
    [
        (_entry("assign", {"task": 3}), "assign: task: Input should be a valid string"),
        (_entry("assign", {"task": "pick_place", "seed": "5"}), "seed: Input should be"),
        (_entry("assign", {"task": "pick_place", "sede": 5}), "sede: Extra inputs"),
        (_entry("stop_episode", {"outcome": "great"}), "outcome: Input should be 'success'"),
        (_entry("takeover", {}), "takeover: session: Field required"),
        (_entry("handback", {"session": "S", "action": "end", "outcome": None}), "outcome"),
        (_entry("launch", {}), "unknown kind 'launch'; expected one of ("),
        ({b"kind": b"hold"}, "hold: the entry has no body"),
        ({b"kind": b"hold", b"body": b"{nope"}, "hold: the body is not JSON"),
        ({b"kind": b"hold", b"body": b"[1]"}, "hold: the body is not a JSON object"),
    ],
)
def test_a_malformed_control_request_names_the_field_and_what_was_expected(
    fields: dict[bytes, bytes], says: str
) -> None:
    with pytest.raises(contract.ContractError) as raised:
        contract.parse_control(fields)
    assert says in str(raised.value)


def test_a_malformed_request_is_refused_before_it_is_sent() -> None:
    with pytest.raises(contract.ContractError, match="seed: Input should be a valid integer"):
        bus.encode_control("assign", task="pick_place", seed=1.5)


def test_an_event_parses_into_its_model_and_ignores_fields_it_does_not_know() -> None:
    event = contract.parse_event(
        _entry(
            "episode_finished",
            {
                "episode_id": "e1",
                "robot_id": "s00-r000",
                "outcome": "success",
                "subtasks_detected": [{"name": "grasp", "t_s": 1.5}],
                "added_later": True,
            },
        )
    )
    assert isinstance(event, contract.EpisodeFinished)
    assert event.subtasks_detected == [contract.DetectedSubtask(name="grasp", t_s=1.5)]
    assert event.file_path is None and event.frame_count == 0


@pytest.mark.parametrize(
    ("fields", "says"),
    [
        (_entry("episode_started", {"episode_id": "e1"}), "robot_id: Field required"),
        (_entry("fault", {"robot_id": "s00-r000", "reason": "x", "at": "now"}), "at: Input"),
        (
            _entry("episode_finished", {"episode_id": "e1", "robot_id": "r", "bytes": "many"}),
            "bytes: Input should be a valid integer",
        ),
        (
            _entry("intervention", {"robot_id": "r", "episode_id": "e", "phase": "middle"}),
            "phase: Input should be 'start' or 'end'",
        ),
        (_entry("episode_exploded", {}), "unknown kind 'episode_exploded'"),
    ],
)
def test_a_malformed_event_names_the_field_and_what_was_expected(
    fields: dict[bytes, bytes], says: str
) -> None:
    with pytest.raises(contract.ContractError) as raised:
        contract.parse_event(fields)
    assert says in str(raised.value)


def test_encode_event_refuses_an_event_that_would_be_dropped() -> None:
    with pytest.raises(contract.ContractError, match="episode_id: Field required"):
        bus.encode_event("episode_started", robot_id="s00-r000")
