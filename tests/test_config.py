import dataclasses
import multiprocessing
import platform
import typing

import mlflow
import pytest
import torch
from omegaconf import OmegaConf

from pipeline import schema, tracking
from pipeline.choices import Decoder
from pipeline.config import ConfigError, load_config, to_python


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
        (
            "eval.levels=[[a,2]]",
            r"eval.levels takes \[radius_noise, height_noise\] pairs of numbers",
        ),
        ("track.nope=1", "unknown config key track.nope"),
        ("+foo=1", "unknown config key foo"),
        ("~collect.seed", "collect.seed cannot be removed"),
        ("collect.seed=null", "collect.seed must not be null"),
        ("eval.samples=null", "eval.samples must not be null"),
        ("track.radius_noise=null", "must not be null"),
        ("scale=huge", "scale is a config group, one of default, paper, smoke"),
        ("track=[1,2]", "track is a config group"),
        ("vae.decoder=heavy", "vae.decoder takes one of light, reference, got 'heavy'"),
        ("vae.gate_head=x", "vae.gate_head takes one of unconstrained, constrained"),
        ("policy.propagation=foo", "policy.propagation takes one of mc, unscented, mean"),
        ("policy.action=x", "policy.action takes one of mean, mode"),
        ("fly.pilot=nobody", "fly.pilot takes one of expert"),
        ("policy.kinds=[bc,bc]", "policy.kinds names a value twice"),
        ("policy.inputs=[latent,pose]", "policy.inputs takes a list of latent, gate_pose"),
        ("uncertainty.propagations=[mc,foo]", "uncertainty.propagations takes a list of mc"),
        ("collect.perception.distance=[8,0.5]", r"distance is an interval \[low, high\]"),
        ("vae.distance_bands_m=[2,1]", "vae.distance_bands_m takes two or more increasing"),
        ("+collect.foo=2", "unknown config key collect.foo"),
        ("sim.command.low=[1,2,x,4]", r"sim.command.low takes a list of float, got 'x' at \[2\]"),
        ("vae.precision=64", "vae.precision takes one of auto, 32-true, bf16-mixed, 16-mixed"),
        ("policy.inputs=[]", "policy.inputs must name at least one"),
        ("eval.members=9", r"eval.members must be in 1..5 \(trained members\)"),
        ("study.tracks=1", "study.tracks must be at least 2"),
        ("study.seeds=[0,0]", "study.seeds names a value twice"),
        ("vae.val_fraction=1.5", r"vae.val_fraction must be in \(0, 1\)"),
        ("policy.caution.quantile=1", r"policy.caution.quantile must be in \(0, 1\)"),
        ("policy.caution.floor=0", r"policy.caution.floor must be in \(0, 1\]"),
        ("policy.caution.matched_speed=1.2", r"policy.caution.matched_speed must be in \(0, 1\]"),
        ("vae.tracker.take_over_m=0", "vae.tracker.take_over_m must be positive"),
        ("vae.tracker.release_m=-0.1", "vae.tracker.release_m must be at least 0"),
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


def test_a_run_id_is_a_string():
    """The issue's `vae_run_id=123` no longer becomes an int: the schema types it str."""
    assert load_config(["vae_run_id=123"]).vae_run_id == "123"


def test_choices_are_the_enums_and_plain_strings_downstream():
    cfg = load_config(["scale=smoke", "vae.decoder=reference", "vae.precision=bf16-mixed"])
    assert cfg.vae.decoder is Decoder.reference and cfg.vae.decoder == "reference"
    plain = to_python(cfg)
    assert type(plain["vae"]["decoder"]) is str and plain["vae"]["precision"] == "bf16-mixed"
    assert plain["policy"]["inputs"] == ["latent"] and type(plain["policy"]["inputs"][0]) is str


def test_the_schema_covers_every_key_of_conf():
    """Every key of the composed YAML has a schema field and the other way round."""
    plain = to_python(load_config())

    def walk(node, hint, prefix=""):
        fields = typing.get_type_hints(hint)
        assert set(node) == set(fields), prefix
        for key, value in node.items():
            if dataclasses.is_dataclass(fields[key]):
                walk(value, fields[key], f"{prefix}{key}.")

    walk(plain, schema.Config)


def test_the_ladder_study_is_make_study_with_the_ladder_models():
    """`make ladder` (study=ladder) keeps every study setting and flies BC, ladder models and
    BC on attitude."""
    from pipeline.models.predictive import ladder_models

    plain, ladder = to_python(load_config()), to_python(load_config(["study=ladder"]))
    assert ladder["study"] == plain["study"]
    assert ladder["eval"]["models"][0] == "BC"
    assert set(ladder["eval"]["models"][1:]) <= {*ladder_models(1), "BC-att"}
    assert all(set(pair) <= set(ladder["eval"]["models"]) for pair in ladder["eval"]["comparisons"])
    assert {k: v for k, v in ladder["eval"].items() if k not in ("models", "comparisons")} == {
        k: v for k, v in plain["eval"].items() if k not in ("models", "comparisons")
    }


def test_the_attitude_study_is_make_study_with_the_paper_models_on_attitude():
    """`make attitude` (study=attitude): every study setting, the paper's four models with
    roll and pitch beside z, and its three comparisons."""
    from pipeline.models.predictive import attitude_models, paper_models

    plain, attitude = to_python(load_config()), to_python(load_config(["study=attitude"]))
    assert attitude["study"] == plain["study"]
    assert attitude["eval"]["models"] == list(attitude_models(1))
    assert [m.replace("-att", "") for m in attitude["eval"]["models"]] == list(paper_models(1))
    assert all(spec.inputs == ("latent", "attitude") for spec in attitude_models(1).values())
    assert attitude["eval"]["comparisons"] == [
        [f"{a}-att", f"{b}-att"] for a, b in plain["eval"]["comparisons"]
    ]


def test_the_cautious_study_is_make_study_on_the_harder_tracks_with_its_references():
    """`make cautious` (study=cautious): the study's settings but the harder-track studies'
    track seeds and levels (so its flights pair with theirs), BC, BCE-UI5 and the cautious
    model, each comparison between models it flies."""
    plain, cautious = to_python(load_config()), to_python(load_config(["study=cautious"]))
    assert {**cautious["study"], "seed": plain["study"]["seed"]} == plain["study"]
    assert cautious["study"]["seed"] == 4000
    assert cautious["eval"]["levels"] == [[2.0, 3.0], [2.5, 3.5]]
    assert cautious["eval"]["models"] == [
        "expert",
        "BC",
        "BCE-UI5",
        "BCE-UI5-cautious",
        "BCE-UI5-slow",
    ]
    assert all(set(p) <= set(cautious["eval"]["models"]) for p in cautious["eval"]["comparisons"])
    assert cautious["policy"] == plain["policy"]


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
    assert run.data.tags["cpu"] == tracking.cpu_kind()
    assert run.data.params["track.radius"] == "8.0"
    assert not any("/" in key for key in run.data.params)  # one parameter set, dotted keys
    assert run.data.tags["command"].split()[0] in ("pytest", "python")  # how it was started
    logged = mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/config.yaml")
    assert OmegaConf.create(logged) == cfg
    packages = mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/environment.txt").splitlines()
    assert packages[0] == f"# python {platform.python_version()}"
    assert f"torch=={torch.__version__}" in packages and f"mlflow=={mlflow.__version__}" in packages
    assert tracking.latest_finished_run(cfg, "collect") is None


def open_new_store(uri: str, start: typing.Any, outcomes: typing.Any) -> None:
    start.wait()
    try:
        tracking.open_store(uri).search_experiments(max_results=1)
        outcomes.put("opened")
    except Exception as error:  # noqa: BLE001 - the test reports what each process met
        outcomes.put(f"{type(error).__name__}: {str(error).splitlines()[0]}")


def test_processes_opening_one_new_store_at_once_all_open_it(tmp_path):
    """MLflow migrates an empty sqlite store without a lock: three processes released together
    on one new store failed in 5 of 5 tries ('duplicate column name: step') before
    `tracking.open_store` took its lock, as a stage and the test polling it once did in CI."""
    processes = 3
    context = multiprocessing.get_context("fork")
    start, outcomes = context.Barrier(processes), context.Queue()
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    workers = [
        context.Process(target=open_new_store, args=(uri, start, outcomes))
        for _ in range(processes)
    ]
    for worker in workers:
        worker.start()
    met = [outcomes.get(timeout=120) for _ in workers]
    for worker in workers:
        worker.join(timeout=30)
    assert met == ["opened"] * processes, met


def test_cpu_kind_names_the_generation_and_the_vector_units(tmp_path):
    """Two processors of one /proc/cpuinfo: the first is read, only the flags that choose
    kernels are kept, and a missing file falls back to what `platform` knows."""
    core = (
        "processor\t: {n}\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 17\n"
        "model name\t: AMD EPYC\nstepping\t: 1\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16\n"
    )
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(core.format(n=0) + "\n" + core.format(n=1).replace("avx512", "x"))
    assert tracking.cpu_kind(cpuinfo) == (
        "AMD EPYC (family 25 model 17 stepping 1; avx2 avx512f avx512_bf16)"
    )
    cpuinfo.write_text(core.format(n=0).replace(" avx2 avx512f avx512_bf16", ""))
    assert tracking.cpu_kind(cpuinfo) == "AMD EPYC (family 25 model 17 stepping 1; no avx2)"
    assert tracking.cpu_kind(tmp_path / "missing")
