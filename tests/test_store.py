"""Trained weights in the MLflow store: round trip, and one-line errors when they are gone."""

import mlflow
import pytest
import torch

from pipeline.errors import StageInputError
from pipeline.models.store import load_weights, save_weights


@pytest.fixture(autouse=True)
def experiment(mlflow_store, tmp_path):
    """Artifacts under tmp_path (the Default experiment would write to ./mlruns)."""
    location = (tmp_path / "artifacts").as_uri()
    mlflow.set_experiment(experiment_id=mlflow.create_experiment("store-test", location))


def test_weights_round_trip_through_the_artifact_store(mlflow_store):
    payload = {"kind": "bc", "state_dict": {"w": torch.arange(6.0).reshape(2, 3)}}
    with mlflow.start_run(tags={"stage": "train-ensemble"}) as run:
        save_weights(payload, "bc.pt")
    loaded = load_weights(run.info.run_id, "bc.pt")
    assert loaded["kind"] == "bc" and torch.equal(
        loaded["state_dict"]["w"], payload["state_dict"]["w"]
    )


def test_missing_weights_name_the_run_and_the_make_target(mlflow_store):
    with mlflow.start_run(tags={"stage": "train-vae"}) as run:
        pass
    with pytest.raises(StageInputError, match="missing from the artifact store") as caught:
        load_weights(run.info.run_id, "cmvae.pt")
    assert "make train-vae ARGS=force=true" in str(caught.value)


def test_damaged_weights_are_one_line(mlflow_store, tmp_path):
    broken = tmp_path / "bc.pt"
    broken.write_bytes(b"PK\x03\x04 not a checkpoint")
    with mlflow.start_run(tags={"stage": "train-ensemble"}) as run:
        mlflow.log_artifact(str(broken), "model")
    with pytest.raises(StageInputError, match="do not load") as caught:
        load_weights(run.info.run_id, "bc.pt")
    assert "\n" not in str(caught.value)
