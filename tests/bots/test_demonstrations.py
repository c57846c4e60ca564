"""Recorded bot demonstrations: files like the fleet's, whose fumbles the ground truth finds."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

from backend.labeling.ground_truth import track_moments
from bots.demonstrations import record_demonstration
from bots.style import OperatorStyle, clumsy_style
from sim_fleet.episode_reader import read_episode
from sim_fleet.world import World

CLUMSY = OperatorStyle(speed=1.5, regrasp_probability=0.3, failure_probability=0.0)


def test_the_fumbles_a_bot_made_are_the_ones_found_in_its_recorded_tracks(tmp_path: Path) -> None:
    world = World(1, control_hz=50.0)
    fumbled = 0
    for seed in range(3):
        demo = record_demonstration(
            world,
            tmp_path,
            f"demo{seed}",
            "pick_place",
            CLUMSY,
            seed=seed,
            tutor_id=7,
            started_at=dt.datetime(2026, 3, 1, tzinfo=dt.UTC),
        )
        episode = read_episode(tmp_path / demo.finished["file_path"])
        assert episode.metadata["tutor"] == "7" and episode.outcome == demo.finished["outcome"]
        assert demo.finished["frame_count"] == episode.frame_count
        moments = track_moments(
            episode.t_s, episode.gripper, episode.object_pos, episode.target_pos
        )
        assert sum(m.kind == "fumble" for m in moments) == demo.fumbles, moments
        assert sum(m.kind in ("grasp", "clean_grasp") for m in moments) >= 1
        fumbled += demo.fumbles
    assert fumbled > 0, "no seed fumbled: the test checks nothing"


def test_clumsy_operators_record_slower_episodes_with_more_fumbles(tmp_path: Path) -> None:
    """The low-quality half of the mixed-quality experiment is really worse: on the same
    seeds, clumsy styles take longer and fumble more than an average operator."""
    world = World(1, control_hz=50.0)
    durations: dict[str, list[float]] = {"average": [], "clumsy": []}
    fumbles = {"average": 0, "clumsy": 0}
    for seed in range(4):
        for kind, style in (("average", OperatorStyle()), ("clumsy", clumsy_style(seed))):
            demo = record_demonstration(
                world,
                tmp_path,
                f"{kind}{seed}",
                "pick_place",
                style,
                seed=seed,
                tutor_id=None,
                started_at=dt.datetime(2026, 3, 1, tzinfo=dt.UTC),
            )
            durations[kind].append(read_episode(tmp_path / demo.finished["file_path"]).t_s[-1])
            fumbles[kind] += demo.fumbles
    assert min(durations["clumsy"]) > max(durations["average"]), durations
    assert fumbles["clumsy"] > fumbles["average"], fumbles
