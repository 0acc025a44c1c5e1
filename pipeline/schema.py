"""The config's schema: one dataclass per group of `conf/`, registered in Hydra's ConfigStore.

The values live in `conf/*.yaml` only (every field here is MISSING, so a key the YAML drops is an
error, not a silent default); this module says what each key takes. Hydra then refuses an
unknown key, a wrong type or an unknown choice while it composes, and `pipeline.config` turns
that refusal into one line. Range and cross-field checks of a group sit in its
`__post_init__`, run when the composed config is built into these dataclasses; checks that need
the simulator (tracks, gains) or files on disk stay with the code that owns them.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from pipeline.choices import (
    Action,
    BcLatent,
    Decoder,
    Executor,
    GateHead,
    LrSchedule,
    Pilot,
    PolicyInput,
    PolicyKind,
    Precision,
    Propagation,
    VarianceFit,
)
from pipeline.errors import ConfigError

# Optional[...] rather than `X | None`: OmegaConf reads the annotations and knows Optional.
# ruff: noqa: UP045


def at_least_one(group: object, prefix: str, *keys: str) -> None:
    for key in keys:
        value = getattr(group, key)
        if value < 1:
            raise ConfigError(f"{prefix}.{key} must be at least 1, got {value}")


def fraction(value: float, name: str) -> None:
    if not 0.0 < value < 1.0:
        raise ConfigError(f"{name} must be in (0, 1), got {value}")


def positive(value: float, name: str) -> None:
    if not value > 0:
        raise ConfigError(f"{name} must be positive, got {value}")


def distinct(values: list, name: str, what: str = "values") -> None:
    """A non-empty list without repeats."""
    if not values:
        raise ConfigError(f"{name} must name at least one of its {what}, got []")
    if len(set(values)) != len(values):
        shown = [getattr(v, "value", v) for v in values]  # enums as the strings users wrote
        raise ConfigError(f"{name} names a value twice: {shown!r}")


def increasing(values: list[float], name: str) -> None:
    """At least two edges, each above the last, the first non-negative."""
    steps = all(a < b for a, b in pairwise(values))
    if len(values) < 2 or values[0] < 0 or not steps:
        raise ConfigError(
            f"{name} takes two or more increasing non-negative edges, got {list(values)!r}"
        )


def interval(values: list[float], name: str) -> None:
    if len(values) != 2 or not values[0] < values[1]:
        raise ConfigError(f"{name} is an interval [low, high] with low < high; got {values!r}")


# [[radius_noise, height_noise], ...]. Typed list[list[Any]]: OmegaConf 2.3 does not convert the
# ints of a nested list override ([[1,2]]) to float, it refuses them; `noise_levels` checks.
NoiseLevels = list[list[Any]]


def noise_levels(levels: NoiseLevels, name: str) -> None:
    """Pairs of numbers; the simulator checks the values themselves (finite, non-negative)."""
    if not levels:
        raise ConfigError(f"{name} is empty; give [[radius_noise, height_noise], ...]")
    for level in levels:
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in level)
        if len(level) != 2 or not numbers:
            raise ConfigError(
                f"{name} takes [radius_noise, height_noise] pairs of numbers, got {list(level)!r}"
            )


# --- sim ----------------------------------------------------------------------------------


@dataclass
class Camera:
    width: int = MISSING
    height: int = MISSING
    fov_deg: float = MISSING
    near: float = MISSING
    far: float = MISSING
    forward_offset: float = MISSING


@dataclass
class Box:
    """Per-component [low] and [high] bounds (commands, label normalisation)."""

    low: list[float] = MISSING
    high: list[float] = MISSING


@dataclass
class Arena:
    half_width: float = MISSING
    max_height: float = MISSING


@dataclass
class Sim:
    physics_hz: int = MISSING
    control_hz: int = MISSING
    policy_hz: int = MISSING
    start_speed: float = MISSING
    camera: Camera = MISSING
    # PyFlyt gain overrides by loop and term ({lin_vel: {kp: [..]}}; null = stock): the user's
    # keys, checked by the simulator against the controller it builds.
    controller: Optional[dict[str, Any]] = MISSING
    command: Box = MISSING
    arena: Arena = MISSING
    time_limit_s: float = MISSING
    gate_timeout_s: float = MISSING
    miss_radius: float = MISSING


# --- track, expert ------------------------------------------------------------------------


@dataclass
class Gate:
    opening: float = MISSING
    bar: float = MISSING
    color: list[float] = MISSING


@dataclass
class Track:
    num_gates: int = MISSING
    radius: float = MISSING
    height: float = MISSING
    radius_noise: float = MISSING
    height_noise: float = MISSING
    laps: int = MISSING
    seed: int = MISSING
    gate: Gate = MISSING
    levels: NoiseLevels = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "track", "laps")
        noise_levels(self.levels, "track.levels")


@dataclass
class Expert:
    speed: float = MISSING
    lookahead_s: float = MISSING
    min_lookahead: float = MISSING
    tangent_scale: float = MISSING
    path_step: float = MISSING
    yaw_gain: float = MISSING
    height_gain: float = MISSING
    cross_track_gain: float = MISSING
    response_lag_s: float = MISSING
    lateral_accel: float = MISSING
    brake_accel: float = MISSING
    myopic: bool = MISSING


# --- collect ------------------------------------------------------------------------------


@dataclass
class Perception:
    images: int = MISSING
    shard_size: int = MISSING
    distance: list[float] = MISSING
    bearing_deg: float = MISSING
    height: list[float] = MISSING
    roll_pitch_deg: float = MISSING
    in_view: float = MISSING
    radius_noise: float = MISSING
    height_noise: float = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "collect.perception", "images", "shard_size")
        interval(self.distance, "collect.perception.distance")
        interval(self.height, "collect.perception.height")


@dataclass
class Perturbation:
    sigma: list[float] = MISSING
    tau_s: float = MISSING
    on_fraction: float = MISSING
    burst_s: float = MISSING


@dataclass
class PolicyFlights:
    images: int = MISSING
    laps: int = MISSING
    radius_noise: float = MISSING
    height_noise: float = MISSING
    perturbation: Perturbation = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "collect.policy", "images", "laps")


@dataclass
class Heldout:
    images: int = MISSING
    levels: NoiseLevels = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "collect.heldout", "images")
        noise_levels(self.levels, "collect.heldout.levels")


@dataclass
class Collect:
    seed: int = MISSING
    workers: int = MISSING
    perception: Perception = MISSING
    policy: PolicyFlights = MISSING
    heldout: Heldout = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "collect", "workers")


# --- models -------------------------------------------------------------------------------


@dataclass
class Fly:
    pilot: Pilot = MISSING
    tracks: int = MISSING
    seed: int = MISSING
    plot: Optional[str] = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "fly", "tracks")


@dataclass
class GateTracking:
    take_over_m: float = MISSING
    association_m: float = MISSING
    release_m: float = MISSING

    def __post_init__(self) -> None:
        for key in ("take_over_m", "association_m"):
            positive(getattr(self, key), f"vae.tracker.{key}")
        if self.release_m < 0:
            raise ConfigError(f"vae.tracker.release_m must be at least 0, got {self.release_m}")


@dataclass
class Vae:
    latent_dim: int = MISSING
    decoder: Decoder = MISSING
    gate_head: GateHead = MISSING
    beta: float = MISSING
    gate_weight: float = MISSING
    decode_attitude: bool = MISSING
    lr: float = MISSING
    lr_schedule: LrSchedule = MISSING
    batch_size: int = MISSING
    epochs: int = MISSING
    flight_frames: bool = MISSING
    val_fraction: float = MISSING
    seed: int = MISSING
    precision: Precision = MISSING
    channels_last: bool = MISSING
    num_workers: int = MISSING
    distance_bands_m: list[float] = MISSING
    tracker: GateTracking = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "vae", "epochs", "batch_size")
        fraction(self.val_fraction, "vae.val_fraction")
        increasing(self.distance_bands_m, "vae.distance_bands_m")
        # latent_dim against gate_head: the CM-VAE's constructor (train-vae calls it first).


@dataclass
class Unscented:
    alpha: float = MISSING
    beta: float = MISSING
    kappa: float = MISSING


@dataclass
class Caution:
    quantile: float = MISSING
    floor: float = MISSING
    matched_speed: float = MISSING

    def __post_init__(self) -> None:
        fraction(self.quantile, "policy.caution.quantile")
        for key in ("floor", "matched_speed"):
            value = getattr(self, key)
            if not 0.0 < value <= 1.0:
                raise ConfigError(f"policy.caution.{key} must be in (0, 1], got {value}")


@dataclass
class Policy:
    inputs: list[PolicyInput] = MISSING
    kinds: list[PolicyKind] = MISSING
    datasets: list[str] = MISSING
    members: int = MISSING
    hidden: list[int] = MISSING
    var_floor: float = MISSING
    bootstrap: bool = MISSING
    nll_beta: float = MISSING
    variance_fit: VarianceFit = MISSING
    lr: float = MISSING
    batch_size: int = MISSING
    epochs: int = MISSING
    bc_epochs: int = MISSING
    val_fraction: float = MISSING
    seed: int = MISSING
    encode_batch: int = MISSING
    bc_latent: BcLatent = MISSING
    propagation: Propagation = MISSING
    action: Action = MISSING
    unscented: Unscented = MISSING
    caution: Caution = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "policy", "members", "epochs", "bc_epochs", "batch_size")
        at_least_one(self, "policy", "encode_batch")
        fraction(self.val_fraction, "policy.val_fraction")
        if not 0.0 <= self.nll_beta <= 1.0:
            raise ConfigError(
                f"policy.nll_beta must be in [0, 1] (0: the paper's NLL), got {self.nll_beta}"
            )
        distinct(self.inputs, "policy.inputs", "inputs")
        distinct(self.kinds, "policy.kinds", "kinds")
        distinct(self.datasets, "policy.datasets", "dataset files")


# --- evaluation ---------------------------------------------------------------------------


@dataclass
class Eval:
    models: list[str] = MISSING
    levels: NoiseLevels = MISSING
    tracks: int = MISSING
    trials: int = MISSING
    seed: int = MISSING
    workers: int = MISSING
    fleet: int = MISSING
    samples: int = MISSING
    members: int = MISSING
    bc_run_id: Optional[str] = MISSING
    ensemble_run_id: Optional[str] = MISSING
    failure_window_s: float = MISSING
    comparisons: list[list[str]] = MISSING
    paper_table: dict[str, list[int]] = MISSING
    paper_levels: NoiseLevels = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "eval", "tracks", "trials", "workers", "fleet", "samples", "members")
        positive(self.failure_window_s, "eval.failure_window_s")
        noise_levels(self.levels, "eval.levels")
        noise_levels(self.paper_levels, "eval.paper_levels")
        for model, values in self.paper_table.items():
            if len(values) != len(self.paper_levels):
                raise ConfigError(
                    f"eval.paper_table.{model} has {len(values)} values for "
                    f"{len(self.paper_levels)} eval.paper_levels"
                )
        distinct(self.models, "eval.models", "models")
        for pair in self.comparisons:
            if len(pair) != 2:
                raise ConfigError(f"eval.comparisons holds [model, model] pairs, got {pair!r}")


@dataclass
class Study:
    datasets: list[str] = MISSING
    seeds: list[int] = MISSING
    tracks: int = MISSING
    trials: int = MISSING
    seed: int = MISSING

    def __post_init__(self) -> None:
        distinct(self.datasets, "study.datasets", "dataset files")
        distinct(self.seeds, "study.seeds", "policy seeds")
        at_least_one(self, "study", "trials")
        if self.tracks < 2:
            raise ConfigError(
                f"study.tracks must be at least 2 (intervals resample tracks), got {self.tracks}"
            )


@dataclass
class Dagger:
    rounds: int = MISSING
    pilots: list[str] = MISSING
    episodes: int = MISSING
    laps: int = MISSING
    radius_noise: float = MISSING
    height_noise: float = MISSING
    seed: int = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "dagger", "rounds", "episodes", "laps")
        distinct(self.pilots, "dagger.pilots", "pilots")


@dataclass
class Uncertainty:
    propagations: list[Propagation] = MISSING
    samples: int = MISSING
    members: int = MISSING
    batch: int = MISSING
    seed: int = MISSING

    def __post_init__(self) -> None:
        at_least_one(self, "uncertainty", "samples", "members", "batch")
        distinct(self.propagations, "uncertainty.propagations", "propagations")


# --- outputs ------------------------------------------------------------------------------


@dataclass
class GatePoseGoal:
    r: float = MISSING
    theta: float = MISSING
    psi: float = MISSING
    phi: float = MISSING


@dataclass
class Report:
    path: str = MISSING
    figures: str = MISSING
    account: str = MISSING
    perception_goal: GatePoseGoal = MISSING


@dataclass
class Tracking:
    uri: str = MISSING
    experiment: str = MISSING


@dataclass
class Scale:
    name: str = MISSING


@dataclass
class Ray:
    address: str = MISSING  # "" = start a local instance; "auto" or "ray://host:port" = join


@dataclass
class Trainer:
    """Lightning's device settings for train-vae and train-ensemble (dagger, study)."""

    devices: int = MISSING
    strategy: str = MISSING  # a Lightning strategy name: auto, ddp, ...

    def __post_init__(self) -> None:
        at_least_one(self, "trainer", "devices")


@dataclass
class Paths:
    datasets: str = MISSING


@dataclass
class Normalisation:
    gate_pose: Box = MISSING
    commands: Box = MISSING


@dataclass
class Config:
    sim: Sim = MISSING
    track: Track = MISSING
    expert: Expert = MISSING
    collect: Collect = MISSING
    fly: Fly = MISSING
    vae: Vae = MISSING
    policy: Policy = MISSING
    eval: Eval = MISSING
    study: Study = MISSING
    dagger: Dagger = MISSING
    uncertainty: Uncertainty = MISSING
    report: Report = MISSING
    tracking: Tracking = MISSING
    scale: Scale = MISSING
    seed: int = MISSING
    force: bool = MISSING
    vae_run_id: Optional[str] = MISSING  # a train-vae run id or a path; null = the latest
    executor: Executor = MISSING
    ray: Ray = MISSING
    trainer: Trainer = MISSING
    paths: Paths = MISSING
    normalisation: Normalisation = MISSING

    def __post_init__(self) -> None:
        for section in ("eval", "uncertainty"):
            members = getattr(self, section).members
            if members > self.policy.members:
                raise ConfigError(
                    f"{section}.members must be in 1..{self.policy.members} (trained members), "
                    f"got {members}"
                )


def register() -> None:
    """The schema as `base_config`, the first entry of conf/config.yaml's defaults."""
    ConfigStore.instance().store(name="base_config", node=Config)
