"""`RobotSlot`: the control-plane state of one robot, next to its physics in the World."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

from sim_fleet import bus
from sim_fleet.recording.process import RemoteEpisode
from sim_fleet.robot import teleop_mapping
from sim_fleet.tasks.base import TaskProgress
from sim_fleet.tasks.needs_help import HelpDetector

# The states of a robot a session or policy drives (`RobotSlot.driven`).
DRIVEN_STATES = frozenset(("teleop", "policy", "hold"))


@dataclass
class RobotSlot:
    """Control-plane state of one robot, next to its physics in the World."""

    index: int
    robot_id: str
    state: str = "idle"
    task: str | None = None
    seed: int = 0
    session: str | None = None
    tutor_id: int | None = None
    mode: str = "teleop"
    # The deployed policy (mode "policy"): its id and version, recorded with each episode.
    policy_id: str | None = None
    policy_version: str | None = None
    # Sim time the policy drove the current episode in [s] (held time excluded).
    driven_s: float = 0.0
    last_command_tick: int = -1
    episode_id: str | None = None
    recorder: RemoteEpisode | None = None
    progress: TaskProgress | None = None
    last_seq: int = -1
    last_client_t: float = 0.0
    rejected: int = 0
    last_error: str | None = None
    hand: list[teleop_mapping.TeleopState | None] = field(default_factory=lambda: [None, None])
    markers: list[dict[str, Any]] = field(default_factory=list)
    # The tick whose control phase started the episode: that tick's frame predates the reset.
    episode_started_tick: int = -1
    # A command applied since the last published state, which must carry its seq.
    fresh_command: bool = False
    # Publishes owed towards STATE_MIN_HZ; one is due when it reaches 1.
    state_credit: float = 0.0
    # Needs-help detection of a policy episode: (episode id, its detector).
    help: tuple[str, HelpDetector] | None = None
    # The uncertainty the policy runner sent with its latest command (None: not sent).
    policy_uncertainty: float | None = None
    # While a supervisor has taken over (``takeover``): the deployment's session, given
    # back at the hand-back; the slot's ``session`` is then the supervisor's.
    policy_session: str | None = None
    # The current episode had an intervention: it is recorded with mode "supervised".
    supervised: bool = False
    # While idle and nobody's, the robot's physics rests from this tick on (see REST_SETTLE_S).
    rests_from_tick: int = 0

    @functools.cached_property
    def channel(self) -> bytes:
        return bus.state_channel(self.robot_id).encode()

    def driven(self) -> bool:
        return self.state in DRIVEN_STATES

    def policy_fields(self) -> dict[str, str]:
        """``policy_id`` and ``policy_version`` of a policy episode; nothing otherwise."""
        if self.mode != "policy" or self.policy_id is None:
            return {}
        return {"policy_id": self.policy_id, "policy_version": self.policy_version or ""}
