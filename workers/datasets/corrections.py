"""Who drove each frame of an episode: the episode's mode and its intervention flags.

A ``teleop`` episode is a demonstration; a ``policy`` episode was driven by a policy alone;
a ``supervised`` one is a policy episode in which a supervisor took over for a while (the
frames between an intervention's ``start`` and ``end`` events, `EpisodeData.intervention`).
Datasets keep the flag per frame (``intervention``) and the mode per episode, so a trainer
can learn from the corrections and leave out what the policy did by itself (HG-DAgger).

Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

EPISODE_MODES = ("teleop", "policy", "supervised")


def episode_mode(recorded: str | None, registered: str | None, intervention: ArrayLike) -> str:
    """The mode of an episode: the registry's (``registered``), else the file's.

    A file's metadata is written when the episode starts, so it says ``policy`` for an
    episode a supervisor later took over; a policy episode with intervention frames is
    ``supervised``. An episode with no mode at all is a demonstration (``teleop``).
    """
    mode = registered or recorded or "teleop"
    if mode == "policy" and bool(np.any(intervention)):
        return "supervised"
    return mode


def intervention_segments(intervention: ArrayLike) -> int:
    """The number of runs of consecutive True values in the (N,) flags."""
    flags = np.asarray(intervention, dtype=bool).reshape(-1)
    if flags.size == 0:
        return 0
    return int(flags[0]) + int(np.count_nonzero(flags[1:] & ~flags[:-1]))
