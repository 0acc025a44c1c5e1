"""Thin command-line wrapper: Hydra-style overrides in, one-line errors out."""

from __future__ import annotations

import sys
from collections.abc import Callable

from pipeline import interrupts
from pipeline.data.schema import DatasetError
from pipeline.errors import BusyError, ConfigError, StageInputError

EXPECTED_ERRORS = (BusyError, ConfigError, DatasetError, StageInputError)


def run(main: Callable[[list[str]], object], argv: list[str] | None = None) -> None:
    overrides = sys.argv[1:] if argv is None else argv
    if any(arg in ("-h", "--help") for arg in overrides):
        print((main.__doc__ or "").strip())
        print("\nOverrides use Hydra syntax: key=value, e.g. scale=smoke collect.seed=3")
        return
    interrupts.install()
    try:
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
