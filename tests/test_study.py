"""`make study` at smoke scale: several policy seeds, paired comparisons, flights table."""

import csv
import re
from pathlib import Path

import mlflow
import pytest

from pipeline.config import ConfigError, load_config
from pipeline.stages import study
from tests.conftest import analysis_script, tracking_uri

MODELS = "eval.models=[expert,BC,BCE-UI1,BC-pose-vel]"
LEVELS = "eval.levels=[[0.0,0.0],[1.5,2.5]]"


@pytest.fixture(scope="module")
def smoke_study(smoke_models):
    overrides = [*smoke_models["overrides"], MODELS, LEVELS, "study.seeds=[0,1]", "study.tracks=2"]
    overrides.append("study.datasets=[policy]")  # smoke_models trained without make dagger
    with tracking_uri(smoke_models["uri"]):
        result = study.main(overrides)
    return {**smoke_models, "result": result}


def read_csv(run_id: str, name: str) -> list[list[str]]:
    text = mlflow.artifacts.load_text(f"runs:/{run_id}/{name}")
    return list(csv.reader(text.splitlines()))


def test_study_trains_each_seed_and_logs_a_study_run(smoke_study):
    mlflow.set_tracking_uri(smoke_study["uri"])
    run = mlflow.get_run(smoke_study["result"].run_id)
    assert run.info.status == "FINISHED" and run.data.tags["stage"] == "study"
    assert run.data.params["policy_seeds"] == "2"
    # seed 0 reuses the runs of make train-ensemble, seed 1 trained its own
    assert run.data.params["lineage.bc_run_id_seed0"] == smoke_study["policy_runs"]["bc"]
    assert run.data.params["lineage.bc_run_id_seed1"] != smoke_study["policy_runs"]["bc"]
    seed_of = mlflow.get_run(run.data.params["lineage.ensemble_run_id_seed1"]).data.params
    assert seed_of["policy.seed"] == "1"
    # 2 levels x 2 tracks: expert once, each learned model once per seed
    # the ladder head trained too, per seed, on its own inputs
    ladder = mlflow.get_run(run.data.params["lineage.bc_gate_pose_velocity_run_id_seed1"])
    assert ladder.data.tags["inputs"] == "gate_pose+velocity"
    assert ladder.data.params["policy.seed"] == "1"
    # 2 levels x 2 tracks: expert once, each learned model once per seed
    assert run.data.params["flights_total"] == str(2 * 2 * (1 + 3 * 2))


def test_study_cells_span_seeds_and_tracks(smoke_study):
    summary = smoke_study["result"].summary
    assert summary[("BC", 1)].gates_cells.shape == (2, 2)
    assert summary[("expert", 0)].gates_cells.shape == (1, 2)
    for entry in summary.values():
        assert entry.gates.low <= entry.gates.mean <= entry.gates.high


def test_study_tables_parse_with_numeric_columns(smoke_study):
    run_id = smoke_study["result"].run_id
    flights = read_csv(run_id, "flights.csv")
    header, rows = flights[0], flights[1:]
    assert len(rows) == 28 and all(len(r) == len(header) for r in rows)
    column = dict(zip(header, zip(*rows)))
    assert {"BC", "BCE-UI1", "BC-pose-vel", "expert"} == set(column["model"])
    assert all(0 <= int(g) <= 8 for g in column["gates_passed"])
    assert all(float(v) == float(v) for v in column["end_along_m"])
    table = read_csv(run_id, "table1.csv")
    assert all(len(r) == len(table[0]) for r in table)
    assert [r[0] for r in table[1:]] == ["expert", "BC", "BCE-UI1", "BC-pose-vel"]
    index = table[0].index("gates_mean (1.5,2.5)")
    assert all(0.0 <= float(r[index]) <= 8.0 for r in table[1:])
    comparisons = read_csv(run_id, "comparisons.csv")
    assert comparisons[0] == ["comparison", "level", "mean", "ci_low", "ci_high", "p_value"]
    assert {r[0] for r in comparisons[1:]} == {"BCE-UI1 - BC"}
    assert all(0.0 < float(r[5]) <= 1.0 for r in comparisons[1:])


def test_paired_studies_script_gives_the_studys_own_comparison(smoke_study, capsys):
    """docs/analysis/paired_studies.py pairs flights.csv rows of two runs; on one run with
    itself it must give that study's comparisons.csv (same cells, bootstrap and p-value)."""
    script = analysis_script("paired_studies")
    run_id = smoke_study["result"].run_id
    with tracking_uri(smoke_study["uri"]):
        script.main(run_id, "BCE-UI1", run_id, "BC")
        expected = {r[1]: r for r in read_csv(run_id, "comparisons.csv")[1:]}
    printed = re.findall(
        r"^(\(\S+\)): \S+ - \S+ = (\S+) \[(\S+), (\S+)\], p (\S+)",
        capsys.readouterr().out,
        re.MULTILINE,
    )
    assert {level for level, *_ in printed} == set(expected) == {"(0,0)", "(1.5,2.5)"}
    for level, *values in printed:
        mean, low, high, p = map(float, values)
        row = [float(v) for v in expected[level][2:]]
        assert [mean, low, high] == pytest.approx(row[:3], abs=0.006)
        assert p == pytest.approx(row[3], abs=1e-4)


def test_paired_studies_script_pools_runs_and_refuses_other_tracks(smoke_study, tmp_path, capsys):
    """`--pool` gives each run's own comparison, then the stacked cells; a run given twice (as
    its id and as a kept flights.csv) pools to the same mean, and a run on other tracks is a
    one-line error."""
    script = analysis_script("paired_studies")
    run_id = smoke_study["result"].run_id
    kept = tmp_path / "kept" / "flights.csv"
    kept.parent.mkdir()
    with tracking_uri(smoke_study["uri"]):
        kept.write_text(mlflow.artifacts.load_text(f"runs:/{run_id}/flights.csv"))
        expected = {
            r[1]: [float(v) for v in r[2:]] for r in read_csv(run_id, "comparisons.csv")[1:]
        }
        script.pooled("BCE-UI1", "BC", [run_id, str(kept)])
        printed = re.findall(
            r"^(\(\S+\)) (\S+): \S+ - \S+ = (\S+) \[(\S+), (\S+)\], p (\S+) \((\d+) cells\)",
            capsys.readouterr().out,
            re.MULTILINE,
        )
        assert [(level, name) for level, name, *_ in printed] == [
            (level, name) for level in sorted(expected) for name in (run_id[:8], "kept", "pooled")
        ]
        for level, name, mean, low, high, p, cells in printed:
            if name == "pooled":
                assert float(mean) == pytest.approx(expected[level][0], abs=0.006)
                assert int(cells) == 2 * 2 * 2  # two runs of 2 seeds x 2 tracks
            else:
                assert [float(mean), float(low), float(high)] == pytest.approx(
                    expected[level][:3], abs=0.006
                )
                assert float(p) == pytest.approx(expected[level][3], abs=1e-4)
        rows = list(csv.DictReader(kept.open()))
        for r in rows:
            if r["track"] == "0":
                r["track_seed"] = str(int(r["track_seed"]) + 1)
        other = tmp_path / "other" / "flights.csv"
        other.parent.mkdir()
        with other.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        with pytest.raises(SystemExit, match="flew other tracks than"):
            script.pooled("BCE-UI1", "BC", [str(kept), str(other)])


def test_same_flights_tells_a_rerun_from_another_model(tmp_path, capsys):
    """`--same` on a kept study: BC against itself is every flight; a copy with one end position
    moved by a millimetre loses that flight; BC against BCE-UI5 (which also passes every gate
    there, on other paths) is none."""
    script = analysis_script("paired_studies")
    kept = str(Path(__file__).parents[1] / "docs" / "study-runs" / "2b4380db" / "flights.csv")
    assert script.same_flights(kept, "BC", kept, "BC") == (180, 180)
    with open(kept) as file:
        rows = list(csv.DictReader(file))
    moved = next(r for r in rows if r["model"] == "BC")
    moved["end_lateral_m"] = f"{float(moved['end_lateral_m']) + 0.001:.3f}"
    copy = tmp_path / "flights.csv"
    with copy.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    assert script.same_flights(str(copy), "BC", kept, "BC") == (179, 180)
    assert script.same_flights(kept, "BCE-UI5", kept, "BC") == (0, 180)
    assert (
        "BC of 2b4380db = BC of 2b4380db: 180 of 180 flights identical" in capsys.readouterr().out
    )


@pytest.mark.parametrize(
    "override,match",
    [
        ("study.seeds=[]", "study.seeds must name at least one"),
        ("study.datasets=[]", "study.datasets"),
        ("study.seeds=[0,0]", r"study.seeds names a value twice: \[0, 0\]"),
        ("study.tracks=1", "at least 2"),
        ("study.trials=0", "at least 1"),
        ("eval.comparisons=[[BC,wizard]]", "eval.comparisons"),
        ("eval.models=[BC,wizard]", "unknown eval.models"),
    ],
)
def test_bad_study_input_before_any_work(override, match, mlflow_store):
    with pytest.raises(ConfigError, match=match):
        study.main(["scale=smoke", override])


def test_report_shows_the_latest_ranking_and_ladder_studies(smoke_study, tmp_path):
    """`make ladder` after `make study`: the report keeps the ranking study's Table 1 and adds
    the ladder study's, and `make figures` keeps the ranking study's pictures (the ladder flies
    no ensemble, so it has no uncertainty timeline); the smoke study flew both kinds, so alone
    it fills both sections."""
    from pipeline.stages import eval as evaluate
    from pipeline.stages import figures, report

    def sections(page: str) -> tuple[str, ...]:
        """(Table 1, Table 1 on attitude, ladder, cautious ensemble) sections of the report."""
        names = ("Table 1 with", "Table 1 on", "the ", "BCE-UI5 slowed")
        starts = [page.index(f"Study: {name}") for name in names]
        ends = [*starts[1:], page.index("<h2", starts[-1] + 1)]
        return tuple(page[a:b] for a, b in zip(starts, ends, strict=True))

    out = tmp_path / "report.html"
    overrides = [*smoke_study["overrides"], f"report.path={out}"]
    with tracking_uri(smoke_study["uri"]):  # the report needs an eval run: the cheapest one
        evaluate.main([*smoke_study["overrides"], "eval.models=[expert]", "eval.levels=[[0,0]]"])
        report.main(overrides)
        ranking, attitude, ladder, cautious = sections(out.read_text())
        assert smoke_study["result"].run_id in ranking
        assert "<td>BC-pose-vel</td>" in ranking and "<td>BCE-UI1 - BC</td>" in ranking
        assert "flew in the study of Table 1 above" in ladder
        assert "make attitude" in attitude  # no study flew the ensembles on attitude yet
        assert "make cautious" in cautious

        later = study.main(
            [
                *smoke_study["overrides"],
                "study=ladder",
                "eval.levels=[[1.5,2.5]]",  # the report's sections need one level, one seed
                "study.seeds=[0]",
                "study.tracks=2",
                "study.datasets=[policy]",
            ]
        )
        report.main(overrides)
        cfg = load_config(overrides)
        pictures = [
            figures.newest_with(cfg, where, artifact)
            for _, where, artifact, _ in figures.FIGURES
            if where == figures.TABLE1
        ]
    assert len(pictures) == 3
    # each of the three from the ranking study: none missing, none from the later ladder
    assert [run and run.info.run_id for run in pictures] == [smoke_study["result"].run_id] * 3
    ranking, attitude, ladder, _ = sections(out.read_text())
    assert smoke_study["result"].run_id in ranking and later.run_id not in ranking
    assert later.run_id in ladder
    for model in ("BC-pose", "BC-pose-vel", "BC-vel", "BC-pose-att", "BC-att"):
        assert f"<td>{model}</td>" in ladder
    assert "<td>BC-pose - BC</td>" in ladder and "<td>BC-att - BC</td>" in ladder
    assert "make attitude" in attitude  # the ladder's BC-att is a rung, not that study


def test_uncertainty_beyond_training_flies_the_studys_own_flights(smoke_study):
    """docs/analysis/uncertainty_beyond_training.py flies the study's BCE-UI1 flights again
    (it stops if any differs from flights.csv), classes every step, and gives the failure
    AUROCs the study logged for the same flights."""
    script = analysis_script("uncertainty_beyond_training")
    run_id = smoke_study["result"].run_id
    overrides = [*smoke_study["overrides"], LEVELS, "study.seeds=[0,1]", "study.tracks=2"]
    with tracking_uri(smoke_study["uri"]):
        found = script.main(run_id, "BCE-UI1", overrides)
        client = mlflow.MlflowClient(smoke_study["uri"])
        children = client.search_runs(
            [client.get_run(run_id).info.experiment_id],
            f"tags.`mlflow.parentRunId` = '{run_id}'",
        )
    assert set(found) == {"(0,0)", "(1.5,2.5)"}
    assert found["(0,0)"]["steps"]["beyond"] == 0 and found["(0,0)"]["steps"]["within"] > 0
    for child in children:
        name = child.data.tags["mlflow.runName"]
        if name.startswith("BCE-UI1 "):
            logged = {k: v for k, v in child.data.metrics.items() if k.startswith("failure_")}
            level = name.removeprefix("BCE-UI1 ")
            assert found[level]["failure_auroc"] == pytest.approx(logged, abs=1e-9)
