"""The shard's rates and limits: how often each part of the tick runs, in [Hz] or [s]."""

from __future__ import annotations

MODEL_VERSION = "sonny-1"
# A 10 ms tick (one physics step): a command waits at most 10 ms for the tick that applies it.
DEFAULT_CONTROL_HZ = 100.0
# Rate of recorded frames, subtask detection and camera rendering [Hz], whatever the control rate.
RECORD_HZ = 50.0
# State rate of a robot nobody drives [Hz].
IDLE_STATE_HZ = 5.0
# Least state rate of a driven robot in [Hz]; ticks that apply a new command publish anyway.
STATE_MIN_HZ = 30.0
# Robots stepped between two publishes: smaller groups publish sooner, each costs one write.
STATE_GROUP = 20
# An idle robot nobody holds rests (its physics is not stepped, it holds exactly) once it has
# settled for REST_SETTLE_S of sim time after its reset, and then steps once every
# 1 / REST_STEP_HZ [s] so that what still moves settles further.
REST_SETTLE_S = 1.0
REST_STEP_HZ = 1.0
# Subtask detection covers a robot every this many frame ticks (10 Hz at RECORD_HZ).
PROGRESS_EVERY = 5
# Every stream is read at this rate [Hz], for hints lost (a Redis reconnect) or never sent.
CONTROL_SWEEP_HZ = 5.0
HEARTBEAT_PERIOD_S = 1.0
# Command sequence numbers the shard takes (the API bounds them lower, to 2^53).
MAX_SEQ = 2**63
# A policy robot whose runner sent nothing for this long holds where it is [s].
PILOT_SILENCE_S = 0.5
