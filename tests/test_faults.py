"""Fault injection: each stage stopped by SIGTERM or SIGKILL at seeded points, then run again.

After every stop: a SIGTERM exits 128 + 15 and leaves its run KILLED; a SIGKILL's run is marked
KILLED by the rerun; no process the stage started is left after the rerun; no `.tmp` file
stays; the rerun finishes with the outputs of an uninterrupted run (dataset content hashes,
training metrics, flights). Real stages at smoke scale, each stopped in a subprocess;
`pytest -m faults` runs only these.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import numpy as np
import psutil
import pytest
from mlflow.tracking import MlflowClient

from pipeline import tracking
from pipeline.config import PROJECT_ROOT
from pipeline.data.schema import verify
from pipeline.seeding import derive_seed
from pipeline.stages import collect, train_ensemble, train_vae
from pipeline.stages import eval as evaluate
from tests.conftest import copy_store, tracking_uri

pytestmark = pytest.mark.faults

# Stop points per stage: 2 in `make test` (a SIGTERM and a SIGKILL, each at a drawn moment),
# 5 in `make test-faults`; the schedule's first points are the same whatever the count.
POINTS = int(os.environ.get("FAULT_POINTS", "2"))
if POINTS < 2:
    raise ValueError(f"FAULT_POINTS={POINTS}: give at least 2 (a SIGTERM and a SIGKILL per stage)")
SIGNALS = (signal.SIGTERM, signal.SIGKILL)
SMALL_COLLECT = [
    "collect.perception.images=60",
    "collect.policy.images=60",
    "collect.heldout.images=30",
    "collect.heldout.levels=[[1.0,2.0]]",  # one held-out set: its phase, at a third of the cost
]
VAE = ["vae.epochs=3"]
EVAL = [  # stopped with its pool of workers running (the pool must end with the stage)
    "eval.models=[BC,BCE-UI5]",
    "eval.levels=[[0,0],[1,2]]",
    "eval.workers=2",
]
# How long a stopped stage's processes may outlive its rerun: torch's DataLoader workers look
# for their parent every 5 s, ours (pipeline.executor) every 0.2 s from their init on.
LINGER_S = 15
TALLY: dict[str, dict[str, int]] = {}


@pytest.fixture(scope="module", autouse=True)
def report_tally():
    """After the module: what it did per stage (stops tried, landed, recovered, equal outputs)."""
    yield
    out = PROJECT_ROOT / "reports" / "faults.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(TALLY, indent=2))
    for stage, counts in TALLY.items():
        print(f"faults {stage}: {counts}")


def schedule(stage: str, span_s: float) -> list[tuple[signal.Signals, float]]:
    """POINTS (signal, delay after the run opens) pairs, drawn from a seed named by the stage;
    delays span the first 60% of the time an uninterrupted run of the stage stays open (its
    last seconds are writing results, where a stop rarely lands before the process exits)."""
    rng = np.random.default_rng(derive_seed(2026, stage))
    return [
        (
            SIGNALS[i % 2] if i < 2 else SIGNALS[int(rng.integers(2))],
            float(rng.uniform(0, 0.6 * span_s)),
        )
        for i in range(POINTS)
    ]


def runs(uri: str, stage: str) -> list:
    client = tracking.open_store(uri)  # polled while the stage may still be creating it
    experiment = client.get_experiment_by_name("drone-racing")
    if experiment is None:
        return []
    return client.search_runs(
        [experiment.experiment_id],
        f"tags.stage = '{stage}'",
        order_by=["attributes.start_time DESC"],
    )


@dataclasses.dataclass(frozen=True)
class Stop:
    run_id: str | None  # None: the stage opened no run
    status: int  # its exit status
    landed: bool  # the signal was sent before the stage ended
    processes: list[psutil.Process]  # what it had started then (workers, resource tracker)


def stop_at(stage: str, overrides: list[str], uri: str, signum, delay: float, log: Path) -> Stop:
    """Start `python -m pipeline.stages.<stage>`, send `signum` `delay` s after its run opens
    (the store is a copy made beforehand: no stop could land in its creation anyway)."""
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    module = {"train-vae": "train_vae", "train-ensemble": "train_ensemble"}.get(stage, stage)
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", f"pipeline.stages.{module}", *overrides],
            cwd=PROJECT_ROOT,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 120
        run_id = None
        while run_id is None and proc.poll() is None and time.monotonic() < deadline:
            open_runs = [r for r in runs(uri, stage) if r.info.status == "RUNNING"]
            run_id = open_runs[0].info.run_id if open_runs else None
            time.sleep(0.1)
        time.sleep(delay)
        landed = proc.poll() is None
        started = []
        if landed:
            with contextlib.suppress(psutil.NoSuchProcess):
                started = psutil.Process(proc.pid).children(recursive=True)
            proc.send_signal(signum)
        status = proc.wait(timeout=120)
    return Stop(run_id, status, landed, started)


def check_stopped(stage: str, uri: str, stop: Stop, signum, log: Path) -> None:
    run_id, status, landed = stop.run_id, stop.status, stop.landed
    tally = TALLY.setdefault(
        stage, {"stops": 0, "landed": 0, "after_work": 0, "recovered": 0, "equal": 0}
    )
    tally["stops"] += 1
    # A stage that never opened its run was not stopped at all (a wrong module path once
    # made every stop land on a process that had already failed): that is a failure.
    assert run_id is not None, f"{stage} opened no MLflow run: {log.read_text()[-2000:]}"
    state = MlflowClient(uri).get_run(run_id).info.status
    if not landed or state == "FINISHED":  # the stage's work was done (Python restores the
        tally["after_work"] += 1  # default handler while the interpreter shuts down)
        return
    tally["landed"] += 1
    text = log.read_text()
    seen = f"{signum.name}: exit {status}, run {state}; the log ends: {text[-2000:]}"
    if signum == signal.SIGTERM:
        assert status == 128 + signal.SIGTERM, seen
        assert "stopped by SIGTERM" in text and "Traceback" not in text, seen
        if "cleanup did not end" in text:  # past interrupts.UNWIND_DEADLINE_S: as a SIGKILL
            tally["past_deadline"] = tally.get("past_deadline", 0) + 1
            assert state == "RUNNING", seen
        else:
            assert state == "KILLED", seen
    else:
        assert status == -signal.SIGKILL, seen
        assert state == "RUNNING", seen  # nothing closed it; the rerun marks it KILLED


def check_recovered(stage: str, uri: str, stop: Stop, folder: Path, equal: bool, detail="") -> None:
    """After the rerun: no process of the stopped stage is left (checked here, not before the
    rerun, where it would wait on CPython's resource tracker, which outlives a stage by about
    1.7 s), the stopped run is not RUNNING, no .tmp stays, outputs equal."""
    _, alive = psutil.wait_procs(stop.processes, timeout=LINGER_S)
    for process in alive:
        process.kill()
    assert not alive, f"processes of the stopped {stage} outlived its rerun: {alive}"
    assert stop.run_id is not None
    assert MlflowClient(uri).get_run(stop.run_id).info.status in ("KILLED", "FINISHED")
    assert not [p for p in folder.rglob("*.tmp")], list(folder.rglob("*.tmp"))
    assert not [r for r in runs(uri, stage) if r.info.status == "RUNNING"]
    TALLY[stage]["recovered"] += 1
    assert equal, detail
    TALLY[stage]["equal"] += 1


def open_seconds(uri: str, stage: str, run_ids=None) -> float:
    """From the first run of `stage` (or of `run_ids`) opening to the last one closing: the
    window a stop can hit."""
    done = [r for r in runs(uri, stage) if run_ids is None or r.info.run_id in run_ids]
    return (max(r.info.end_time for r in done) - min(r.info.start_time for r in done)) / 1000


def finished(uri: str, stage: str):
    done = [r for r in runs(uri, stage) if r.info.status == "FINISHED"]
    assert done, f"no finished {stage} run"
    return done


def metrics_of(run) -> dict[str, float]:
    return {k: v for k, v in run.data.metrics.items() if "val" in k and "seconds" not in k}


def same_metrics(a: dict[str, float], b: dict[str, float]) -> bool:
    return a.keys() == b.keys() and all(np.isclose(a[k], b[k], rtol=1e-3, atol=1e-5) for k in a)


@pytest.fixture(scope="module")
def reference_collect(tmp_path_factory, empty_store):
    folder = tmp_path_factory.mktemp("collect-reference")
    uri = copy_store(folder, empty_store)
    with tracking_uri(uri):
        paths = collect.main(["scale=smoke", f"paths.datasets={folder / 'data'}", *SMALL_COLLECT])
    return {name: verify(path) for name, path in paths.items()}, open_seconds(uri, "collect")


@pytest.mark.parametrize("point", range(POINTS))
def test_collect_stopped_and_rerun(point, reference_collect, empty_store, tmp_path):
    hashes, seconds = reference_collect
    signum, delay = schedule("collect", seconds)[point]
    uri, data = copy_store(tmp_path, empty_store), tmp_path / "data"
    overrides = ["scale=smoke", f"paths.datasets={data}", "collect.workers=2", *SMALL_COLLECT]
    stop = stop_at("collect", overrides, uri, signum, delay, tmp_path / "log")
    check_stopped("collect", uri, stop, signum, tmp_path / "log")
    with tracking_uri(uri):
        paths = collect.main(overrides)
    rerun = {name: verify(path) for name, path in paths.items()}
    check_recovered("collect", uri, stop, tmp_path, rerun == hashes)


@pytest.fixture(scope="module")
def reference_vae(smoke_data, tmp_path_factory, empty_store):
    uri = copy_store(tmp_path_factory.mktemp("vae-reference"), empty_store)
    with tracking_uri(uri):
        run_id = train_vae.main([*smoke_data["overrides"], *VAE])
    return metrics_of(MlflowClient(uri).get_run(run_id)), open_seconds(uri, "train-vae")


@pytest.mark.parametrize("point", range(POINTS))
def test_train_vae_stopped_and_resumed(point, smoke_data, reference_vae, empty_store, tmp_path):
    reference, seconds = reference_vae
    signum, delay = schedule("train-vae", seconds)[point]
    uri, overrides = copy_store(tmp_path, empty_store), [*smoke_data["overrides"], *VAE]
    stop = stop_at("train-vae", overrides, uri, signum, delay, tmp_path / "log")
    check_stopped("train-vae", uri, stop, signum, tmp_path / "log")
    with tracking_uri(uri):
        train_vae.main(overrides)
    done = metrics_of(finished(uri, "train-vae")[0])
    detail = {k: (done.get(k), reference.get(k)) for k in done.keys() | reference.keys()}
    check_recovered("train-vae", uri, stop, tmp_path, same_metrics(done, reference), detail)


def policy_store(smoke_models, folder: Path) -> str:
    """The smoke store (its CM-VAE) without its policy runs, so training starts again."""
    uri = copy_store(folder, smoke_models["uri"])
    client = MlflowClient(uri)
    for run in runs(uri, "train-ensemble"):
        client.delete_run(run.info.run_id)
    return uri


@pytest.fixture(scope="module")
def reference_policies(smoke_models):
    client = MlflowClient(smoke_models["uri"])
    metrics = {k: metrics_of(client.get_run(i)) for k, i in smoke_models["policy_runs"].items()}
    ids = set(smoke_models["policy_runs"].values())
    return metrics, open_seconds(smoke_models["uri"], "train-ensemble", ids)


@pytest.mark.parametrize("point", range(POINTS))
def test_train_ensemble_stopped_and_resumed(point, smoke_models, reference_policies, tmp_path):
    reference, seconds = reference_policies
    signum, delay = schedule("train-ensemble", seconds)[point]
    uri, overrides = policy_store(smoke_models, tmp_path), smoke_models["overrides"]
    log = tmp_path / "log"
    stop = stop_at("train-ensemble", overrides, uri, signum, delay, log)
    check_stopped("train-ensemble", uri, stop, signum, log)
    with tracking_uri(uri):
        ids = train_ensemble.main(overrides)
    client = MlflowClient(uri)
    equal = all(same_metrics(metrics_of(client.get_run(ids[k])), reference[k]) for k in reference)
    check_recovered("train-ensemble", uri, stop, tmp_path, equal)


def flights(uri: str, run_id: str) -> list[tuple]:
    with tracking_uri(uri):
        mlflow.set_tracking_uri(uri)
        text = mlflow.artifacts.load_text(f"runs:/{run_id}/flights.csv")
    rows = csv.DictReader(io.StringIO(text))
    return sorted(
        (r["model"], r["level"], r["track"], r["gates_passed"], r["ending"]) for r in rows
    )


@pytest.fixture(scope="module")
def reference_eval(smoke_models, tmp_path_factory):
    uri = copy_store(tmp_path_factory.mktemp("eval-reference"), smoke_models["uri"])
    with tracking_uri(uri):
        result = evaluate.main([*smoke_models["overrides"], *EVAL])
    return flights(uri, result.run_id), open_seconds(uri, "eval", {result.run_id})


@pytest.mark.parametrize("point", range(POINTS))
def test_eval_stopped_and_rerun(point, smoke_models, reference_eval, tmp_path):
    reference, seconds = reference_eval
    signum, delay = schedule("eval", seconds)[point]
    uri, overrides = (
        copy_store(tmp_path, smoke_models["uri"]),
        [*smoke_models["overrides"], *EVAL],
    )
    stop = stop_at("eval", overrides, uri, signum, delay, tmp_path / "log")
    check_stopped("eval", uri, stop, signum, tmp_path / "log")
    with tracking_uri(uri):  # the rerun inline: the same flights as the reference's pool,
        result = evaluate.main([*overrides, "eval.workers=1"])  # at half its cost
    check_recovered("eval", uri, stop, tmp_path, flights(uri, result.run_id) == reference)
