"""`make report`: one self-contained HTML page of a scale's latest results, from MLflow.

At the top, the written account of why the policies failed and what fixed it
(`report.account`, a Markdown file). Everything else comes from the store (no
recomputation): the latest top-level eval run (Table 1
beside the paper's, trajectories, uncertainty along the flights), the latest study of the
paper's models, of the oracle ladder and of the cautious ensemble, the latest sweep per swept
key (samples, members, propagation, action rule, ...), the latest uncertainty run
(calibration and OoD figures), the training runs' final metrics and the latest benchmark
table. Figures are embedded as base64 PNG, so the file can be mailed or archived alone.
The page goes to report.path and is logged as an artifact of a `stage=report` run.

Usage: python -m pipeline.stages.report [scale=smoke]
"""

from __future__ import annotations

import base64
import datetime
import html
import os
import tempfile
from pathlib import Path

import mlflow
from mlflow.entities import Run
from omegaconf import DictConfig

from pipeline import cli, tables, tracking
from pipeline.config import ensure_writable_dir, load_config, project_path, to_python
from pipeline.data.schema import heldout_name
from pipeline.errors import StageInputError
from pipeline.models.predictive import STUDY_KINDS, study_kinds
from pipeline.models.vae_module import PICTURE_SUBSETS, logged_flight_errors
from pipeline.sim.geometry import GATE_POSE_FIELDS

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eee; } td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.4em 0; }
.note { color: #666; font-size: 0.85em; }
"""


def children(run: Run) -> list[Run]:
    return mlflow.search_runs(
        [run.info.experiment_id],
        filter_string=f"tags.mlflow.parentRunId = '{run.info.run_id}'",
        order_by=["attributes.start_time ASC"],
        output_format="list",
    )


class Page:
    """Collects HTML parts; artifacts are read from the store into a scratch directory."""

    def __init__(self, scratch: Path):
        self.parts: list[str] = []
        self.scratch = scratch

    def add(self, text: str) -> None:
        self.parts.append(text)

    def heading(self, text: str, level: int = 2) -> None:
        self.add(f"<h{level}>{html.escape(text)}</h{level}>")

    def note(self, text: str) -> None:
        self.add(f'<p class="note">{html.escape(text)}</p>')

    def artifact(self, run: Run, path: str) -> Path | None:
        names = {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id)}
        folder = path.rsplit("/", 1)[0] if "/" in path else None
        if folder:
            names |= {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id, folder)}
        if path not in names:
            return None
        return Path(
            mlflow.artifacts.download_artifacts(
                run_id=run.info.run_id, artifact_path=path, dst_path=str(self.scratch)
            )
        )

    def figure(self, run: Run, path: str, caption: str) -> None:
        local = self.artifact(run, path)
        if local is None:
            self.note(f"(figure {path} not in run {run.info.run_id})")
            return
        data = base64.b64encode(local.read_bytes()).decode()
        self.add(
            f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption class=note>{html.escape(caption)}</figcaption></figure>"
        )

    def csv_table(self, run: Run, path: str) -> None:
        """A CSV artifact of the run, intervals joined for reading (`tables.intervals_joined`)."""
        local = self.artifact(run, path)
        if local is None:
            self.note(f"(table {path} not in run {run.info.run_id})")
            return
        self.table(*tables.intervals_joined(*tables.read_csv(local)))

    def table(self, header: list[str], rows: list[list[str]]) -> None:
        self.add(html_table(header, rows))

    def metrics_table(self, run: Run) -> None:
        metrics = sorted(run.data.metrics.items())
        self.table(["metric", "value"], [[k, f"{v:.4g}"] for k, v in metrics])

    def render(self, title: str) -> str:
        body = "\n".join(self.parts)
        return (
            f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{STYLE}</style></head><body>{body}</body></html>\n"
        )


def html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def latest_or_note(page: Page, cfg: DictConfig, stage: str, missing: str) -> Run | None:
    """The latest top-level finished run of `stage`, or None after noting `missing` (which
    says what command produces it)."""
    runs = tracking.top_level_runs(cfg, stage, limit=1)
    if not runs:
        page.note(missing)
        return None
    return runs[0]


def run_label(run: Run) -> str:
    started = datetime.datetime.fromtimestamp(run.info.start_time / 1000, datetime.UTC)
    commit = run.data.tags.get("git_commit", "unknown")[:12]
    return f"run {run.info.run_id} ({started:%Y-%m-%d %H:%M} UTC, commit {commit})"


def section_account(page: Page, account: Path) -> None:
    """The account of why the policies failed and what fixed it (`report.account`): written
    text, not read from runs, so it is shown as such; its first line is the heading and each
    blank-line separated block a paragraph."""
    title, *blocks = account.read_text().strip().split("\n\n")
    page.heading(title.lstrip("# "))
    page.note(f"Written account ({account.name}); the numbers behind it are the tables below.")
    for block in blocks:
        page.add(f"<p>{html.escape(' '.join(block.split()))}</p>")


def section_table1(page: Page, run: Run) -> None:
    page.heading("Closed loop: gates traversed of 32 (the paper's Table 1)")
    page.note(
        f"From eval {run_label(run)}. Ours: mean [95% bootstrap interval over tracks and "
        "training seeds]."
    )
    page.csv_table(run, "table1.csv")
    page.figure(run, "gates_by_level.png", "Gates by noise level, mean and 95% bootstrap CI")
    page.figure(run, "trajectories.png", "First track of every level, top-down")
    page.heading("Uncertainty along the flights", 3)
    page.figure(
        run,
        "uncertainty_timeline.png",
        "Uncertainty score (mean std over command components, normalised units) along the "
        "first flight per level; grey: gate passes, red cross: failure",
    )
    rows = []
    for child in children(run):
        m, p = child.data.metrics, child.data.params
        if p.get("model") == "expert":  # privileged state, no predictive distribution
            continue
        rows.append(
            [
                p.get("model", "?"),
                f"({p.get('radius_noise')}, {p.get('height_noise')})",
                *(
                    f"{m[k]:.2f}" if k in m else "-"
                    for k in (
                        "pred_std_total",
                        "pred_std_epistemic",
                        "pred_std_input",
                        "failure_auroc_total",
                        "failure_auroc_epistemic",
                        "failure_auroc_input",
                    )
                ),
            ]
        )
    page.note(
        "Mean predicted std per step (physical units, over components) and the AUROC of the "
        "score in the last eval.failure_window_s before each failure against all other steps "
        "(0.5 = no warning; '-' = no failure or a constant score)."
    )
    page.table(
        [
            "model",
            "level",
            "std total",
            "std epistemic",
            "std input",
            "failure AUROC total",
            "failure AUROC epistemic",
            "failure AUROC input",
        ],
        rows,
    )


def study_tables(page: Page, run: Run, what: str) -> None:
    params = run.data.params
    page.note(
        f"{what} from study {run_label(run)}: {params.get('policy_seeds', '?')} training seeds "
        f"(study.seeds={params.get('study.seeds', '?')}), {params.get('study.tracks', '?')} "
        f"tracks x {params.get('study.trials', '?')} trials per level, "
        f"policy.datasets={params.get('policy.datasets', '?')}; mean [95% two-way bootstrap "
        "interval over tracks and seeds]."
    )
    page.csv_table(run, "table1.csv")
    page.heading("Paired differences (same tracks and seeds; sign-flip permutation p)", 3)
    page.csv_table(run, "comparisons.csv")
    page.figure(run, "gates_by_level.png", "Gates by noise level, mean and 95% bootstrap CI")


def section_study(page: Page, cfg: DictConfig) -> None:
    """The latest `make study` of the paper's models (Table 1 over seeds and tracks, paired
    differences), the latest of the same models on camera + attitude, the latest study of
    the oracle ladder (where gates are lost) and the latest of the cautious ensemble."""
    latest = tracking.latest_by_kind(cfg, "study", STUDY_KINDS, study_kinds)
    sections = {
        "ranking": ("Study: Table 1 with several trainings and many tracks", "Table 1", "study"),
        "attitude": ("Study: Table 1 on camera + attitude", "Table 1 on attitude", "attitude"),
        "ladder": ("Study: the oracle ladder (where gates are lost)", "The ladder", "ladder"),
        "caution": (
            "Study: BCE-UI5 slowed where its members disagree (beyond the paper)",
            "The cautious ensemble",
            "cautious",
        ),
    }
    shown: dict[str, str] = {}
    for kind, (heading, what, target) in sections.items():
        page.heading(heading)
        run = latest[kind]
        if run is None:
            page.note(f"No such study at this scale yet: make {target}.")
        elif run.info.run_id in shown:
            page.note(f"These models flew in the study of {shown[run.info.run_id]} above.")
        else:
            study_tables(page, run, what)
            shown[run.info.run_id] = what


def section_sweeps(page: Page, cfg: DictConfig) -> None:
    page.heading("Sweeps (closed loop, mean [95% bootstrap CI])")
    latest: dict[str, Run] = {}
    for run in tracking.top_level_runs(cfg, "sweep"):
        latest.setdefault(run.data.tags.get("swept_keys", "?"), run)
    if not latest:
        page.note(
            "No sweep at this scale yet: python -m pipeline.sweep --param samples=1,3,5 "
            "(also policy.propagation=mc,unscented,mean and policy.action=mean,mode)."
        )
    for keys, run in latest.items():
        page.heading(f"Swept: {keys}", 3)
        page.note(f"From sweep {run_label(run)}; grid {run.data.params.get('sweep.grid', '?')}.")
        page.csv_table(run, "sweep_summary.csv")
        page.figure(run, "sweep_gates.png", f"Gates against {keys}")


def section_uncertainty(page: Page, cfg: DictConfig) -> None:
    page.heading("Quality of the predictive uncertainty (labelled frames)")
    missing = (
        "Not run at this scale yet: python -m pipeline.stages.uncertainty (part of make eval)."
    )
    run = latest_or_note(page, cfg, "uncertainty", missing)
    if run is None:
        return
    page.note(
        f"From uncertainty {run_label(run)}. Mean over command components, physical units; "
        "nominal = the policy set's validation episodes, heldout-RN-HN = expert flights on "
        "noisy tracks; AUROC separates nominal from that level's frames."
    )
    page.csv_table(run, "uncertainty.csv")
    page.figure(run, "reliability.png", "Reliability diagrams of the PIT (diagonal = calibrated)")
    page.figure(run, "ood_roc.png", "ROC of nominal vs noisy-track frames, per score")


def section_perception(page: Page, cfg: DictConfig) -> None:
    """The CM-VAE's held-out gate-pose errors, per frame and with the gate held across frames
    (`vae.tracker`), as one table instead of train-vae's ~130 metrics below."""
    page.heading("Perception on the held-out flight frames")
    run = latest_or_note(
        page, cfg, "train-vae", "No train-vae run at this scale yet: make train-vae."
    )
    if run is None:
        return
    page.note(
        f"From train-vae {run_label(run)}. Mean absolute error of the next-gate pose (r in m, "
        "angles in deg) on the labelled held-out flights, never trained on; tracked = the gate "
        "held across each flight's frames on odometry (vae.tracker), which no policy flies on."
    )
    frames = {"": "all", **PICTURE_SUBSETS}
    rows = []
    for rn, hn in to_python(cfg.collect.heldout.levels):
        name = heldout_name(rn, hn)
        for subset, share, source, errors in logged_flight_errors(run.data.metrics, name):
            how = "tracked" if source else "per frame"
            values = [f"{error:.2f}" for error in errors]
            rows.append([name, frames[subset], f"{share:.1%}", how, *values])
    goal = to_python(cfg.report.perception_goal)
    rows.append(["goal", "all", "", "", *[f"{goal[f]:g}" for f in GATE_POSE_FIELDS]])
    page.table(["set", "frames", "share", "estimate", *GATE_POSE_FIELDS], rows)


def section_training(page: Page, cfg: DictConfig) -> None:
    page.heading("Training (final metrics)")
    latest: dict[str, Run] = {}
    for stage in ("train-vae", "train-ensemble"):
        for run in tracking.top_level_runs(cfg, stage, limit=1000):
            latest.setdefault(f"{stage}: {run.data.tags.get('policy', 'cm-vae')}", run)
    if not latest:
        page.note("No training run at this scale yet: make train-vae train-ensemble.")
    for name, run in latest.items():
        page.heading(name, 3)
        page.note(run_label(run))
        page.metrics_table(run)


def section_bench(page: Page, cfg: DictConfig) -> None:
    page.heading("Benchmarks (make bench)")
    run = latest_or_note(page, cfg, "bench", "No benchmark run at this scale yet: make bench.")
    if run is None:
        return
    page.note(f"From bench {run_label(run)}; ratios of two variants in one run, medians.")
    if page.artifact(run, "bench.csv") is not None:
        page.csv_table(run, "bench.csv")
    else:  # a run from before bench.csv was logged
        page.metrics_table(run)


def main(overrides: list[str]) -> Path:
    """Build the report of a scale from its latest runs; returns the HTML path."""
    cfg = load_config(overrides)
    out = project_path(cfg.report.path)
    ensure_writable_dir(out.parent)
    account = project_path(cfg.report.account)
    if not account.is_file():
        raise StageInputError(
            f"report.account: no file {account}; give the Markdown account to show "
            "(default docs/account.md)"
        )
    evals = tracking.top_level_runs(cfg, "eval", limit=1)
    if not evals:
        raise StageInputError(
            f"no finished eval run at scale {cfg.scale.name!r}; "
            f"run `make eval SCALE={cfg.scale.name}`"
        )
    with tempfile.TemporaryDirectory() as tmp:
        page = Page(Path(tmp))
        title = f"Uncertainty-aware drone racing: results at scale {cfg.scale.name}"
        page.heading(title, 1)
        page.note(
            f"Built {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC from the MLflow "
            f"store {tracking.tracking_uri(cfg)}; every number below is read from a logged run."
        )
        section_account(page, account)
        section_table1(page, evals[0])
        section_study(page, cfg)
        section_sweeps(page, cfg)
        section_uncertainty(page, cfg)
        section_perception(page, cfg)
        section_training(page, cfg)
        section_bench(page, cfg)
        partial = out.with_name(out.name + ".tmp")
        partial.write_text(page.render(title))
        os.replace(partial, out)
    with tracking.stage_run(cfg, "report"):
        mlflow.log_param("report.source_eval_run_id", evals[0].info.run_id)
        mlflow.log_artifact(str(out))
    print(f"report: {out}")
    return out


if __name__ == "__main__":
    cli.run(main)
