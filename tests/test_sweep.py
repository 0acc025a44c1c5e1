"""The sweep: parser errors before any run, pairing combinations that fly the same tracks, and a
real smoke sweep as nested MLflow runs."""

from types import SimpleNamespace

import mlflow
import numpy as np
import pytest

from pipeline import closed_loop
from pipeline.config import ConfigError, load_config
from pipeline.errors import StageInputError
from pipeline.stages import sweep
from tests.conftest import tracking_uri


def test_parser_accepts_aliases_config_keys_and_grids():
    swept = sweep.parse_params(
        ["samples=1,3,5", "members=1,5", "track.radius_noise=0.5,1.0"], ["scale=smoke"]
    )
    values = {key: [value for _, value in pairs] for key, pairs in swept.items()}
    assert values == {
        "eval.samples": [1, 3, 5],
        "eval.members": [1, 5],
        "track.radius_noise": [0.5, 1.0],
    }
    point = swept["track.radius_noise"][0]
    combo = sweep.combination_overrides({"track.radius_noise": [point]}, (point,), ["scale=smoke"])
    assert "eval.levels=[[0.5,0.0]]" in combo


def test_hydra_grammar_lists_ranges_and_yaml_1_1_words():
    swept = sweep.parse_params(
        ["eval.levels=[[0,0]],[[1,2]]", "samples=range(1,4)", "vae.lr=1e-3,1e-4"], ["scale=smoke"]
    )
    assert [v for _, v in swept["eval.levels"]] == [[[0, 0]], [[1, 2]]]
    assert [v for _, v in swept["eval.samples"]] == [1, 2, 3]
    assert [v for _, v in swept["vae.lr"]] == [0.001, 0.0001]  # floats, not strings
    combo = sweep.combination_overrides(
        {"eval.levels": swept["eval.levels"]}, (swept["eval.levels"][1],), ["scale=smoke"]
    )
    assert combo[-1] == "eval.levels=[[1,2]]"


def test_a_users_models_are_kept_when_they_include_the_generic_one():
    swept = sweep.parse_params(["samples=1,3"], ["scale=smoke", "eval.models=[BC,BCE]"])
    combo = sweep.combination_overrides(
        swept, (swept["eval.samples"][0],), ["eval.models=[BC,BCE]"]
    )
    assert "eval.models=[BCE]" not in combo and "eval.models=[BC,BCE]" in combo


@pytest.mark.parametrize(
    "params,match",
    [
        (["sample=1,3"], "unknown key 'sample'"),
        (["samples="], "expected key=v1,v2"),
        (["samples"], "expected key=v1,v2"),
        ([], "at least one --param"),
        (["samples=1,3", "eval.samples=5"], "eval.samples is already swept"),
        (["samples=range(1,"], "--param 'samples=range"),
    ],
)
def test_parser_errors(params, match):
    with pytest.raises(ConfigError, match=match) as caught:
        sweep.parse_params(params, ["scale=smoke"])
    assert "\n" not in str(caught.value)


def test_sweeping_samples_needs_the_generic_model_in_a_users_models():
    with pytest.raises(ConfigError, match="add BCE to eval.models"):
        sweep.parse_params(["samples=1,3"], ["scale=smoke", "eval.models=[BC,BCE-UI5]"])


def test_no_trained_models_fails_before_the_sweep_run_opens(mlflow_store):
    with pytest.raises(StageInputError, match="make train-vae"):
        sweep.main(["--param", "samples=1,3", "scale=smoke"])
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def test_wrong_type_fails_before_any_run(mlflow_store):
    with pytest.raises(ConfigError, match="takes an int"):
        sweep.main(["--param", "samples=1,three", "scale=smoke"])
    with pytest.raises(ConfigError, match="eval.samples must be at least 1"):
        sweep.main(["--param", "samples=0,1", "scale=smoke"])
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def _result(cells_by_model: dict, levels=((1.0, 2.0),)) -> SimpleNamespace:
    """What `paired_rows` reads of an EvalResult: each (model, level)'s cells, the levels."""
    summary = {
        (model, 0): SimpleNamespace(gates_cells=np.asarray(cells, dtype=float))
        for model, cells in cells_by_model.items()
    }
    return SimpleNamespace(summary=summary, levels=list(levels))


def test_later_combinations_pair_with_the_first_on_the_same_tracks_only():
    rng = np.random.default_rng(0)
    base = rng.integers(0, 33, size=(1, 12)).astype(float)
    results = [
        ("eval.samples=1", "tracks A", _result({"BCE": base})),
        ("eval.samples=3", "tracks A", _result({"BCE": base + 2.0})),  # a shifted copy
        ("eval.samples=5", "tracks A", _result({"BCE": base, "BC": base})),  # identical; BC new
        ("track.radius_noise=2", "tracks B", _result({"BCE": base + 9.0})),  # other tracks
    ]
    rows = sweep.paired_rows(results)
    assert [r.comparison for r in rows] == [
        "BCE eval.samples=3 - BCE eval.samples=1",
        "BCE eval.samples=5 - BCE eval.samples=1",
    ]
    shifted, same = rows
    assert shifted.mean == 2.0 and shifted.ci_low == 2.0 and shifted.p_value < 0.01
    assert same.mean == 0.0 and same.p_value == 1.0 and shifted.level == "(1,2)"
    assert sweep.paired_rows(results[:1]) == []


def test_paired_rows_are_mlflow_metrics_and_evals_keys_stay_as_they_were():
    d = SimpleNamespace(mean=1.0, low=-0.5, high=2.5, p_value=0.25)
    swept = closed_loop.Comparison.of("BCE eval.samples=3 - BCE eval.samples=1", "(2,3)", d)
    assert set(swept.metrics()) == {
        f"diff_BCE_eval.samples_3_minus_BCE_eval.samples_1_2_3_{name}"
        for name in ("mean", "ci_low", "ci_high", "p_value")
    }
    paired = closed_loop.Comparison.of("BCE-UI5 - BC", "(1.5,2.5)", d)
    assert paired.metrics()["diff_BCE-UI5_minus_BC_1.5_2.5_mean"] == 1.0


def test_a_noise_sweep_flies_other_tracks_and_a_samples_sweep_the_same():
    overrides = ["scale=smoke"]
    swept = sweep.parse_params(["samples=1,3", "track.radius_noise=0.5,1.0"], overrides)
    keys = {}
    for samples in swept["eval.samples"]:
        for noise in swept["track.radius_noise"]:
            combo = sweep.combination_overrides(swept, (samples, noise), overrides)
            keys[(samples[1], noise[1])] = sweep.flights_key(load_config(combo))
    assert keys[(1, 0.5)] == keys[(3, 0.5)] and keys[(1, 1.0)] == keys[(3, 1.0)]
    assert keys[(1, 0.5)] != keys[(1, 1.0)]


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
    summary = mlflow.artifacts.load_text(f"runs:/{result['run_id']}/sweep_summary.md")
    rows = [line for line in summary.splitlines() if line.startswith("| ") and "BCE" in line]
    assert [row.split(" | ")[:3] for row in rows] == [
        ["| 1", "BCE", "(0,0)"],
        ["| 2", "BCE", "(0,0)"],
    ]
    # the same tracks and seeds: the mean of the differences is the difference of the means
    (paired,) = result["paired"]
    one, two = (r["gates_mean"] for r in result["rows"])
    assert paired.comparison == "BCE eval.samples=2 - BCE eval.samples=1"
    assert paired.mean == pytest.approx(two - one, abs=1e-3)
    assert {"sweep_paired.md", "sweep_paired.csv"} <= artifacts
    key = "diff_BCE_eval.samples_2_minus_BCE_eval.samples_1_0_0"
    assert parent.data.metrics[f"{key}_mean"] == paired.mean
    assert parent.data.metrics[f"{key}_p_value"] == paired.p_value
