"""`make report` at smoke scale: built from the real smoke store after eval and uncertainty."""

import base64
import csv
import io
import re
from pathlib import Path

import mlflow
import pytest

from pipeline.errors import StageInputError
from pipeline.stages import eval as evaluate
from pipeline.stages import figures, report, sweep, uncertainty
from tests.conftest import tracking_uri


@pytest.fixture(scope="module")
def built(smoke_models, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    overrides = [*smoke_models["overrides"], f"report.path={out}"]
    with tracking_uri(smoke_models["uri"]):
        evaluate.main([*overrides, "eval.models=[expert,BC,BCE-UI5]"])
        sweep.main(
            [
                "--param",
                "policy.action=mean,mode",
                *overrides,
                "eval.models=[BCE-UI5]",
                "eval.levels=[[1.5,2.5]]",  # the swept table needs one level
            ]
        )
        uncertainty.main([*overrides, "uncertainty.propagations=[mc,mean]"])
        path = report.main(overrides)
    return {**smoke_models, "path": path, "html": path.read_text()}


def test_report_holds_every_section_with_embedded_figures(built):
    page = built["html"]
    assert built["path"].exists() and not built["path"].with_name("report.html.tmp").exists()
    for title in (
        "Why the learned policies failed on the noisy tracks, and what fixed it",
        "the paper&#x27;s Table 1",
        "Uncertainty along the flights",
        "Swept: policy.action",
        "Quality of the predictive uncertainty",
        "train-ensemble: ensemble",
        "Benchmarks",
        "Perception on the held-out flight frames",
    ):
        assert title in page, title
    assert "<td>BCE-UI5</td>" in page and "paper (1.5,2.5)" in page
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    # gates, trajectories, timeline, sweep, reliability, ROC
    assert len(images) >= 6
    assert all(base64.b64decode(data)[:4] == b"\x89PNG" for data in images)
    assert 'src="http' not in page and "<script" not in page  # self-contained, static


def test_the_perception_table_holds_the_train_vae_run_s_errors(built):
    """Per frame and tracked, per level and picture subset, as train-vae logged them."""
    metrics = mlflow.MlflowClient(built["uri"]).get_run(built["vae_run"]).data.metrics
    table = built["html"].split("Perception on the held-out flight frames")[1].split("</table>")[0]
    rows = [re.findall(r"<td>([^<]*)</td>", row) for row in table.split("<tr>")[2:]]
    tracked = [r for r in rows if r[0] == "heldout-1-2" and r[1] == "all" and r[3] == "tracked"]
    assert len(tracked) == 1
    fields = ("r", "theta", "psi", "phi")
    logged = [f"{metrics[f'heldout-1-2_tracked_gate_mae_{f}']:.2f}" for f in fields]
    assert tracked[0][4:] == logged
    assert rows[-1] == ["goal", "all", "", "", "0.4", "2.5", "2.5", "6"]
    assert {r[0] for r in rows[:-1]} == {"heldout-1-2", "heldout-1.5-2.5"}


def test_report_is_a_report_run_artifact(built):
    mlflow.set_tracking_uri(built["uri"])
    runs = mlflow.search_runs(
        experiment_names=["drone-racing"],
        filter_string=f"tags.stage = 'report' and params.`report.path` = '{built['path']}'",
        output_format="list",
    )
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    text = mlflow.artifacts.load_text(f"runs:/{runs[0].info.run_id}/report.html")
    assert text == built["html"]


def test_no_eval_run_names_make_eval(mlflow_store, tmp_path):
    with pytest.raises(StageInputError, match="run `make eval SCALE=smoke`"):
        report.main(["scale=smoke", f"report.path={tmp_path / 'r.html'}"])
    assert not (tmp_path / "r.html").exists()


def test_a_missing_account_is_a_one_line_error_before_any_lookup(tmp_path):
    with pytest.raises(StageInputError, match="report.account: no file"):
        report.main(["scale=smoke", f"report.account={tmp_path / 'none.md'}"])


NUMERIC = re.compile(r"^(gates_(mean|ci_low|ci_high).*|mean|ci_low|ci_high|p_value|crash_rate)$")


def test_every_csv_the_pipeline_logged_parses_with_numeric_columns(built):
    """table1, comparisons, flights, sweep_summary, uncertainty: every row as wide as its
    header, interval columns numbers (not "30.5 ± 2.9" strings)."""
    mlflow.set_tracking_uri(built["uri"])
    client = mlflow.MlflowClient()
    seen = set()
    for run in mlflow.search_runs(experiment_names=["drone-racing"], output_format="list"):
        for item in client.list_artifacts(run.info.run_id):
            if not item.path.endswith(".csv"):
                continue
            text = mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/{item.path}")
            header, *rows = list(csv.reader(io.StringIO(text)))
            assert rows and all(len(row) == len(header) for row in rows), item.path
            for column, cells in zip(header, zip(*rows)):
                if NUMERIC.match(column):
                    assert all(cell == "" or float(cell) == float(cell) for cell in cells)
            seen.add(item.path)
    assert {"table1.csv", "flights.csv", "sweep_summary.csv", "uncertainty.csv"} <= seen


def test_figures_come_from_the_latest_runs(built, tmp_path):
    with tracking_uri(built["uri"]):
        written = figures.main([*built["overrides"], f"report.figures={tmp_path / 'docs'}"])
    names = sorted(Path(path).name for path in written)
    assert names == sorted(name for name, *_ in figures.FIGURES)
    assert all(Path(path).read_bytes()[:4] == b"\x89PNG" for path in written)
    assert not list((tmp_path / "docs").glob(".*.tmp"))


def test_figures_copy_what_is_found_and_leave_the_rest(mlflow_store, tmp_path, capsys):
    """A store with a train-vae run alone (the README's pictures after `make train-vae`, or
    after studies without `make eval`): its picture is replaced, the others stay as they were
    and each is named with the make target that draws it."""
    from pipeline import tracking
    from pipeline.config import load_config

    drawn = tmp_path / "figures" / "reconstructions.png"
    drawn.parent.mkdir()
    drawn.write_bytes(b"\x89PNG new")
    with tracking.stage_run(load_config(["scale=smoke"]), "train-vae"):
        mlflow.log_artifact(str(drawn), "figures")
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "reliability.png").write_bytes(b"\x89PNG old")
    written = figures.main(["scale=smoke", f"report.figures={docs}"])
    assert written == [str(docs / "reconstructions.png")]
    assert (docs / "reconstructions.png").read_bytes() == b"\x89PNG new"
    assert (docs / "reliability.png").read_bytes() == b"\x89PNG old"
    assert sorted(path.name for path in docs.iterdir()) == [
        "reconstructions.png",
        "reliability.png",
    ]
    left = [line for line in capsys.readouterr().out.splitlines() if "left as it was" in line]
    assert len(left) == len(figures.FIGURES) - 1
    assert any("reliability.png" in line and "`make eval SCALE=smoke`" in line for line in left)


def test_figures_without_runs_name_the_make_target(mlflow_store, tmp_path):
    with pytest.raises(StageInputError, match="run `make train-vae SCALE=smoke`"):
        figures.main(["scale=smoke", f"report.figures={tmp_path / 'docs'}"])
    assert not list((tmp_path / "docs").glob("*.png"))
