"""Compose the Hydra config in `conf/` and turn its sections into typed objects.

Entry points call `load_config(overrides)`; tests call the same function, so they compose the
real config. Errors in the overrides become one-line `ConfigError`s before any work starts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline.sim.expert import ExpertConfig
from pipeline.sim.world import GateStyle, SimConfig

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


class ConfigError(ValueError):
    """A bad override or value: the message says which and what is accepted."""


def load_config(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose(config_name="config", overrides=list(overrides))
        OmegaConf.resolve(cfg)
    except (HydraException, OmegaConfBaseException) as error:
        first_line = str(error).strip().splitlines()[0]
        raise ConfigError(f"bad config override: {first_line}") from None
    OmegaConf.set_struct(cfg, True)
    return cfg


def sim_config(cfg: DictConfig) -> SimConfig:
    return SimConfig.from_cfg(OmegaConf.to_container(cfg.sim))


def gate_style(cfg: DictConfig) -> GateStyle:
    gate = cfg.track.gate
    if gate.opening <= 0 or gate.bar <= 0:
        raise ConfigError(f"track.gate.opening and .bar must be positive, got {dict(gate)}")
    return GateStyle(opening=float(gate.opening), bar=float(gate.bar), color=tuple(gate.color))


def expert_config(cfg: DictConfig) -> ExpertConfig:
    return ExpertConfig(**OmegaConf.to_container(cfg.expert))


def command_limits(cfg: DictConfig) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(cfg.sim.command.low), np.asarray(cfg.sim.command.high)
