import mlflow
import pytest
from omegaconf import OmegaConf

from pipeline import tracking
from pipeline.config import ConfigError, load_config


def test_scales_compose():
    sizes = {
        s: load_config([f"scale={s}"]).collect.perception.images
        for s in ("smoke", "default", "paper")
    }
    assert sizes["smoke"] < sizes["default"] < sizes["paper"] == 300000
    assert load_config(["scale=smoke"]).paths.datasets == "datasets/smoke"


@pytest.mark.parametrize(
    "override,match",
    [
        ("collect.workers=two", "takes an int"),
        ("force=maybe", "takes a bool"),
        ("sim.command.low=3", "takes a list"),
        ("sim.command.low=[a,b,c,d]", "takes a list of float"),
        ("eval.levels=[[a,2]]", "list of list of float"),
        ("track.nope=1", "no such key"),
        ("+foo=1", "unknown config key foo"),
        ("~collect.seed", "collect.seed was removed"),
        ("collect.seed=null", "collect.seed must not be null"),
        ("eval.samples=null", "eval.samples must not be null"),
        ("track.radius_noise=null", "must not be null"),
        ("vae_run_id=123", "run id or path"),
        ("scale=huge", "scale is a config group, one of default, paper, smoke"),
        ("track=[1,2]", "track is a config group"),
        ("vae.decoder=heavy", "vae.decoder takes one of light, reference; got 'heavy'"),
        ("vae.gate_head=x", "vae.gate_head takes one of unconstrained, constrained"),
        ("policy.propagation=foo", "policy.propagation takes one of mc, unscented, mean"),
        ("policy.action=x", "policy.action takes one of mean, mode"),
        ("fly.pilot=nobody", "fly.pilot takes one of expert"),
        ("policy.kinds=[bc,bc]", "policy.kinds names a value twice"),
        ("policy.inputs=[latent,pose]", "policy.inputs takes a list of latent, gate_pose"),
        ("uncertainty.propagations=[mc,foo]", "uncertainty.propagations takes a list of mc"),
        ("collect.perception.distance=[8,0.5]", r"distance is an interval \[low, high\]"),
    ],
)
def test_bad_overrides(override, match):
    with pytest.raises(ConfigError, match=match) as caught:
        load_config(["scale=smoke", override])
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    "override",
    ["sim.controller=null", "vae_run_id=abc123", "fly.plot=out.png", "eval.levels=[[1,2]]"],
)
def test_nullable_and_list_values_accepted(override):
    load_config(["scale=smoke", override])


def test_int_may_stand_for_float():
    assert load_config(["track.radius_noise=1"]).track.radius_noise == 1


def test_stage_run_tags_params_and_failure(mlflow_store):
    cfg = load_config(["scale=smoke"])
    with pytest.raises(RuntimeError), tracking.stage_run(cfg, "collect"):
        raise RuntimeError("boom")
    mlflow.set_tracking_uri(mlflow_store)
    (run,) = mlflow.search_runs(experiment_names=["drone-racing"], output_format="list")
    assert run.info.status == "FAILED"
    assert run.data.tags["stage"] == "collect" and run.data.tags["scale"] == "smoke"
    assert run.data.tags["git_commit"]
    assert run.data.params["track.radius"] == "8.0"
    assert not any("/" in key for key in run.data.params)  # one parameter set, dotted keys
    assert run.data.tags["command"].split()[0] in ("pytest", "python")  # how it was started
    logged = mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/config.yaml")
    assert OmegaConf.create(logged) == cfg
    assert tracking.latest_finished_run(cfg, "collect") is None
