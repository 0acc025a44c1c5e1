"""Errors that end a stage with a one-line message (see `pipeline.cli`)."""


class ConfigError(ValueError):
    """A bad override or value: the message says which and what is accepted."""


class StageInputError(RuntimeError):
    """An earlier stage's output is missing; the message names the make target to run."""


class BusyError(RuntimeError):
    """Another process is writing the same outputs (see `pipeline.locking`)."""


class WorkerLostError(RuntimeError):
    """A local pool worker died while its stage ran (killed, out of memory): a unit may be lost."""
