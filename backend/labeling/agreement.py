"""Quality-control statistics over labels: agreement with gold and between labelers, pace.

Pure functions over plain payload dicts (the shapes the API returns); no I/O. Payloads:
mcq ``{"answers": {key: bool}}``, quality ``{"quality": str}``, thumbs ``{"events": [{"t_s",
"up"}]}``, markers ``{"markers": [{"index", "t_s"}]}`` and comparison ``{"choice": winning
episode id or "tie"}`` (the winner named by episode, so (a, b) and (b, a) agree).

Agreement of one label with a reference (gold, or another labeler's label) is in [0, 1]:

- mcq: the share of questions both answered that got the same answer;
- quality, comparison: 1 when equal, else 0;
- thumbs: F1 of the events matched one to one with the same direction within
  ``THUMBS_TOLERANCE_S``; markers: F1 of the markers matched with the same subtask index
  within ``MARKER_TOLERANCE_S`` (two empty sets agree fully).
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Hashable, Iterable, Mapping, Sequence
from typing import Any, Literal

import krippendorff
import numpy as np

THUMBS_TOLERANCE_S = 1.0
MARKER_TOLERANCE_S = 0.5
# Thumbs events within the same bin of episode time are one reliability unit.
THUMBS_BIN_S = 1.0
# A pause between two submissions longer than this is a break, not time on a label.
IDLE_GAP_S = 600.0

Level = Literal["nominal", "interval"]
ALPHA_LEVELS: dict[str, Level] = {
    "mcq": "nominal",
    "quality": "nominal",
    "thumbs": "nominal",
    "comparison": "nominal",
    "markers": "interval",
}
Payload = Mapping[str, Any]
# (item, labeler id, payload): item is an episode id, or a pair key for comparisons.
Rated = tuple[str, int, Payload]


def _timed_f1(
    a: Sequence[tuple[float, Hashable]], b: Sequence[tuple[float, Hashable]], tol: float
) -> float:
    """F1 of two sets of (time [s], tag) matched one to one with equal tags within ``tol``."""
    if not a and not b:
        return 1.0
    unused = sorted(b, key=lambda e: e[0])
    matched = 0
    for t, tag in sorted(a, key=lambda e: e[0]):
        near = [(abs(t - u), i) for i, (u, utag) in enumerate(unused) if utag == tag]
        near = [(d, i) for d, i in near if d <= tol]
        if near:
            unused.pop(min(near)[1])
            matched += 1
    return 2 * matched / (len(a) + len(b))


def _events(payload: Payload) -> list[tuple[float, Hashable]]:
    return [(float(e["t_s"]), bool(e["up"])) for e in payload.get("events", [])]


def _markers(payload: Payload) -> list[tuple[float, Hashable]]:
    return [(float(m["t_s"]), int(m["index"])) for m in payload.get("markers", [])]


def item_agreement(kind: str, label: Payload, reference: Payload) -> float | None:
    """How far ``label`` agrees with ``reference`` (same kind, same item), in [0, 1].

    None when they share nothing to compare (mcq answers of rubrics with no common key).

    Raises:
        ValueError: an unknown kind.
    """
    if kind == "mcq":
        mine, theirs = label.get("answers", {}), reference.get("answers", {})
        common = mine.keys() & theirs.keys()
        if not common:
            return None
        return sum(1 for k in common if mine[k] == theirs[k]) / len(common)
    if kind == "quality":
        return float(label.get("quality") == reference.get("quality"))
    if kind == "comparison":
        return float(label.get("choice") == reference.get("choice"))
    if kind == "thumbs":
        return _timed_f1(_events(label), _events(reference), THUMBS_TOLERANCE_S)
    if kind == "markers":
        return _timed_f1(_markers(label), _markers(reference), MARKER_TOLERANCE_S)
    raise ValueError(f"unknown label kind {kind!r}; expected one of {sorted(ALPHA_LEVELS)}")


def mean_agreement(kind: str, pairs: Iterable[tuple[Payload, Payload]]) -> float | None:
    """Mean ``item_agreement`` over (label, reference) pairs; None when nothing compares."""
    scores = [s for a, b in pairs if (s := item_agreement(kind, a, b)) is not None]
    return sum(scores) / len(scores) if scores else None


def peer_agreements(kind: str, labels: Iterable[Rated]) -> dict[int, float]:
    """Per labeler, the mean agreement of their labels with every other labeler's label of
    the same item; labelers who share no item with anyone are left out."""
    by_item: dict[str, list[tuple[int, Payload]]] = {}
    for item, who, payload in labels:
        by_item.setdefault(item, []).append((who, payload))
    sums: dict[int, float] = {}
    counts: dict[int, int] = {}
    for rated in by_item.values():
        for who, mine in rated:
            for other, theirs in rated:
                if other == who:
                    continue
                score = item_agreement(kind, mine, theirs)
                if score is not None:
                    sums[who] = sums.get(who, 0.0) + score
                    counts[who] = counts.get(who, 0) + 1
    return {who: sums[who] / n for who, n in counts.items()}


def reliability_units(kind: str, labels: Iterable[Rated]) -> dict[Hashable, dict[int, Hashable]]:
    """The units Krippendorff's α is computed over: unit → {labeler id: value}.

    mcq: (episode, question key) → yes/no; quality: episode → good/medium/bad; comparison:
    pair → winning episode or tie; markers: (episode, subtask index) → t_s [s]; thumbs:
    (episode, bin of ``THUMBS_BIN_S``) where anyone placed an event → up, down, mixed or
    none, for every labeler who gave that episode thumbs.

    Raises:
        ValueError: an unknown kind.
    """
    units: dict[Hashable, dict[int, Hashable]] = {}
    rated = list(labels)
    if kind == "thumbs":
        return _thumbs_units(rated)
    for item, who, payload in rated:
        if kind == "mcq":
            for key, answer in payload.get("answers", {}).items():
                units.setdefault((item, key), {})[who] = bool(answer)
        elif kind == "quality":
            units.setdefault(item, {})[who] = str(payload.get("quality"))
        elif kind == "comparison":
            units.setdefault(item, {})[who] = str(payload.get("choice"))
        elif kind == "markers":
            for t_s, index in _markers(payload):
                units.setdefault((item, index), {})[who] = t_s
        else:
            raise ValueError(f"unknown label kind {kind!r}; expected one of {sorted(ALPHA_LEVELS)}")
    return units


def _thumbs_units(rated: list[Rated]) -> dict[Hashable, dict[int, Hashable]]:
    marks: dict[tuple[str, int], dict[int, set[bool]]] = {}
    raters: dict[str, set[int]] = {}
    for item, who, payload in rated:
        raters.setdefault(item, set()).add(who)
        for t_s, up in _events(payload):
            marks.setdefault((item, math.floor(t_s / THUMBS_BIN_S)), {}).setdefault(who, set()).add(
                bool(up)
            )
    units: dict[Hashable, dict[int, Hashable]] = {}
    for (item, bin_index), by_labeler in marks.items():
        units[(item, bin_index)] = {
            who: _thumb_value(by_labeler.get(who, set())) for who in raters[item]
        }
    return units


def _thumb_value(directions: set[bool]) -> str:
    if not directions:
        return "none"
    if len(directions) == 2:
        return "mixed"
    return "up" if True in directions else "down"


def alpha(
    units: Mapping[Hashable, Mapping[int, Hashable]], level: Level = "nominal"
) -> float | None:
    """Krippendorff's α over ``units`` (unit → {labeler: value}), from the ``krippendorff``
    package. None when it is undefined: no unit with two labelers, or a single value seen."""
    paired = [u for u in units.values() if len(u) >= 2]
    values = {v for u in paired for v in u.values()}
    if not paired or len(values) < 2:
        return None
    coders = sorted({who for u in paired for who in u})
    row = {who: i for i, who in enumerate(coders)}
    data = np.full((len(coders), len(paired)), np.nan)
    if level == "nominal":
        codes = {v: i for i, v in enumerate(sorted(values, key=repr))}
        for j, unit in enumerate(paired):
            for who, value in unit.items():
                data[row[who], j] = codes[value]
    else:
        for j, unit in enumerate(paired):
            for who, value in unit.items():
                data[row[who], j] = float(value)  # type: ignore[arg-type]
    return float(krippendorff.alpha(reliability_data=data, level_of_measurement=level))


def labels_per_hour(times_s: Sequence[float], idle_gap_s: float = IDLE_GAP_S) -> float | None:
    """Labels per hour of active time, from submission times in [s] (any epoch).

    Each gap between consecutive submissions is the time spent on the later label; gaps
    longer than ``idle_gap_s`` are breaks and count neither as time nor as labels. None
    with fewer than two submissions in one sitting.
    """
    ordered = sorted(times_s)
    gaps = [b - a for a, b in itertools.pairwise(ordered) if b - a <= idle_gap_s]
    active_s = sum(gaps)
    if not gaps or active_s <= 0:
        return None
    return len(gaps) * 3600.0 / active_s


def median_seconds(seconds_spent: Iterable[float | None]) -> float | None:
    """The median client-reported time per label in [s]; None when no label reported one."""
    reported = [s for s in seconds_spent if s is not None]
    return float(statistics.median(reported)) if reported else None
