"""Compose the Hydra config in `conf/` and turn its sections into typed objects.

Entry points call `load_config(overrides)`; tests call the same function, so they compose the
real config. Errors in the overrides become one-line `ConfigError`s before any work starts.
"""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline.errors import ConfigError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONF_DIR = PROJECT_ROOT / "conf"


def _compose(overrides: list[str]) -> DictConfig:
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides)
        OmegaConf.resolve(cfg)
    except (HydraException, OmegaConfBaseException) as error:
        first = str(error).strip().splitlines()[0]
        hint = " (no such key)" if first.startswith("Could not override") else ""
        raise ConfigError(f"bad config override: {first}{hint}; keys and defaults: conf/") from None
    return cfg


def _check_types(cfg: DictConfig, overrides: list[str]) -> None:
    """An override must keep the type of the value it replaces (ints may stand for floats)."""
    groups = {p.name for p in CONF_DIR.iterdir() if p.is_dir()}
    base = None
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        if key in groups or "=" not in override:
            continue
        if base is None:
            group_choices = [o for o in overrides if o.split("=", 1)[0] in groups]
            base = _compose(group_choices)
        old, new = OmegaConf.select(base, key), OmegaConf.select(cfg, key)
        if old is not None and new is not None and not _same_kind(old, new):
            raise ConfigError(
                f"bad config override {override!r}: {key} takes a {type_name(old)}, "
                f"got {new!r}; keys and defaults: conf/"
            )


def _same_kind(old, new) -> bool:
    if OmegaConf.is_list(old) or OmegaConf.is_list(new):
        return OmegaConf.is_list(old) and OmegaConf.is_list(new)
    if isinstance(old, bool) or isinstance(new, bool):
        return isinstance(old, bool) and isinstance(new, bool)
    if isinstance(old, float):
        return isinstance(new, (int, float))
    return isinstance(new, type(old))


def type_name(value) -> str:
    if OmegaConf.is_list(value):
        return "list"
    return type(value).__name__


def load_config(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    overrides = list(overrides)
    cfg = _compose(overrides)
    _check_types(cfg, overrides)
    OmegaConf.set_struct(cfg, True)
    return cfg


def project_path(path: str | Path) -> Path:
    """Relative paths in the config are taken from the project root, not the working directory."""
    path = Path(path)
    return path if path.is_absolute() else PROJECT_ROOT / path


def ensure_writable_dir(path: Path) -> Path:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write-probe"
        probe.touch()
        probe.unlink()
    except OSError as error:
        raise ConfigError(f"output directory {path} is not writable ({error.strerror})") from None
    return path


def require_positive(section: DictConfig, prefix: str, keys: tuple[str, ...]) -> None:
    for key in keys:
        if section[key] < 1:
            raise ConfigError(f"{prefix}.{key} must be at least 1, got {section[key]}")


def require_fraction(value: float, name: str) -> None:
    if not 0.0 < value < 1.0:
        raise ConfigError(f"{name} must be in (0, 1), got {value}")


def as_dict(cfg: DictConfig) -> dict:
    """Plain, picklable copy of the resolved config (for worker processes)."""
    return OmegaConf.to_container(cfg, resolve=True)
