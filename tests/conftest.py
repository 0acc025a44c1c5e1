"""Shared fixtures: the real composed config, a throwaway MLflow store, smoke datasets."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pipeline.config import as_dict, load_config


@pytest.fixture
def cfg():
    return load_config(["scale=smoke"])


@pytest.fixture
def plain(cfg):
    return as_dict(cfg)


@pytest.fixture
def mlflow_store(tmp_path, monkeypatch) -> str:
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    (tmp_path / "mlruns").mkdir()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    return uri


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory) -> dict:
    """One real smoke-scale collection (two worker processes), shared by the data tests."""
    from pipeline import collect

    root = tmp_path_factory.mktemp("smoke")
    (root / "mlruns").mkdir()
    uri = f"sqlite:///{root / 'mlruns' / 'mlflow.db'}"
    saved = os.environ.get("MLFLOW_TRACKING_URI")
    os.environ["MLFLOW_TRACKING_URI"] = uri
    try:
        paths = collect.main(
            ["scale=smoke", f"paths.datasets={root / 'data'}", "collect.workers=2"]
        )
    finally:
        if saved is None:
            os.environ.pop("MLFLOW_TRACKING_URI")
        else:
            os.environ["MLFLOW_TRACKING_URI"] = saved
    return {"paths": paths, "uri": uri, "root": Path(root)}
