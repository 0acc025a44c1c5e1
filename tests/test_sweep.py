"""The sweep: parser errors before any run, and a real smoke sweep as nested MLflow runs."""

import mlflow
import pytest

from pipeline import sweep
from pipeline.config import ConfigError
from tests.conftest import tracking_uri


def test_parser_accepts_aliases_config_keys_and_grids():
    swept = sweep.parse_params(
        ["samples=1,3,5", "members=1,5", "track.radius_noise=0.5,1.0"], ["scale=smoke"]
    )
    assert swept == {
        "eval.samples": [1, 3, 5],
        "eval.members": [1, 5],
        "track.radius_noise": [0.5, 1.0],
    }
    combo = sweep.combination_overrides({"track.radius_noise": [0.5]}, (0.5,), ["scale=smoke"])
    assert "eval.levels=[[0.5,0.0]]" in combo


@pytest.mark.parametrize(
    "params,match",
    [
        (["sample=1,3"], "unknown key 'sample'"),
        (["samples="], "empty list"),
        (["samples"], "expected key=v1,v2"),
        ([], "at least one --param"),
    ],
)
def test_parser_errors(params, match):
    with pytest.raises(ConfigError, match=match):
        sweep.parse_params(params, ["scale=smoke"])


def test_wrong_type_fails_before_any_run(mlflow_store):
    with pytest.raises(ConfigError, match="takes a int"):
        sweep.main(["--param", "samples=1,three", "scale=smoke"])
    with pytest.raises(ConfigError, match="eval.samples must be at least 1"):
        sweep.main(["--param", "samples=0,1", "scale=smoke"])
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def test_smoke_sweep_nests_children(smoke_models):
    with tracking_uri(smoke_models["uri"]):
        result = sweep.main(
            [
                "--param",
                "samples=1,2",
                *smoke_models["overrides"],
                "eval.levels=[[0,0]]",
                "eval.workers=1",
            ]
        )
    mlflow.set_tracking_uri(smoke_models["uri"])
    parent = mlflow.get_run(result["run_id"])
    assert parent.data.tags["stage"] == "sweep" and parent.data.tags["swept_keys"] == "eval.samples"
    children = mlflow.search_runs(
        experiment_names=["drone-racing"],
        output_format="list",
        filter_string=f"tags.mlflow.parentRunId = '{result['run_id']}'",
    )
    assert sorted(c.data.params["sweep.eval.samples"] for c in children) == ["1", "2"]
    assert all("gates_mean_BCE_level0" in c.data.metrics for c in children)
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(result["run_id"])}
    assert {"sweep_summary.md", "sweep_gates.png"} <= artifacts
