"""The ground truth: quality bounded and monotone as documented; moments found in tracks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.labeling.ground_truth import (
    QualityFactors,
    assess_episode,
    episode_quality,
    quality_from_factors,
    subtask_qualities,
    thumbs_moments,
    track_moments,
)

FPS = 50.0
TABLE_Z = 0.75

factors = st.builds(
    QualityFactors,
    success=st.booleans(),
    subtasks_done=st.integers(0, 5),
    subtask_count=st.integers(0, 5),
    duration_s=st.floats(0, 600),
    nominal_s=st.floats(0, 120),
    fumbles=st.integers(0, 10),
    drops=st.integers(0, 10),
    idle_fraction=st.floats(0, 1),
    path_length_m=st.floats(0, 50),
    typical_path_m=st.none() | st.floats(0.1, 10),
)
# (field, how much to add): the quality never rises as these grow.
WORSE = [
    ("duration_s", st.floats(0, 600)),
    ("fumbles", st.integers(0, 10)),
    ("drops", st.integers(0, 10)),
    ("idle_fraction", st.floats(0, 1)),
    ("path_length_m", st.floats(0, 50)),
]


@given(factors)
def test_quality_stays_within_0_and_10(f: QualityFactors) -> None:
    assert 0.0 <= quality_from_factors(f) <= 10.0


@pytest.mark.parametrize(("name", "more"), WORSE, ids=[name for name, _ in WORSE])
@settings(max_examples=200)
@given(data=st.data(), f=factors)
def test_quality_never_rises_with_time_fumbles_drops_idle_or_path(
    name: str, more: st.SearchStrategy[float], data: st.DataObject, f: QualityFactors
) -> None:
    grown = getattr(f, name) + data.draw(more)
    if name == "idle_fraction":
        grown = min(grown, 1.0)
    worse = dataclasses.replace(f, **{name: grown})
    assert quality_from_factors(worse) <= quality_from_factors(f) + 1e-12


@given(factors, st.integers(0, 5))
def test_success_and_progress_never_lower_the_quality(f: QualityFactors, more: int) -> None:
    succeeded = dataclasses.replace(f, success=True)
    assert quality_from_factors(succeeded) >= quality_from_factors(f)
    progressed = dataclasses.replace(f, subtasks_done=f.subtasks_done + more)
    assert quality_from_factors(progressed) >= quality_from_factors(f)


def test_a_clean_fast_success_is_best_and_a_failure_earns_at_most_half() -> None:
    clean = QualityFactors(True, 3, 3, duration_s=8.0, nominal_s=8.0, typical_path_m=1.3)
    assert quality_from_factors(clean) == 10.0
    failed = dataclasses.replace(clean, success=False)
    assert quality_from_factors(failed) == 5.0
    assert quality_from_factors(dataclasses.replace(failed, subtasks_done=0)) == 0.0
    # One fumble costs a point; twice the nominal time 1.5 points.
    assert quality_from_factors(dataclasses.replace(clean, fumbles=1)) == pytest.approx(9.0)
    assert quality_from_factors(dataclasses.replace(clean, duration_s=16.0)) == pytest.approx(8.5)


def test_episode_quality_reads_the_registry_summary_and_tolerates_missing_fields() -> None:
    summary = {
        "success_detected": True,
        "subtasks_detected": [{"name": "grasp_object", "t_s": 2.0}],
        "idle_fraction": 0.5,
        "path_length_m": 2.6,
    }
    q = episode_quality(summary, 8.0, 8.0, True, subtask_count=3, typical_path_m=1.3)
    assert q == pytest.approx(10.0 * (1 - 0.15 - 0.15))
    assert episode_quality({}, 8.0, 8.0, True) == 10.0
    garbage = {"idle_fraction": "n/a", "path_length_m": None, "subtasks_detected": "?"}
    assert episode_quality(garbage, 8.0, 8.0, False, subtask_count=3) == 0.0


# --- moments -------------------------------------------------------------------------------


class Track:
    """A one-object episode at 50 Hz built segment by segment: the right jaw (arm 1) opens
    and closes, the object rests, rises with the jaw or falls."""

    def __init__(self) -> None:
        self.gripper: list[tuple[float, float]] = []
        self.z: list[float] = []

    def hold(self, seconds: float, jaw: float, z: float | None = None) -> Track:
        for _ in range(round(seconds * FPS)):
            self.gripper.append((1.0, jaw))
            self.z.append(self.z[-1] if z is None and self.z else z or TABLE_Z)
        return self

    def move(self, seconds: float, jaw: float, to_z: float) -> Track:
        start = self.z[-1] if self.z else TABLE_Z
        for z in np.linspace(start, to_z, round(seconds * FPS)):
            self.gripper.append((1.0, jaw))
            self.z.append(float(z))
        return self

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.z)
        t = np.arange(n) / FPS
        obj = np.zeros((n, 1, 3))
        obj[:, 0, 0], obj[:, 0, 2] = 0.5, self.z
        return t, np.asarray(self.gripper), obj


def test_a_close_that_moves_nothing_is_a_fumble_and_the_retry_is_no_clean_grasp() -> None:
    t, grip, obj = (
        Track()
        .hold(1.0, jaw=0.95)
        .hold(0.6, jaw=0.0)  # closed on nothing, above the object
        .hold(1.0, jaw=0.95)
        .hold(0.3, jaw=0.44)  # closed on the object
        .move(1.0, jaw=0.44, to_z=TABLE_Z + 0.2)  # lifted
        .hold(0.5, jaw=0.44)
        .arrays()
    )
    moments = track_moments(t, grip, obj)
    assert [(m.kind, m.arm) for m in moments] == [("fumble", 1), ("grasp", 1)]
    assert moments[0].t_s == pytest.approx(1.0)
    assert [m.kind for m in thumbs_moments(t, grip, obj)] == ["fumble"]


def test_a_first_try_grasp_is_clean_and_a_release_into_a_container_is_no_drop() -> None:
    t, grip, obj = (
        Track()
        .hold(0.5, jaw=0.95)
        .hold(0.3, jaw=0.44)
        .move(1.0, jaw=0.44, to_z=TABLE_Z + 0.2)
        .hold(0.2, jaw=0.95)  # released ...
        .move(0.1, jaw=0.95, to_z=TABLE_Z)  # ... and it falls into the tote
        .hold(1.0, jaw=0.95)
        .arrays()
    )
    moments = thumbs_moments(t, grip, obj)
    assert [(m.kind, m.up) for m in moments] == [("clean_grasp", True)]


def test_an_object_falling_from_a_closed_jaw_is_a_drop() -> None:
    t, grip, obj = (
        Track()
        .hold(0.5, jaw=0.95)
        .hold(0.3, jaw=0.44)
        .move(1.0, jaw=0.44, to_z=TABLE_Z + 0.2)
        .move(0.1, jaw=0.3, to_z=TABLE_Z)  # slips out while the jaw stays shut
        .hold(1.0, jaw=0.0)
        .arrays()
    )
    kinds = [(m.kind, m.up) for m in thumbs_moments(t, grip, obj)]
    assert kinds == [("clean_grasp", True), ("drop", False)]


def test_a_close_still_shut_at_the_end_that_moved_nothing_is_left_undecided() -> None:
    t, grip, obj = Track().hold(0.5, jaw=0.95).hold(0.5, jaw=0.0).arrays()
    assert track_moments(t, grip, obj) == []


def test_with_targets_only_objects_within_reach_of_that_arm_count() -> None:
    t, grip, obj = (
        Track()
        .hold(0.5, jaw=0.95)
        .hold(0.3, jaw=0.44)
        .move(1.0, jaw=0.44, to_z=TABLE_Z + 0.2)
        .hold(0.5, jaw=0.95)
        .arrays()
    )
    near = np.broadcast_to(obj[:1, :1, :], (t.size, 2, 3)).copy()
    far = near + np.array([0.0, 0.5, 0.0])
    assert [m.kind for m in track_moments(t, grip, obj, near)] == ["clean_grasp"]
    assert [m.kind for m in track_moments(t, grip, obj, far)] == ["fumble"]


def test_mismatched_tracks_are_refused_with_the_expected_shapes() -> None:
    with pytest.raises(ValueError, match=r"gripper \(T, 2\)"):
        track_moments(np.zeros(3), np.zeros((4, 2)), np.zeros((3, 1, 3)))


def test_subtask_quality_is_zero_when_not_done_and_charges_its_own_fumbles() -> None:
    detected = [{"name": "grasp_object", "t_s": 3.0}, {"name": "lift_object", "t_s": 4.0}]
    t, grip, obj = Track().hold(1.0, 0.95).hold(0.6, 0.0).hold(1.0, 0.95).arrays()
    moments = track_moments(t, grip, obj)
    grasp, lift, place = subtask_qualities(
        ["grasp_object", "lift_object", "place_in_tote"], detected, moments, nominal_s=12.0
    )
    assert place == 0.0
    assert lift == 10.0
    assert grasp < lift


def test_assess_episode_combines_summary_and_tracks() -> None:
    t, grip, obj = Track().hold(1.0, 0.95).hold(0.6, 0.0).hold(1.0, 0.95).arrays()
    summary = {"success_detected": True, "idle_fraction": 0.0, "path_length_m": 1.3}
    truth = assess_episode(
        summary,
        8.0,
        task="pick_place",
        subtasks=["grasp_object", "lift_object", "place_in_tote"],
        nominal_s=8.0,
        t_s=t,
        gripper=grip,
        object_pos=obj,
    )
    assert truth.quality == pytest.approx(9.0)  # one fumble
    assert [m.kind for m in truth.notable] == ["fumble"]
    # Without the simulator's verdict the outcome stands in for it.
    failed = assess_episode(
        {}, 8.0, task="pick_place", subtasks=[], nominal_s=8.0, t_s=t, gripper=grip,
        object_pos=obj, outcome="failure",
    )  # fmt: skip
    assert failed.quality == 0.0
