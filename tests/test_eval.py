"""`make eval` at smoke scale on real smoke checkpoints, and its MLflow layout."""

import mlflow
import pytest

from pipeline import eval as evaluate
from pipeline.config import ConfigError
from tests.conftest import tracking_uri


@pytest.fixture(scope="module")
def smoke_eval(smoke_models):
    with tracking_uri(smoke_models["uri"]):
        result = evaluate.main([*smoke_models["overrides"], "eval.workers=2"])
    return {**smoke_models, "summary": result.summary, "eval_run": result.run_id}


def test_eval_mlflow_layout(smoke_eval):
    mlflow.set_tracking_uri(smoke_eval["uri"])
    runs = mlflow.search_runs(
        experiment_names=["drone-racing"], output_format="list", filter_string="tags.stage = 'eval'"
    )
    parents = [r for r in runs if r.data.tags.get("role") != "child"]
    assert len(parents) == 1
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(parent.info.run_id)}
    assert {"table1.md", "table1.csv", "gates_by_level.png", "trajectories.png"} <= artifacts
    children = mlflow.search_runs(
        experiment_names=["drone-racing"],
        output_format="list",
        filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'",
    )
    assert len(children) == 5 * 3
    for child in children:
        assert {"model", "samples", "members", "radius_noise", "height_noise"} <= set(
            child.data.params
        )
        assert {
            "gates_mean",
            "gates_ci95",
            "crash_rate",
            "command_change",
            "pred_std_total",
            "pred_std_aleatoric",
            "pred_std_epistemic",
            "pred_std_input",
        } <= set(child.data.metrics)
    by_model = {(c.data.params["model"], c.data.params["radius_noise"]): c for c in children}
    assert by_model[("expert", "1.5")].data.metrics["gates_mean"] == 8.0
    assert by_model[("BCE-UI5", "0.0")].data.params["samples"] == "5"
    table = mlflow.artifacts.load_text(f"runs:/{parent.info.run_id}/table1.md")
    assert "paper (1.5,2.5)" in table and "| BCE-UI3 |" in table


def test_expert_flies_every_level(smoke_eval):
    for level in range(3):
        assert smoke_eval["summary"][("expert", level)]["gates_mean"] == 8.0


@pytest.mark.parametrize(
    "override,match",
    [
        ("eval.samples=0", "eval.samples must be at least 1"),
        ("eval.models=[BC,wizard]", "unknown eval.models"),
        ("eval.levels=[[1.0]]", "two non-negative numbers"),
        ("eval.levels=[[1.0,-2.0]]", "non-negative"),
        ("eval.members=9", "eval.members must be in 1..5"),
    ],
)
def test_bad_input_before_any_flight(override, match, mlflow_store):
    with pytest.raises(ConfigError, match=match):
        evaluate.main(["scale=smoke", override])
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []
