"""Configuration of a policy and of its training run: plain dataclasses, no torch.

`PolicyConfig` says what the network is (head, horizon, sizes); `TrainConfig` how it is
trained (steps, optimizer, schedule, objective, device). Both validate in `__post_init__`
and raise `ConfigError` naming the field and quoting the bad value, so the API can answer
422 with the field without importing torch. Both round-trip through JSON (`to_dict`,
`from_dict`) and are saved in every checkpoint's ``config.json``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, Self, get_args

Head = Literal["chunk", "flow"]
Objective = Literal["bc", "awbc", "filter"]
Device = Literal["auto", "cpu", "cuda"]
Schedule = Literal["cosine", "constant"]

HEADS: tuple[str, ...] = get_args(Head)
OBJECTIVES: tuple[str, ...] = get_args(Objective)
DEVICES: tuple[str, ...] = get_args(Device)
SCHEDULES: tuple[str, ...] = get_args(Schedule)


class ConfigError(ValueError):
    """A configuration value is invalid; `field` names it (for a 422 answer)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def _require(ok: bool, field: str, message: str) -> None:
    if not ok:
        raise ConfigError(field, message)


def _positive_int(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        _require(
            isinstance(value, int) and not isinstance(value, bool) and value >= 1,
            name,
            f"must be an integer >= 1, got {value!r}",
        )


def _number(obj: object, name: str, low: float, high: float, *, open_low: bool = False) -> None:
    value = getattr(obj, name)
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if open_low else value >= low) and value <= high
    bracket = "(" if open_low else "["
    _require(ok, name, f"must be a number in {bracket}{low}, {high}], got {value!r}")


def _choice(obj: object, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    _require(value in choices, name, f"must be one of {list(choices)}, got {value!r}")


class _JsonConfig:
    """`to_dict` / `from_dict` for the dataclasses below."""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values of every field."""
        return asdict(self)  # type: ignore[call-overload, no-any-return]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Self:
        """The config with the given fields (missing ones default).

        Raises:
            ConfigError: for an unknown key (listing the valid ones) or an invalid value.
        """
        if not isinstance(data, dict):
            raise ConfigError(cls.__name__, f"expected a JSON object, got {type(data).__name__}")
        known = [f.name for f in fields(cls)]  # type: ignore[arg-type]
        for key in data:
            if key not in known:
                raise ConfigError(str(key), f"unknown {cls.__name__} field; valid: {known}")
        return cls(**data)


@dataclass(frozen=True)
class PolicyConfig(_JsonConfig):
    """The policy network.

    head: "chunk" (L1 regression of the chunk, ACT-like) or "flow" (flow matching, Ti0-like).
    horizon: H, future dataset frames predicted per chunk (>= 1).
    n_action_steps: frames of a chunk executed before re-planning, 1 <= n <= H.
    hidden_dim, n_layers: width and depth of the MLP trunk.
    dropout: dropout probability in [0, 1).
    use_subtask: add the one-hot subtask index to the observation.
    relative: observe each object's position from each hand and predict chunk positions
        from the hands (`features.action_anchor`) instead of in the world frame.
    observe_joints: put the joint positions (qpos) in the observation.
    observe_object_pos: put the objects' world positions in the observation (always on
        when `relative` is off: the policy would not see the objects otherwise).
    flow_steps: Euler steps when sampling the flow head.
    flow_samples: chunks sampled per observation; their mean is executed and their spread
        is the uncertainty (1 gives an uncertainty of 0).
    time_embed_dim: width of the flow time embedding (even).
    temporal_ensemble_coeff: ACT's exponential weight k in w_i = exp(-k i) over overlapping
        chunks (i = 0 the oldest) for the chunk head at execution; None executes chunks
        as they come.
    gripper_threshold: at execution the gripper command is binary, open (1) at or above
        this blended value and closed (0) below (`runtime.ChunkExecutor`); None sends the
        predicted value as it is.
    gripper_hysteresis: half-width of the band around gripper_threshold inside which the
        previous open/closed state is kept.
    """

    head: Head = "chunk"
    horizon: int = 16
    n_action_steps: int = 8
    hidden_dim: int = 512
    n_layers: int = 3
    dropout: float = 0.1
    use_subtask: bool = False
    # On by default: with absolute targets and world-frame objects a chunk regressor learns
    # the average path of the demonstrations and misses the object by centimetres in closed
    # loop (0 % on pick_place from 100 demonstrations); relative to the hands it generalizes.
    relative: bool = True
    # Off by default: with the joints and the objects' world positions a chunk regressor
    # recognizes the demonstration it is in from the arm's exact pose and replays it
    # instead of reading where the object is (copycat): 5 % on pick_place from 100
    # demonstrations; without them (hands' pose + objects from the hands) 50 % and more.
    observe_joints: bool = False
    observe_object_pos: bool = False
    flow_steps: int = 10
    flow_samples: int = 8
    time_embed_dim: int = 64
    temporal_ensemble_coeff: float | None = 0.01
    # Off by default: measured on pick_place (100 demonstrations, 30 held-out seeds) a
    # threshold at 0.5 took a policy from 100 % to 53 %: it opens the hand wider (1) than the
    # demonstrations did (0.76-0.96), an opening the policy observes and never saw.
    gripper_threshold: float | None = None
    gripper_hysteresis: float = 0.0

    def __post_init__(self) -> None:
        _choice(self, "head", HEADS)
        _positive_int(self, "horizon", "n_action_steps", "hidden_dim", "n_layers")
        _positive_int(self, "flow_steps", "flow_samples", "time_embed_dim")
        _require(
            self.n_action_steps <= self.horizon,
            "n_action_steps",
            f"must be <= horizon ({self.horizon}), got {self.n_action_steps!r}",
        )
        _require(
            self.time_embed_dim % 2 == 0,
            "time_embed_dim",
            f"must be even, got {self.time_embed_dim!r}",
        )
        _number(self, "dropout", 0.0, 0.95)
        _require(
            isinstance(self.relative, bool),
            "relative",
            f"must be true or false, got {self.relative!r}",
        )
        for name in ("observe_joints", "observe_object_pos"):
            _require(
                isinstance(getattr(self, name), bool),
                name,
                f"must be true or false, got {getattr(self, name)!r}",
            )
        _require(
            isinstance(self.use_subtask, bool),
            "use_subtask",
            f"must be true or false, got {self.use_subtask!r}",
        )
        if self.temporal_ensemble_coeff is not None:
            _number(self, "temporal_ensemble_coeff", 0.0, 10.0)
        if self.gripper_threshold is not None:
            _number(self, "gripper_threshold", 0.0, 1.0, open_low=True)
            _require(
                self.gripper_threshold < 1.0,
                "gripper_threshold",
                f"must be below 1, got {self.gripper_threshold!r}",
            )
        _number(self, "gripper_hysteresis", 0.0, 0.5)


@dataclass(frozen=True)
class TrainConfig(_JsonConfig):
    """One training run.

    steps: optimizer steps in total; batch_size: frames per step.
    lr, weight_decay: AdamW's; warmup_steps: linear warm-up from 0; schedule: "cosine"
        decays to min_lr_ratio * lr at the last step, "constant" stays at lr.
    grad_clip: max gradient norm (0 disables clipping).
    val_fraction: share of the episodes held out for validation, split by episode.
    seed: seeds the split, the batches, the initialization and the noise.
    device: "auto" (CUDA when available), "cpu" or "cuda".
    checkpoint_every: steps between resumable checkpoints.
    val_max_frames: validation frames evaluated per epoch (a fixed subset when larger).
    objective: "bc" (every frame weighs 1), "awbc" (advantage-weighted, see `objectives`)
        or "filter" (only episodes with R >= a threshold).
    awbc_beta: β of w = exp(β·A); awbc_max_weight: w is clipped to [0, this].
    filter_min_return: keep episodes with R >= this; filter_quantile: or with R at or above
        this quantile of the dataset's R (exactly one of the two for "filter").
    intervention_weight: multiplies the weight of the frames a supervisor drove (the
        corrections of supervised episodes), in [0, 100]; e.g. 3 amplifies them.
    autonomous_weight: the weight multiplier of the frames a policy drove by itself (in
        policy and supervised episodes), in [0, 100]; 0 (HG-DAgger) learns only from the
        human-driven frames. Demonstrations (teleop episodes) keep weight 1.
    num_threads: torch CPU threads (None: half the cores, 1 to 4).
    """

    steps: int = 2000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    schedule: Schedule = "cosine"
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    val_fraction: float = 0.1
    seed: int = 0
    device: Device = "auto"
    checkpoint_every: int = 500
    val_max_frames: int = 4096
    objective: Objective = "bc"
    awbc_beta: float = 1.0
    awbc_max_weight: float = 20.0
    filter_min_return: float | None = None
    filter_quantile: float | None = None
    intervention_weight: float = 1.0
    autonomous_weight: float = 0.0
    num_threads: int | None = None

    def __post_init__(self) -> None:
        _positive_int(self, "steps", "batch_size", "checkpoint_every", "val_max_frames")
        _number(self, "lr", 0.0, 1.0, open_low=True)
        _number(self, "weight_decay", 0.0, 10.0)
        _require(
            isinstance(self.warmup_steps, int)
            and not isinstance(self.warmup_steps, bool)
            and 0 <= self.warmup_steps,
            "warmup_steps",
            f"must be an integer >= 0, got {self.warmup_steps!r}",
        )
        _choice(self, "schedule", SCHEDULES)
        _number(self, "min_lr_ratio", 0.0, 1.0)
        _number(self, "grad_clip", 0.0, 1e6)
        _number(self, "val_fraction", 0.0, 0.9)
        _require(
            isinstance(self.seed, int) and not isinstance(self.seed, bool) and self.seed >= 0,
            "seed",
            f"must be an integer >= 0, got {self.seed!r}",
        )
        _choice(self, "device", DEVICES)
        _choice(self, "objective", OBJECTIVES)
        _number(self, "awbc_beta", 0.0, 100.0)
        _number(self, "awbc_max_weight", 0.0, 1e6, open_low=True)
        if self.filter_min_return is not None:
            _number(self, "filter_min_return", -1e9, 1e9)
        if self.filter_quantile is not None:
            _number(self, "filter_quantile", 0.0, 1.0)
        if self.objective == "filter":
            _require(
                (self.filter_min_return is None) != (self.filter_quantile is None),
                "filter_min_return",
                "objective 'filter' needs exactly one of filter_min_return and "
                f"filter_quantile, got {self.filter_min_return!r} and {self.filter_quantile!r}",
            )
        _number(self, "intervention_weight", 0.0, 100.0)
        _number(self, "autonomous_weight", 0.0, 100.0)
        if self.num_threads is not None:
            _positive_int(self, "num_threads")
