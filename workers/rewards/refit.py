"""The batch Bradley–Terry re-fit of one task's ratings over all its current comparisons,
shared by the ``rating_refit`` job and the ``rewards`` job (which re-fits before fusing).

Warm-started from the stored strengths and anchored to them (``ratings.refit_bradley_terry``
``initial=`` and ``anchor=``), so the scale's zero point, and with it the rescaled scores,
does not jump between re-fits. Every episode of the task that has a rating or a comparison
is re-fitted; one whose comparisons were all superseded goes back to the prior.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from backend.rewards.ratings import Comparison, Rating, as_winner, refit_bradley_terry
from backend.rewards.repository import RefitRow


@dataclass(frozen=True)
class Refit:
    """The re-fitted ratings, the rows to store and the comparisons counted per episode."""

    ratings: dict[str, Rating]
    rows: list[RefitRow]
    counts: Counter[str]


def refit_task(
    comparisons: Sequence[tuple[int, str, str, str]],
    stored: Mapping[str, tuple[Rating, int, int]],
) -> Refit:
    """Re-fit from ``comparisons`` ((label id, left, right, winner), current ones) and the
    ``stored`` ratings ({episode: (rating, comparisons, revision)}).

    Raises:
        RatingError: a comparison the rating model refuses (an episode against itself).
    """
    judged = [Comparison(left, right, as_winner(winner)) for _, left, right, winner in comparisons]
    counts: Counter[str] = Counter(e for c in judged for e in (c.left, c.right))
    episodes = set(counts) | set(stored)
    previous = {e: r.mu for e, (r, _, _) in stored.items()}
    ratings = refit_bradley_terry(
        judged, episodes=sorted(episodes), initial=previous, anchor=previous
    )
    rows = [
        RefitRow(e, rating, counts.get(e, 0), stored[e][2] if e in stored else None)
        for e, rating in sorted(ratings.items())
    ]
    return Refit(ratings, rows, counts)
