"""Episode recording: one crash-safe MCAP file per episode, and recovery of partial files.

Public surface::

    EpisodeRecorder.open(...) -> EpisodeRecorder    # write_frame / write_command / ...
    EpisodeRecorder.finish(outcome) -> RecordedFile
    recover_partials(episodes_dir) -> list[RecoveredEpisode]

The channel layout is documented in ``sim_fleet.recording.channels``.
"""

from sim_fleet.recording.recorder import (
    EpisodeRecorder,
    RecordedFile,
    RecordingError,
)
from sim_fleet.recording.recovery import RecoveredEpisode, recover_partials
from sim_fleet.recording.storage import episode_relpath

__all__ = [
    "EpisodeRecorder",
    "RecordedFile",
    "RecordingError",
    "RecoveredEpisode",
    "episode_relpath",
    "recover_partials",
]
