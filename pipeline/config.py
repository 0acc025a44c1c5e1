"""Compose the Hydra config in `conf/` and turn its sections into typed objects.

Entry points call `load_config(overrides)`; tests call the same function, so they compose the
real config. Errors in the overrides become one-line `ConfigError`s before any work starts.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline import choices
from pipeline.errors import ConfigError

PROJECT_ROOT = Path(__file__).resolve().parent.parent
CONF_DIR = PROJECT_ROOT / "conf"


def _check_group_choices(overrides: list[str]) -> None:
    """`scale=smoke` names a file of conf/scale/; anything else is a one-line error (Hydra
    itself raises a TypeError for `track=[1,2]`)."""
    for override in overrides:
        key, _, value = override.partition("=")
        group = CONF_DIR / key.lstrip("+~")
        if group.is_dir():
            options = sorted(p.stem for p in group.glob("*.yaml"))
            if value not in options:
                raise ConfigError(
                    f"bad config override {override!r}: {key} is a config group, one of "
                    f"{', '.join(options)} (conf/{key}/)"
                )


def _compose(overrides: list[str]) -> DictConfig:
    _check_group_choices(overrides)
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides)
        OmegaConf.resolve(cfg)
    except (HydraException, OmegaConfBaseException) as error:
        first = str(error).strip().splitlines()[0]
        hint = " (no such key)" if first.startswith("Could not override") else ""
        if first.startswith("Ambiguous value"):
            hint = " (a comma list is a sweep: python -m pipeline.sweep --param key=v1,v2)"
        raise ConfigError(f"bad config override: {first}{hint}; keys and defaults: conf/") from None
    return cfg


# Tables whose keys are the user's (PyFlyt gain overrides by loop and term; null = stock): the
# code that reads them checks them.
OPEN_SECTIONS = ("sim.controller",)


def _leaves(node, prefix: str = "") -> dict[str, object]:
    """Every value of a config by dotted key; lists are values, mappings are walked."""
    out: dict[str, object] = {}
    if OmegaConf.is_dict(node) and not any(prefix == f"{s}." for s in OPEN_SECTIONS):
        for key in node:
            out.update(_leaves(node[key], f"{prefix}{key}."))
    else:
        out[prefix[:-1]] = node
    return out


def _check_against_defaults(cfg: DictConfig, overrides: list[str]) -> None:
    """The composed defaults are the schema: every key stays, no key is added, no value
    becomes null unless its default is, and each value keeps its default's type (lists element
    by element; ints may stand for floats). One `ConfigError` naming the key otherwise."""
    groups = {p.name for p in CONF_DIR.iterdir() if p.is_dir()}
    choices = [o for o in overrides if o.split("=", 1)[0] in groups]
    if len(choices) == len(overrides):
        return  # only group choices: the defaults themselves
    base, found = _leaves(_compose(choices)), _leaves(cfg)
    for key in sorted(found.keys() - base.keys()):
        if any(b.startswith(key + ".") for b in base):
            raise ConfigError(f"{key} is a section of settings, not a value; see conf/")
        raise ConfigError(f"unknown config key {key}; keys and defaults: conf/")
    for key, old in base.items():
        if key not in found:
            raise ConfigError(f"config key {key} was removed; every key is required (conf/)")
        new = found[key]
        if old is None:
            if new is not None and not isinstance(new, str) and key not in OPEN_SECTIONS:
                raise ConfigError(
                    f"{key} takes a run id or path (a string) or null, got {new!r}; "
                    f"quote a value that looks like a number: {key}=\"'...'\""
                )
        elif new is None and key not in OPEN_SECTIONS:
            raise ConfigError(f"{key} must not be null; it takes {article(type_name(old))} (conf/)")
        elif new is not None and not _same_shape(old, new):
            shown = OmegaConf.to_container(new) if OmegaConf.is_list(new) else new
            raise ConfigError(
                f"{key} takes {article(describe_shape(old))}, got {shown!r} (see conf/)"
            )


def _same_shape(old, new) -> bool:
    """`new` has the type of `old`; lists element by element, against old's first element."""
    if OmegaConf.is_list(old) or OmegaConf.is_list(new):
        if not (OmegaConf.is_list(old) and OmegaConf.is_list(new)):
            return False
        return len(old) == 0 or all(_same_shape(old[0], item) for item in new)
    if OmegaConf.is_dict(old) or OmegaConf.is_dict(new):
        return OmegaConf.is_dict(old) and OmegaConf.is_dict(new)
    if old is None or new is None:
        return old is None and new is None
    if isinstance(old, bool) or isinstance(new, bool):
        return isinstance(old, bool) and isinstance(new, bool)
    if isinstance(old, float):
        return isinstance(new, (int, float))
    return isinstance(new, type(old))


def type_name(value) -> str:
    if OmegaConf.is_list(value):
        return "list"
    return type(value).__name__


def article(noun: str) -> str:
    return ("an " if noun[0] in "aeiou" else "a ") + noun


def describe_shape(value) -> str:
    """'float', 'list of float', 'list of list of float' ..."""
    if OmegaConf.is_list(value):
        return "list" + (f" of {describe_shape(value[0])}" if len(value) else "")
    return type_name(value)


# Settings with a fixed set of values (a list setting: each of its elements).
CHOICES: dict[str, type[choices.StrEnum]] = {
    "vae.decoder": choices.Decoder,
    "vae.gate_head": choices.GateHead,
    "vae.precision": choices.Precision,
    "policy.kinds": choices.PolicyKind,
    "policy.inputs": choices.PolicyInput,
    "policy.propagation": choices.Propagation,
    "policy.action": choices.Action,
    "uncertainty.propagations": choices.Propagation,
    "fly.pilot": choices.Pilot,
}
# [low, high] settings: low < high.
INTERVALS = ("collect.perception.distance", "collect.perception.height")


def _check_values(cfg: DictConfig) -> None:
    """Choices and intervals, one `ConfigError` naming the key and what it takes."""
    for key, choice in CHOICES.items():
        value = OmegaConf.select(cfg, key)
        chosen = list(value) if OmegaConf.is_list(value) else [value]
        accepted = choices.values(choice)
        if not chosen or any(item not in accepted for item in chosen):
            shown = OmegaConf.to_container(value) if OmegaConf.is_list(value) else value
            what = "a list of" if OmegaConf.is_list(value) else "one of"
            raise ConfigError(f"{key} takes {what} {', '.join(accepted)}; got {shown!r}")
        if len(set(chosen)) != len(chosen):
            raise ConfigError(f"{key} names a value twice: {OmegaConf.to_container(value)!r}")
    for key in INTERVALS:
        value = list(OmegaConf.select(cfg, key))
        if len(value) != 2 or not value[0] < value[1]:
            raise ConfigError(f"{key} is an interval [low, high] with low < high; got {value!r}")


def load_config(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    overrides = list(overrides)
    cfg = _compose(overrides)
    _check_against_defaults(cfg, overrides)
    _check_values(cfg)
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


def as_dict(cfg: DictConfig) -> dict[str, Any]:
    """Plain, picklable copy of the resolved config (for worker processes)."""
    return to_python(cfg)


def to_python(node: Any) -> Any:
    """A config section as plain dicts, lists and scalars: how code that indexes settings or
    hashes them reads the config (its schema was checked when it loaded). Scalars pass through."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
