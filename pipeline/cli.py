"""Thin command-line wrapper: Hydra-style overrides in, one-line errors out."""

from __future__ import annotations

import sys
from collections.abc import Callable

from omegaconf import OmegaConf

from pipeline import interrupts
from pipeline.config import CONF_DIR, load_config
from pipeline.data.schema import DatasetError
from pipeline.errors import BusyError, ConfigError, StageInputError, WorkerLostError

EXPECTED_ERRORS = (BusyError, ConfigError, DatasetError, StageInputError, WorkerLostError)


def run(main: Callable[[list[str]], object], argv: list[str] | None = None) -> None:
    overrides = sys.argv[1:] if argv is None else argv
    interrupts.install()
    try:
        if any(arg in ("-h", "--help") for arg in overrides):
            print(usage(main))
            return
        if "--cfg" in overrides:
            print(OmegaConf.to_yaml(load_config(without_cfg_flag(overrides))), end="")
            return
        if any(arg in ("-m", "--multirun") for arg in overrides):
            raise ConfigError(
                "-m/--multirun is not how this pipeline sweeps: "
                "python -m pipeline.sweep --param key=v1,v2 [overrides]"
            )
        main(overrides)
    except EXPECTED_ERRORS as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    except (KeyboardInterrupt, SystemExit):
        signum = interrupts.received()
        if signum is None:  # an ordinary sys.exit, not a stop request
            raise
        print(
            f"error: stopped by {signum.name}; its MLflow run is marked KILLED and nothing "
            "half-written was kept: run the same command again to resume or redo it",
            file=sys.stderr,
        )
        sys.exit(128 + int(signum))


def usage(main: Callable) -> str:
    """The stage's own usage (its module docstring), the config groups and the common flags."""
    module = sys.modules.get(main.__module__)
    doc = ((module.__doc__ if module else None) or main.__doc__ or "").strip()
    groups = "\n".join(
        f"  {group.name:<12} {', '.join(sorted(p.stem for p in group.glob('*.yaml')))}"
        for group in sorted(CONF_DIR.iterdir())
        if group.is_dir()
    )
    return (
        f"{doc}\n\n"
        "Overrides use Hydra's grammar: key=value, e.g. scale=smoke 'eval.models=[BC]';\n"
        "sweep a key with: python -m pipeline.sweep --param key=v1,v2 [overrides]\n"
        "--cfg job prints the composed config and exits.\n\n"
        f"Config groups (group=option, files in conf/<group>/):\n{groups}"
    )


def without_cfg_flag(overrides: list[str]) -> list[str]:
    """The overrides without Hydra's `--cfg job` (or `--cfg=job`): the config is composed the
    same way whichever part Hydra would print."""
    out, skip = [], False
    for arg in overrides:
        if skip:
            skip = False
        elif arg == "--cfg":
            skip = True
        elif not arg.startswith("--cfg="):
            out.append(arg)
    return out
