"""The uncertainty stage at smoke scale on the real smoke models and held-out sets."""

import math

import mlflow
import pytest

from pipeline.config import ConfigError
from pipeline.errors import StageInputError
from pipeline.stages import uncertainty
from tests.conftest import analysis_script, tracking_uri

METRICS = {
    "nll",
    "crps",
    "calibration_error",
    "sharpness",
    "rmse",
    "nll_vx",
    "crps_yaw_rate",
    "score_input",
}
OOD = {"ood_auroc_total", "ood_auroc_epistemic", "ood_auroc_input"}


@pytest.fixture(scope="module")
def scored(smoke_models):
    with tracking_uri(smoke_models["uri"]):
        first = uncertainty.main(smoke_models["overrides"]).metrics
        again = uncertainty.main(
            [*smoke_models["overrides"], "uncertainty.propagations=[unscented,mean]"]
        ).metrics
    return {**smoke_models, "first": first, "again": again}


def test_every_propagation_on_every_set(scored):
    sets = ["nominal", "heldout-1-2", "heldout-1.5-2.5"]
    assert set(scored["first"]) == {(p, s) for p in ("mc", "unscented", "mean") for s in sets}
    for (_, name), metrics in scored["first"].items():
        assert set(metrics) >= METRICS
        assert all(math.isfinite(v) for v in metrics.values())
        assert 0.0 <= metrics["calibration_error"] <= 0.5
        assert metrics["sharpness"] > 0 and metrics["rmse"] > 0 and metrics["crps"] > 0
        assert (set(metrics) >= OOD) == (name != "nominal")
        for key in OOD & set(metrics):
            assert 0.0 <= metrics[key] <= 1.0
    # z = mu carries no input uncertainty: its score cannot rank anything
    assert scored["first"][("mean", "heldout-1-2")]["score_input"] == 0.0
    assert scored["first"][("mean", "heldout-1-2")]["ood_auroc_input"] == 0.5
    assert scored["first"][("mc", "nominal")]["score_input"] > 0.0


def test_deterministic_propagations_give_the_same_scores(scored):
    for key in [("unscented", "heldout-1-2"), ("mean", "nominal")]:
        assert scored["again"][key] == scored["first"][key]


def test_mlflow_children_and_figures(smoke_models):
    with tracking_uri(smoke_models["uri"]):
        result = uncertainty.main([*smoke_models["overrides"], "uncertainty.propagations=[mc]"])
    mlflow.set_tracking_uri(smoke_models["uri"])
    run = mlflow.get_run(result.run_id)
    assert run.info.status == "FINISHED" and run.data.tags["stage"] == "uncertainty"
    assert run.data.params["lineage.ensemble_run_id"]
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(result.run_id)}
    assert {"uncertainty.md", "uncertainty.csv", "reliability.png", "ood_roc.png"} <= artifacts
    children = mlflow.search_runs(
        experiment_names=["drone-racing"],
        output_format="list",
        filter_string=f"tags.mlflow.parentRunId = '{result.run_id}'",
    )
    assert sorted(c.data.params["dataset"] for c in children) == [
        "heldout-1-2",
        "heldout-1.5-2.5",
        "nominal",
    ]
    for child in children:
        assert (
            child.data.metrics["nll"] == result.metrics[("mc", child.data.params["dataset"])]["nll"]
        )
        noisy = child.data.params["dataset"] != "nominal"
        assert (set(child.data.metrics) >= OOD) == noisy


def test_missing_heldout_set_names_make_collect(smoke_models, tmp_path, mlflow_store):
    (tmp_path / "data").mkdir()  # the policy set is there, the held-out sets are not
    (tmp_path / "data" / "policy.h5").symlink_to(smoke_models["paths"]["policy"])
    with pytest.raises(StageInputError, match="heldout-1-2.h5; run `make collect SCALE=smoke`"):
        uncertainty.main(["scale=smoke", f"paths.datasets={tmp_path / 'data'}"])
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


@pytest.mark.parametrize(
    "override,match",
    [
        (
            "uncertainty.propagations=[mc,magic]",
            "uncertainty.propagations takes a list of mc, unscented, mean",
        ),
        ("uncertainty.members=7", "in 1..5"),
        ("uncertainty.batch=0", "at least 1"),
    ],
)
def test_bad_settings_fail_first(override, match, mlflow_store):
    with pytest.raises(ConfigError, match=match):
        uncertainty.main(["scale=smoke", override])


def test_ensemble_vs_bc_script_agrees_with_the_stage(scored, capsys):
    """docs/analysis/ensemble_vs_bc.py scores BC and the ensemble on the held-out frames: its
    ensemble on the latent mean must give the stage's RMSE of the `mean` propagation, and its
    BC on the latent mean the RMSE of the BC head applied to the encoder's mean by hand."""
    import numpy as np
    import torch

    from pipeline import closed_loop
    from pipeline.config import load_config
    from pipeline.data.normalisation import RangeNormaliser
    from pipeline.data.schema import open_dataset
    from pipeline.models.payloads import build_head, cmvae_from_payload
    from pipeline.models.predictive import LATENT, ModelSpec
    from pipeline.sim.geometry import COMMAND_FIELDS

    script = analysis_script("ensemble_vs_bc")
    with tracking_uri(scored["uri"]):
        errors = script.main(scored["overrides"])
        cfg = load_config(scored["overrides"])
        payload, heads, _ = closed_loop.load_trained(cfg, {"BC": ModelSpec("BC", "bc", 1, 1)})
    assert "RMSE on largest variance" in capsys.readouterr().out
    assert set(errors) == {"heldout-1-2", "heldout-1.5-2.5"}
    for name, by_model in errors.items():
        stage = scored["again"][("mean", name)]
        rmse = np.sqrt(by_model["BCE (latent mean)"].mean(axis=0))
        expected = [stage[f"rmse_{field}"] for field in COMMAND_FIELDS]
        np.testing.assert_allclose(rmse, expected, rtol=1e-4)
        with open_dataset(scored["paths"][name], "policy") as f:
            images, labels = f["images"][:], f["commands"][:]
        encoder, bc = cmvae_from_payload(payload), build_head(heads[("bc", LATENT, 0)])
        with torch.no_grad():
            x = torch.from_numpy(images).float() / 127.5 - 1.0
            mu, _ = encoder.encode(x.permute(0, 3, 1, 2))
            command = RangeNormaliser.from_cfg(cfg.normalisation.commands).denormalise(bc(mu))
        by_hand = ((command.numpy() - labels) ** 2).mean(axis=0)
        np.testing.assert_allclose(by_model["BC (latent mean)"].mean(axis=0), by_hand, rtol=1e-4)
