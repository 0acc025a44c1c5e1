"""Shared fixtures: the real composed config, a throwaway MLflow store, smoke-scale stages."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shutil
from pathlib import Path

import mlflow
import pytest

from pipeline.config import as_dict, load_config

# Stage runs log system metrics every 10 s by default; smoke runs are shorter than that.
os.environ.setdefault("MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL", "1")


# A test that needs one of these runs real stages at smoke scale: marked slow (make test-fast).
STAGE_FIXTURES = {"smoke_data", "smoke_models", "mlflow_store"}


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        if STAGE_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(autouse=True)
def torch_threads():
    """Each test leaves torch's thread count as it found it: the benchmarks' latency helpers
    and inline pools set one thread, and an in-process training after them would differ from
    the same training in a fresh stage process (the fault tests compare the two)."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def cfg():
    return load_config(["scale=smoke"])


@pytest.fixture
def plain(cfg):
    return as_dict(cfg)


@pytest.fixture(scope="session")
def empty_store(tmp_path_factory) -> str:
    """A sqlite store holding MLflow's tables and nothing else, made once per session: creating
    them (alembic's migrations) takes about 2 s, more than most tests that need a new store.
    A copy is the store a stage would create (its default experiment's artifact location is
    the working directory's, the same in every test; the stages log to their own experiment)."""
    from pipeline import tracking

    uri = f"sqlite:///{tmp_path_factory.mktemp('empty-store') / 'mlflow.db'}"
    tracking.open_store(uri)
    return uri


def copy_store(folder: Path, copy_of: str) -> str:
    """A sqlite store in `folder` (mlruns/mlflow.db), a copy of another store's database: the
    session's empty store, or one with trained models."""
    (folder / "mlruns").mkdir(parents=True)
    db = folder / "mlruns" / "mlflow.db"
    shutil.copy(copy_of.removeprefix("sqlite:///"), db)
    return f"sqlite:///{db}"


@pytest.fixture
def mlflow_store(tmp_path, monkeypatch, empty_store) -> str:
    """A new store of the test's own, MLFLOW_TRACKING_URI pointing at it."""
    uri = copy_store(tmp_path, empty_store)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    mlflow.set_tracking_uri(uri)
    return uri


@contextlib.contextmanager
def tracking_uri(uri: str):
    """MLFLOW_TRACKING_URI set for a block (session fixtures cannot use monkeypatch)."""
    saved = os.environ.get("MLFLOW_TRACKING_URI")
    os.environ["MLFLOW_TRACKING_URI"] = uri
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop("MLFLOW_TRACKING_URI")
        else:
            os.environ["MLFLOW_TRACKING_URI"] = saved


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory) -> dict:
    """One real smoke-scale collection (two worker processes) into its own MLflow store."""
    from pipeline.stages import collect

    root = tmp_path_factory.mktemp("smoke")
    (root / "mlruns").mkdir()
    uri = f"sqlite:///{root / 'mlruns' / 'mlflow.db'}"
    overrides = ["scale=smoke", f"paths.datasets={root / 'data'}"]
    with tracking_uri(uri):
        paths = collect.main([*overrides, "collect.workers=2"])
    return {"paths": paths, "uri": uri, "root": Path(root), "overrides": overrides}


@pytest.fixture(scope="session")
def smoke_models(smoke_data) -> dict:
    """The CM-VAE and both policies trained at smoke scale on the smoke data, same store."""
    from pipeline.stages import train_ensemble, train_vae

    with tracking_uri(smoke_data["uri"]):
        vae_run = train_vae.main(smoke_data["overrides"])
        policy_runs = train_ensemble.main(smoke_data["overrides"])
    return {**smoke_data, "vae_run": vae_run, "policy_runs": policy_runs}


def dataset_inputs(run) -> dict[tuple[str, str], str]:
    """{(dataset name, context): digest} of a run's logged dataset inputs."""
    return {
        (i.dataset.name, next(t.value for t in i.tags if t.key == "mlflow.data.context")): (
            i.dataset.digest
        )
        for i in run.inputs.dataset_inputs
    }


def analysis_script(name: str):
    """docs/analysis/<name>.py as a module: the analysis scripts are files, not a package."""
    path = Path(__file__).parents[1] / "docs" / "analysis" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
