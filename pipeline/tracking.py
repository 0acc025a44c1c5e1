"""MLflow bookkeeping shared by every stage: where the store is and how a stage run is opened.

Each stage runs inside `stage_run(cfg, "collect")`: experiment `tracking.experiment`, tags
`stage`, `scale`, `git_commit`, `host`, `cpu` and `pid`, the resolved config flattened into
params. An exception inside the block leaves the run FAILED (MLflow's ActiveRun does this on
exit), a SIGTERM or SIGINT leaves it KILLED, and a run whose process died without closing it
is marked KILLED by the next stage run of its scale on the same host.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import importlib.metadata
import os
import platform
import shlex
import socket
import subprocess
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import mlflow
from mlflow.data.dataset_source_registry import resolve_dataset_source
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import Run
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

from pipeline import interrupts, locking
from pipeline.config import PROJECT_ROOT, to_python
from pipeline.errors import StageInputError

MAX_PARAMS_PER_BATCH = 100
MAX_TAG_CHARS = 8000  # MLflow's limit on a tag value


SQLITE = "sqlite:///"


def tracking_uri(cfg: DictConfig) -> str:
    """MLFLOW_TRACKING_URI wins; a relative sqlite path is taken from the project root."""
    uri = os.environ.get("MLFLOW_TRACKING_URI") or cfg.tracking.uri
    if uri.startswith(SQLITE) and not uri.startswith(SQLITE + "/"):
        db_path = PROJECT_ROOT / uri[len(SQLITE) :]
        db_path.parent.mkdir(parents=True, exist_ok=True)
        uri = SQLITE + str(db_path)
    return uri


def sqlite_database(uri: str) -> Path | None:
    """The database file of a sqlite store's (absolute) URI; None for any other store."""
    return Path(uri[len(SQLITE) :]) if uri.startswith(SQLITE) else None


def artifact_root(uri: str) -> str | None:
    """Artifacts of a sqlite store go beside the database (`mlruns/artifacts`)."""
    db = sqlite_database(uri)
    return (db.parent / "artifacts").as_uri() if db else None


def checkpoint_dir(cfg: DictConfig, name: str) -> Path:
    """Lightning checkpoints of a training, kept beside the MLflow store they belong to."""
    db = sqlite_database(tracking_uri(cfg))
    root = db.parent if db else PROJECT_ROOT / "mlruns"
    return root / "checkpoints" / cfg.scale.name / name


def require_writable(uri: str) -> None:
    """Every stage writes runs: a read-only sqlite store is a one-line error up front."""
    db = sqlite_database(uri)
    if db is None:
        return
    for path in (db, db.parent):  # sqlite also writes its journal beside the database
        if path.exists() and not os.access(path, os.W_OK):
            raise StageInputError(
                f"the MLflow store {db} is read-only ({path} is not writable); make it writable "
                "or point MLFLOW_TRACKING_URI at another store"
            )


def open_store(uri: str) -> MlflowClient:
    """A client of the store at `uri`, whose tables one process at a time creates.

    MLflow's tracking store migrates an empty database without a lock (in
    `SqlAlchemyStore.__init__`), so processes opening one new sqlite store at once all migrate
    it and some fail ('table metrics already exists', 'duplicate column name: step'):
    two stages started together on a fresh clone, or a test polling a stage's store. Opening
    it here first, under a lock beside the database, leaves the later openings nothing to do.
    """
    db = sqlite_database(uri)
    if db is None:
        return MlflowClient(uri)
    with locking.exclusive(db.with_name(db.name + ".lock"), f"the MLflow store {db}", wait=True):
        return MlflowClient(uri)  # a client opens its store when made


def setup(cfg: DictConfig) -> str:
    """Point MLflow at the project's store and make sure the experiment exists; returns its id."""
    uri = tracking_uri(cfg)
    require_writable(uri)
    open_store(uri)
    mlflow.set_tracking_uri(uri)
    name = cfg.tracking.experiment
    experiment = mlflow.get_experiment_by_name(name)
    if experiment is None:
        with contextlib.suppress(mlflow.exceptions.MlflowException):  # lost a creation race
            mlflow.create_experiment(name, artifact_location=artifact_root(uri))
        experiment = mlflow.get_experiment_by_name(name)
    if experiment is None:
        raise StageInputError(
            f"the MLflow store {uri} has no experiment {name!r} and cannot create it"
        )
    mlflow.set_experiment(experiment_id=experiment.experiment_id)
    return experiment.experiment_id


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    flat: dict[str, str] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = str(value)
    return flat


def git_commit() -> str:
    """HEAD of the project's checkout, with `-dirty` when there are uncommitted changes."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=PROJECT_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=PROJECT_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


CPU_FLAGS_THAT_CHANGE_NUMBERS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def cpu_kind(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The processor, e.g. `AMD EPYC (family 25 model 17 stepping 1; avx2 avx512f avx512_bf16)`.

    Same seed, same kind: the same numbers bit for bit. The vector units (and with bf16 units
    the CM-VAE's precision) choose torch's and NumPy's kernels, and so their rounding; a VM's
    model name alone ("AMD EPYC") does not tell two generations apart."""
    try:
        first = cpuinfo.read_text().split("\n\n")[0]
    except OSError:
        return platform.processor() or platform.machine() or "unknown"
    fields = dict(
        (key.strip(), value.strip())
        for key, _, value in (line.partition(":") for line in first.splitlines())
    )
    flags = set(fields.get("flags", "").split())
    ident = " ".join(
        f"{name} {fields[key]}"
        for name, key in (("family", "cpu family"), ("model", "model"), ("stepping", "stepping"))
        if key in fields
    )
    vector = " ".join(flag for flag in CPU_FLAGS_THAT_CHANGE_NUMBERS if flag in flags)
    name = fields.get("model name") or platform.processor() or "unknown"
    return f"{name} ({ident}; {vector or 'no avx2'})"


def command_line() -> str:
    """How this process was started, e.g. `python -m pipeline.stages.eval scale=smoke`."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    head = ["python", "-m", spec.name] if spec is not None else [Path(sys.argv[0]).name]
    return shlex.join([*head, *sys.argv[1:]])


@functools.cache  # a process's packages do not change; reading them takes ~0.1 s
def installed_packages() -> str:
    """`name==version` of every installed distribution, sorted, after the Python version: with
    the `cpu` tag, what a bit-for-bit rerun needs besides the commit and the config."""
    versions = {
        (dist.metadata["Name"] or "").lower(): dist.version
        for dist in importlib.metadata.distributions()
    }
    lines = [f"{name}=={version}" for name, version in sorted(versions.items()) if name]
    return "\n".join([f"# python {platform.python_version()}", *lines]) + "\n"


def log_config(cfg: DictConfig) -> None:
    """The resolved config once: as searchable params (dotted keys) and as `config.yaml`; the
    installed packages as `environment.txt`."""
    mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config.yaml")
    mlflow.log_text(installed_packages(), "environment.txt")
    params = flatten(to_python(cfg))
    items = sorted(params.items())
    for start in range(0, len(items), MAX_PARAMS_PER_BATCH):
        mlflow.log_params(dict(items[start : start + MAX_PARAMS_PER_BATCH]))


@contextlib.contextmanager
def stage_run(
    cfg: DictConfig,
    stage: str,
    run_name: str | None = None,
    parent_run_id: str | None = None,
    tags: Mapping[str, str] | None = None,
    run_id: str | None = None,
) -> Iterator[mlflow.ActiveRun]:
    """One MLflow run around a stage; KILLED if a signal stops it (FAILED on an error).

    `run_id` continues an interrupted run (a resumed training) instead of opening a new one."""
    experiment_id = setup(cfg)
    mark_orphans(experiment_id, cfg.scale.name)
    all_tags = {
        "stage": stage,
        "scale": cfg.scale.name,
        "git_commit": git_commit(),
        "host": socket.gethostname(),
        "cpu": cpu_kind(),
        "pid": str(os.getpid()),
        "command": command_line()[:MAX_TAG_CHARS],
    }
    all_tags.update(tags or {})
    opened = None
    try:
        with mlflow.start_run(
            run_id=run_id,
            run_name=run_name or stage,
            parent_run_id=parent_run_id,
            nested=parent_run_id is not None,
            tags=all_tags,
            log_system_metrics=True,  # CPU, memory, disk, GPU when present (psutil)
        ) as run:
            opened = run.info.run_id
            log_config(cfg)
            yield run
    except BaseException:
        if opened is not None and interrupts.received() is not None:
            MlflowClient().set_terminated(opened, "KILLED")
        raise


def process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive
        return True
    return True


def mark_orphans(experiment_id: str, scale: str) -> list[str]:
    """Mark KILLED the RUNNING runs of `scale` whose process on this host is gone (SIGKILL,
    power loss): nothing else would ever end them. Returns their ids."""
    host = socket.gethostname()
    runs = mlflow.search_runs(
        [experiment_id],
        filter_string=(
            f"tags.scale = '{scale}' and tags.host = '{host}' and attributes.status = 'RUNNING'"
        ),
        output_format="list",
    )
    orphans = [
        run.info.run_id
        for run in runs
        if run.data.tags.get("pid", "").isdigit() and not process_alive(int(run.data.tags["pid"]))
    ]
    client = MlflowClient()
    for run_id in orphans:
        client.set_terminated(run_id, "KILLED")
        print(f"marked run {run_id} KILLED: its process ended without closing it")
    return orphans


DIGEST_CHARS = 32  # MLflow's dataset digest column holds 36 characters


def log_dataset(path: Path, digest: str, context: str) -> None:
    """File `path` as an input of the active run (the UI's Datasets column): name = file stem,
    digest = its content hash (stored when it was written), context = training, validation,
    evaluation or collected."""
    with warnings.catch_warnings():  # two registered local sources both claim file:// URIs
        warnings.simplefilter("ignore", UserWarning)
        source = resolve_dataset_source(Path(path).resolve().as_uri())
    # MetaDataset's `profile` is abstract in its type stubs only; MLflow instantiates it itself.
    dataset = MetaDataset(source, name=Path(path).stem, digest=digest[:DIGEST_CHARS])  # type: ignore[abstract]
    mlflow.log_input(dataset, context=context)


def latest_finished_run(cfg: DictConfig, stage: str, extra_filter: str = "") -> Run | None:
    """Most recent FINISHED run of `stage` at this scale, or None."""
    experiment_id = setup(cfg)
    query = (
        f"tags.stage = '{stage}' and tags.scale = '{cfg.scale.name}' "
        "and attributes.status = 'FINISHED'"
    )
    if extra_filter:
        query += f" and {extra_filter}"
    runs = mlflow.search_runs(
        [experiment_id],
        filter_string=query,
        order_by=["attributes.start_time DESC"],
        max_results=1,
        output_format="list",
    )
    return runs[0] if runs else None


def top_level_runs(cfg: DictConfig, stage: str, limit: int = 50) -> list[Run]:
    """Finished runs of `stage` at this scale that are not nested in another run, newest first.

    Sweeps nest eval runs inside themselves; those are not the stage's own results.
    """
    experiment_id = setup(cfg)
    runs = mlflow.search_runs(
        [experiment_id],
        filter_string=(
            f"tags.stage = '{stage}' and tags.scale = '{cfg.scale.name}' "
            "and attributes.status = 'FINISHED'"
        ),
        order_by=["attributes.start_time DESC"],
        max_results=1000,
        output_format="list",
    )
    return [r for r in runs if "mlflow.parentRunId" not in r.data.tags][:limit]


def flown_models(run: Run) -> set[str]:
    """The eval.models a study or eval run flew (its logged config)."""
    return set(ast.literal_eval(run.data.params.get("eval.models", "[]")))


def latest_by_kind(
    cfg: DictConfig,
    stage: str,
    kinds: Sequence[str],
    kinds_of: Callable[[set[str]], set[str]],
) -> dict[str, Run | None]:
    """The newest top-level run of `stage` of each kind, a run's kinds following from the
    models it flew (`kinds_of`, e.g. `predictive.study_kinds`): a later study of one kind does
    not hide the latest of another."""
    latest: dict[str, Run | None] = dict.fromkeys(kinds)
    for run in top_level_runs(cfg, stage, limit=1000):
        for kind in kinds_of(flown_models(run)) & set(kinds):
            if latest[kind] is None:
                latest[kind] = run
    return latest


def has_artifact(run: Run, path: str) -> bool:
    """Whether `run` logged the artifact file `path` (e.g. `figures/reconstructions.png`)."""
    folder = os.path.dirname(path) or None
    listed = MlflowClient().list_artifacts(run.info.run_id, folder)
    return any(item.path == path and not item.is_dir for item in listed)


def log_child_run(
    cfg: DictConfig,
    parent_run_id: str,
    stage: str,
    name: str,
    params: Mapping[str, Any],
    metrics: Mapping[str, float],
) -> None:
    """One nested result run (tag role=child) under a stage's parent run."""
    with mlflow.start_run(
        run_name=name,
        nested=True,
        parent_run_id=parent_run_id,
        tags={"stage": stage, "scale": cfg.scale.name, "role": "child"},
    ):
        mlflow.log_params(dict(params))
        mlflow.log_metrics(dict(metrics))
