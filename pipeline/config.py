"""Compose the Hydra config in `conf/` and turn its sections into typed objects.

Entry points call `load_config(overrides)`; tests call the same function, so they compose the
real config. Errors in the overrides become one-line `ConfigError`s before any work starts.
"""

from __future__ import annotations

import dataclasses
import enum
import typing
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline import schema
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
    schema.register()
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides)
        OmegaConf.resolve(cfg)
    except (HydraException, OmegaConfBaseException) as error:
        raise ConfigError(_one_line(error)) from None
    return cfg


def _one_line(error: BaseException) -> str:
    """Hydra's refusal (often an OmegaConf error wrapped in a composition error) as one line
    that names the key and says what it takes, from the schema."""
    cause = error
    while cause.__cause__ is not None and not getattr(cause, "full_key", None):
        cause = cause.__cause__
    key = getattr(cause, "full_key", None) or ""
    first = str(cause).strip().splitlines()[0]
    if isinstance(cause, OmegaConfBaseException) and key:
        key, _, index = key.partition("[")  # sim.command.low[0]: an element of a list
        wanted = expected(key)
        value = getattr(cause, "value", None)
        shown = f", got {_plain(value)!r}" if value is not None else ""
        if index:
            shown += f" at [{index}"
        if "not in struct" in first or "not found" in first.lower() or wanted is None:
            return _unknown(key)
        if "does not support deletion" in first or "Missing mandatory value" in first:
            return f"config key {key} cannot be removed; every key is required (conf/)"
        if "not Optional" in first:
            return f"{key} must not be null; it takes {wanted} (conf/)"
        return f"{key} takes {wanted}{shown} (see conf/)"
    first = str(error).strip().splitlines()[0]
    if first.startswith(("Could not override", "Could not append")) or "not in struct" in first:
        return _unknown(first.split("'")[1] if "'" in first else first)
    if first.startswith("Ambiguous value"):
        return (
            f"bad config override: {first} (a comma list is a sweep: "
            "python -m pipeline.sweep --param key=v1,v2)"
        )
    return f"bad config override: {first}; keys and defaults: conf/"


def _unknown(key: str) -> str:
    return f"unknown config key {key}; keys and defaults: conf/"


def _refuse_added_keys(node: DictConfig, hint: Any, prefix: str = "") -> None:
    """`+key=value` adds a key past the schema (Hydra opens the struct flag to add it)."""
    fields = typing.get_type_hints(hint)
    for key in map(str, node):
        name = f"{prefix}{key}"
        if key not in fields:
            raise ConfigError(_unknown(name))
        if dataclasses.is_dataclass(fields[key]) and OmegaConf.is_dict(node[key]):
            _refuse_added_keys(node[key], fields[key], f"{name}.")


def _plain(value: Any) -> Any:
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def expected(key: str) -> str | None:
    """What the schema says `key` takes ('an int', 'a list of float', 'one of mc, mean'), or
    None where the schema has no such key."""
    hint: Any = schema.Config
    for part in key.split("."):
        if not dataclasses.is_dataclass(hint):
            return "a value" if typing.get_origin(hint) is dict else None
        hints = typing.get_type_hints(hint)
        if part not in hints:
            return None
        hint = hints[part]
    return article(_describe(hint))


def _describe(hint: Any) -> str:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) is typing.Union:
        return _describe(args[0])
    if typing.get_origin(hint) is list:
        return f"list of {_describe(args[0])}"
    if typing.get_origin(hint) is dict:
        return "mapping"
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return f"one of {', '.join(m.value for m in hint)}"
    if dataclasses.is_dataclass(hint):
        return "section of settings"
    return getattr(hint, "__name__", str(hint))


def article(noun: str) -> str:
    if noun.startswith("one of"):
        return noun
    if noun.startswith("list of one of"):
        return "a list of " + noun.removeprefix("list of one of ")
    return ("an " if noun[0] in "aeiou" else "a ") + noun


def load_config(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """The composed config, after the schema's type checks (while Hydra composes) and its
    range and cross-field checks (each group's `__post_init__`)."""
    cfg = _compose(list(overrides))
    _refuse_added_keys(cfg, schema.Config)
    try:
        OmegaConf.to_object(cfg)
    except OmegaConfBaseException as error:
        raise ConfigError(_one_line(error)) from None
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


def as_dict(cfg: DictConfig) -> dict[str, Any]:
    """Plain, picklable copy of the resolved config (for worker processes)."""
    return to_python(cfg)


def to_python(node: Any) -> Any:
    """A config section as plain dicts, lists and scalars: how code that indexes settings or
    hashes them reads the config (its schema was checked when it loaded). Scalars pass through."""
    if not OmegaConf.is_config(node):
        return node
    return OmegaConf.to_container(node, resolve=True, enum_to_str=True)  # names are the values
