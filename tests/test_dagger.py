"""`make dagger` at smoke scale: the aggregated set grows each round, lineage is recorded."""

import mlflow
import pytest

from pipeline.config import ConfigError
from pipeline.data.schema import open_dataset
from pipeline.stages import dagger
from tests.conftest import tracking_uri


@pytest.fixture(scope="module")
def smoke_dagger(smoke_models):
    overrides = [*smoke_models["overrides"], "dagger.rounds=2", "dagger.episodes=1"]
    with tracking_uri(smoke_models["uri"]):
        final = dagger.main(overrides)
    return {**smoke_models, "final": final}


def test_aggregate_grows_and_final_policies_train_on_it(smoke_dagger):
    mlflow.set_tracking_uri(smoke_dagger["uri"])
    run = mlflow.search_runs(
        experiment_names=["drone-racing"],
        filter_string="tags.stage = 'dagger'",
        output_format="list",
    )[0]
    assert run.info.status == "FINISHED"
    metrics = run.data.metrics
    assert metrics["round0_frames_added"] > 0 and metrics["round1_frames_added"] > 0
    assert metrics["round1_frames_total"] == (
        metrics["round0_frames_added"] + metrics["round1_frames_added"]
    )
    with open_dataset(smoke_dagger["root"] / "data" / "dagger.h5", "policy") as file:
        assert len(file["images"]) == metrics["round1_frames_total"]
        assert len(set(file["episode"][:])) == 2 * 2  # two pilots x one flight x two rounds
    # round 0 flew make train-ensemble's policies; each later round its own retrained ones
    params = run.data.params
    assert params["round0_bc_run_id"] == smoke_dagger["policy_runs"]["bc"]
    assert params["round2_bc_run_id"] == smoke_dagger["final"]["bc"]
    assert len({params[f"round{r}_bc_run_id"] for r in range(3)}) == 3
    final = mlflow.get_run(smoke_dagger["final"]["ensemble"]).data.params
    assert final["policy.datasets"] == "['policy', 'dagger']"
    first = mlflow.get_run(params["round0_ensemble_run_id"]).data.params
    assert final["lineage.dataset_hash"] != first["lineage.dataset_hash"]  # trained on more data


@pytest.mark.parametrize(
    "override,match",
    [
        ("dagger.rounds=0", "dagger.rounds must be at least 1"),
        ("dagger.pilots=[expert]", "dagger.pilots"),
        ("dagger.pilots=[BC-pose]", "dagger.pilots"),
        ("dagger.radius_noise=-1.0", "non-negative"),
    ],
)
def test_bad_dagger_input_before_any_work(override, match, mlflow_store):
    with pytest.raises(ConfigError, match=match):
        dagger.main(["scale=smoke", override])
