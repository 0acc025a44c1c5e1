"""`make eval` at smoke scale on real smoke checkpoints, and its MLflow layout."""

from dataclasses import replace
from types import SimpleNamespace

import mlflow
import numpy as np
import pytest

from pipeline import closed_loop, flight_worker
from pipeline.config import ConfigError, load_config
from pipeline.errors import StageInputError
from pipeline.models import store
from pipeline.models.predictive import LATENT, STD_KEYS
from pipeline.stages import eval as evaluate
from tests.conftest import tracking_uri


@pytest.fixture(scope="module")
def smoke_eval(smoke_models):
    with tracking_uri(smoke_models["uri"]):
        result = evaluate.main([*smoke_models["overrides"], "eval.workers=2"])
    return {**smoke_models, "summary": result.summary, "eval_run": result.run_id}


def test_eval_mlflow_layout(smoke_eval):
    mlflow.set_tracking_uri(smoke_eval["uri"])
    parent = mlflow.get_run(smoke_eval["eval_run"])
    assert parent.info.status == "FINISHED" and parent.data.tags["stage"] == "eval"
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(parent.info.run_id)}
    assert {
        "table1.md",
        "table1.csv",
        "gates_by_level.png",
        "trajectories.png",
        "uncertainty_timeline.png",
    } <= artifacts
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
            "gates_ci_low",
            "gates_ci_high",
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


def test_failure_auroc_is_logged_only_for_ensembles_that_failed(smoke_eval):
    """A (model, level) logs failure AUROCs only if one of its flights failed and its score
    varies: never BC (its std is constant zero), never a level flown through. The smoke models
    may fail no flight at all (on 7a77390's code, with the members initialised as nn.Linear
    is, none did), so the AUROC itself is tested on constructed flights below."""
    summary = smoke_eval["summary"]
    all_gates = summary[("expert", 0)].gates_cells.max()
    for (model, level), s in summary.items():
        if s.failure_aurocs:
            assert model.startswith("BCE"), model
            assert (s.gates_cells < all_gates).any(), (model, level)
            assert all(0.0 <= v <= 1.0 for v in s.failure_aurocs.values())


def flight_rows(endings, steps=90, hz=30.0, rise_s=None):
    """Flight results as run_fleet returns them (the fields failure_aurocs reads), with a score
    that jumps `rise_s` before each end."""
    rows = []
    for ending in endings:
        time = np.arange(1, steps + 1) / hz
        score = np.zeros(steps)
        if rise_s is not None:
            score[time >= time[-1] - rise_s] = 1.0
        series = {"time": time, "gates": np.zeros(steps, int)}
        series.update({key: score for key in STD_KEYS})
        rows.append(SimpleNamespace(flight=SimpleNamespace(ending=ending), series=series))
    return rows


def test_fleets_group_jobs_of_one_model_seed_and_level_in_job_order():
    """Size 1 is job order; larger fleets hold one model, training seed and level, at most
    `size` jobs, each fleet where its first job stands; every job flies once."""
    jobs = flight_worker.make_jobs(["expert", "BC"], [[0, 0], [1, 2]], 3, 1, seed=0, policy_seeds=2)
    assert flight_worker.fleets(jobs, 1) == [(job,) for job in jobs]
    groups = flight_worker.fleets(jobs, 2)
    flown = [job for group in groups for job in group]
    assert len(flown) == len(jobs) and set(flown) == set(jobs)
    assert all(len({(j.model, j.seed, j.level) for j in group}) == 1 for group in groups)
    assert [len(group) for group in groups] == [2, 2, 2, 1, 1, 1] * 2
    firsts = [jobs.index(group[0]) for group in groups]
    assert firsts == sorted(firsts)


def test_failure_auroc_on_constructed_flights():
    rising = flight_rows(["crash", "time_limit"], rise_s=0.5)
    # the score rises in the last 0.5 s of every flight, the window is the last 1 s of failures
    expected = brute_force(rising, window_s=1.0)
    got = closed_loop.failure_aurocs(rising, window_s=1.0)
    assert got["failure_auroc_total"] == pytest.approx(expected)
    assert 0.5 < got["failure_auroc_total"] < 1.0
    only_crash = flight_rows(["crash"], rise_s=1.0)
    assert closed_loop.failure_aurocs(only_crash, 1.0)["failure_auroc_epistemic"] == 1.0
    assert closed_loop.failure_aurocs(flight_rows(["finished", "time_limit"]), 1.0) == {}


def brute_force(rows, window_s):
    pos, neg = [], []
    for r in rows:
        t, s = r.series["time"], r.series["pred_std_total"]
        for ti, si in zip(t, s):
            late = r.flight.ending == "crash" and ti >= t[-1] - window_s
            (pos if late else neg).append(si)
    pairs = [(p > n) + 0.5 * (p == n) for p in pos for n in neg]
    return sum(pairs) / len(pairs)


def test_expert_flies_every_level(smoke_eval):
    for level in range(3):
        assert smoke_eval["summary"][("expert", level)].gates.mean == 8.0


@pytest.mark.parametrize(
    "override,match",
    [
        ("eval.samples=0", "eval.samples must be at least 1"),
        ("eval.fleet=0", "eval.fleet must be at least 1"),
        ("eval.models=[BC,wizard]", "unknown eval.models"),
        ("eval.levels=[[1.0]]", "pairs of numbers, got \\[1.0\\]"),
        ("eval.levels=[[1.0,-2.0]]", "non-negative"),
        ("eval.members=9", "eval.members must be in 1..5"),
        ("eval.failure_window_s=0", "must be positive"),
        ("track.laps=0", "track.laps must be at least 1"),
        ("track.num_gates=1", "at least 2 gates"),
        ("track.gate.opening=0", "must be positive"),
    ],
)
def test_bad_input_before_any_flight(override, match, mlflow_store):
    with pytest.raises(ConfigError, match=match):
        evaluate.main(["scale=smoke", override])
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def test_policies_fly_only_with_the_cm_vae_whose_latent_they_were_trained_on(smoke_models):
    """A head trained on one CM-VAE's z flown with another encoder would act on numbers it
    never saw: the lookup takes the encoder's own heads, an explicit mismatch is refused."""
    cfg = load_config(smoke_models["overrides"])
    trained_on, bc_run = smoke_models["vae_run"], smoke_models["policy_runs"]["bc"]
    other = "0" * 32
    with tracking_uri(smoke_models["uri"]):
        found, _ = store.load_policy_payload(cfg, "bc", LATENT, vae_run_id=trained_on)
        # the latest BC on this encoder (other tests of the suite train more of them)
        assert mlflow.get_run(found).data.params["lineage.vae_run_id"] == trained_on
        with pytest.raises(StageInputError, match=f"the latent of train-vae run {trained_on},"):
            store.load_policy_payload(cfg, "bc", LATENT, bc_run, vae_run_id=other)
        with pytest.raises(StageInputError, match="no finished train-ensemble run"):
            store.load_policy_payload(cfg, "bc", LATENT, vae_run_id=other)


def test_fleets_of_two_fly_the_jobs_in_order_and_the_expert_as_alone(smoke_models):
    """The trained smoke ensemble and the expert on two tracks, fleets of 1 and of 2: the
    same jobs in the same order, the expert's flights identical; a learned
    flight in a fleet follows its lone flight (the batched encoder differs in the last
    float bits only) and carries its uncertainty series; each row records its own frames."""
    import torch

    from pipeline.config import as_dict

    models = "eval.models=[expert,BCE-UI5]"
    cfg = load_config([*smoke_models["overrides"], models])
    specs = closed_loop.model_specs(cfg)
    with tracking_uri(smoke_models["uri"]):
        encoder, heads, _ = closed_loop.load_trained(cfg, specs)
    jobs = flight_worker.make_jobs(list(cfg.eval.models), [[1.5, 2.5]], 2, 1, cfg.eval.seed)
    jobs = [replace(job, record=True) for job in jobs]  # DAgger's visited frames too
    flown, threads = {}, torch.get_num_threads()
    for size in (1, 2):
        plain = as_dict(load_config([*smoke_models["overrides"], models, f"eval.fleet={size}"]))
        try:  # one worker: inline, in this process
            flown[size] = list(closed_loop.run_jobs(plain, jobs, 1, encoder, heads, specs))
        finally:
            torch.set_num_threads(threads)
        assert not flight_worker._WORKER, "the inline pool left its worlds open"
    assert [r.job for r in flown[1]] == [r.job for r in flown[2]] == jobs
    for alone, together in zip(flown[1], flown[2]):
        a, b = alone.flight.positions, together.flight.positions
        if alone.job.model == "expert":
            assert np.array_equal(a, b)
        else:
            # the last-bit differences of the batched encoder grow with the policy's gain:
            # 1.5e-4 m after 20 steps on 7a77390's smoke ensemble; another flight is cm away
            np.testing.assert_allclose(a[:20], b[:20], atol=1e-3)
            assert together.series is not None and len(together.series["time"]) == len(b) - 1
        assert together.frames is not None and len(together.frames["images"]) == len(b) - 1
        assert np.allclose(together.frames["state"][:, :3], b[:-1])


def test_a_cautious_ensemble_acts_on_its_first_frame_as_the_rule_says_and_never_at_floor_one(
    smoke_models,
):
    """The smoke ensemble calibrated on its own validation frames (train-ensemble keeps them),
    flown beside BCE-UI5 on the same track and seeds: with a floor of 1 caution never acts
    (the same flight); slowed on most frames (quantile 0.05), its first command, from the same
    first frame and latent draws, is BCE-UI5's with vx, vy and the yaw rate scaled by one
    factor below 1 and the climb rate kept."""
    import torch

    from pipeline.config import as_dict
    from pipeline.models.predictive import SLOWED

    models = "eval.models=[BCE-UI5,BCE-UI5-cautious]"
    flown = {}
    for caution in ("policy.caution.floor=1.0", "policy.caution.quantile=0.05"):
        cfg = load_config([*smoke_models["overrides"], models, caution])
        specs = closed_loop.model_specs(cfg)
        with tracking_uri(smoke_models["uri"]):
            encoder, heads, _ = closed_loop.load_trained(cfg, specs)
        jobs = flight_worker.make_jobs(list(cfg.eval.models), [[0.0, 0.0]], 1, 1, cfg.eval.seed)
        threads = torch.get_num_threads()
        try:
            flown[caution] = {
                r.job.model: r.flight
                for r in closed_loop.run_jobs(as_dict(cfg), jobs, 1, encoder, heads, specs)
            }
        finally:
            torch.set_num_threads(threads)
    at_one = flown["policy.caution.floor=1.0"]
    assert np.array_equal(at_one["BCE-UI5"].positions, at_one["BCE-UI5-cautious"].positions)
    slowed = flown["policy.caution.quantile=0.05"]
    first, plain = slowed["BCE-UI5-cautious"].commands[0], slowed["BCE-UI5"].commands[0]
    ratios = first[list(SLOWED)] / plain[list(SLOWED)]
    assert 0.5 <= ratios[0] < 1.0
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-5)
    assert first[2] == pytest.approx(plain[2], rel=1e-6)
    assert not np.array_equal(slowed["BCE-UI5"].positions, slowed["BCE-UI5-cautious"].positions)


def test_a_cautious_model_refuses_an_ensemble_trained_without_validation_frames(
    smoke_models, monkeypatch
):
    cfg = load_config([*smoke_models["overrides"], "eval.models=[BCE-UI5-cautious]"])
    real = closed_loop.load_policy_payload

    def old_payload(*args, **kwargs):
        run_id, payload = real(*args, **kwargs)
        return run_id, {k: v for k, v in payload.items() if k != "validation_inputs"}

    monkeypatch.setattr(closed_loop, "load_policy_payload", old_payload)
    with tracking_uri(smoke_models["uri"]), pytest.raises(StageInputError, match="predates"):
        closed_loop.load_trained(cfg, closed_loop.model_specs(cfg))


@pytest.mark.parametrize(
    ("trained", "flown"),
    [({"bc_latent": "mean"}, "mean"), ({"bc_latent": "sample"}, "mc"), ({}, "mc")],
)
def test_a_bc_flies_on_the_latent_it_trained_on_whatever_the_run_says(trained, flown):
    """The trained payload's policy.bc_latent decides; a payload from before the option existed
    flies on one sample. The run's own config says the opposite of the first case."""
    import torch

    from pipeline.config import as_dict, to_python
    from pipeline.models.cmvae import CMVAE
    from pipeline.models.policies import bc_mlp

    cfg = load_config(["scale=smoke", "eval.models=[BC]"])
    plain = as_dict(cfg)
    policy = {**to_python(cfg.policy), "hidden": [8]}
    del policy["bc_latent"]
    vae = to_python(cfg.vae)
    encoder = {
        "vae": vae,
        "state_dict": CMVAE(
            vae["latent_dim"], "light", "unconstrained", vae["decode_attitude"]
        ).state_dict(),
    }
    head = {
        "kind": "bc",
        "policy": {**policy, **trained},
        "latent_dim": vae["latent_dim"],
        "commands_range": {"low": [-1, -3, -3, -1], "high": [7, 3, 3, 1]},
        "state_dict": bc_mlp(vae["latent_dim"], [8], 4).state_dict(),
    }
    torch.manual_seed(0)
    flight_worker.init_worker(
        plain, encoder, {("bc", LATENT, 0): head}, closed_loop.model_specs(cfg)
    )
    try:
        assert flight_worker._WORKER["policies"][("BC", 0)][0].propagation == flown
    finally:
        flight_worker.close_worker()


def test_table1_takes_the_papers_value_of_each_level_not_of_its_position(cfg):
    """An eval over (1.5,2.5) alone sits beside the paper's (1.5,2.5) column; a level the
    paper did not fly gets none."""
    from pipeline import stats
    from pipeline.config import to_python

    levels = [[1.5, 2.5], [0.5, 0.5]]
    gates = SimpleNamespace(gates=stats.Interval(30.0, 28.0, 32.0))
    summary = {("BCE-UI5", 0): gates, ("BCE-UI5", 1): gates}
    paper = to_python(cfg.eval.paper_table)
    (row,) = closed_loop.table_rows(
        summary, ["BCE-UI5"], levels, paper, to_python(cfg.eval.paper_levels)
    )
    assert row.paper == (paper["BCE-UI5"][2], None) == (17, None)
    assert row.markdown()["paper (0.5,0.5)"] == "-"


def test_a_paper_table_row_of_the_wrong_length_is_a_one_line_error():
    with pytest.raises(ConfigError, match="eval.paper_table.BC has 2 values for 3"):
        load_config(["scale=smoke", "eval.paper_table.BC=[32,12]"])
