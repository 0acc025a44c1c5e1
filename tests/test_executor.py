"""executor=ray against executor=local: the same datasets and flights on one node or two, the
node of every unit recorded, and a killed Ray worker's flight flown again."""

from __future__ import annotations

import contextlib
import csv
import io
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import psutil
import pytest

from pipeline import closed_loop, executor, flight_worker
from pipeline.config import as_dict, load_config
from pipeline.data.schema import content_hash
from pipeline.stages import collect
from pipeline.stages import eval as evaluate
from tests.conftest import copy_store, tracking_uri

RAY = str(Path(sys.executable).parent / "ray")
ONE_LEVEL = "eval.levels=[[1.5,2.5]]"  # 5 flights at smoke scale: enough to spread over 2 nodes


def flights_csv(uri: str, run_id: str) -> list[dict[str, str]]:
    with tracking_uri(uri):
        mlflow.set_tracking_uri(uri)
        text = mlflow.artifacts.load_text(f"runs:/{run_id}/flights.csv")
    return list(csv.DictReader(io.StringIO(text)))


def without_node(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k != "node"} for r in rows]


def test_ray_collect_writes_the_local_datasets(smoke_data, tmp_path):
    """The smoke collection again on a local Ray instance: byte-identical content hashes."""
    with tracking_uri(smoke_data["uri"]):
        paths = collect.main(
            ["scale=smoke", f"paths.datasets={tmp_path}", "executor=ray", "collect.workers=2"]
        )
    assert {n: content_hash(p) for n, p in paths.items()} == {
        n: content_hash(p) for n, p in smoke_data["paths"].items()
    }
    client = mlflow.MlflowClient(smoke_data["uri"])
    (run,) = client.search_runs(
        [client.get_experiment_by_name("drone-racing").experiment_id],
        "tags.stage = 'collect' and params.`executor` = 'ray'",
    )
    with tracking_uri(smoke_data["uri"]):
        mlflow.set_tracking_uri(smoke_data["uri"])
        units = list(
            csv.DictReader(
                io.StringIO(mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/units.csv"))
            )
        )
    assert {u["dataset"] for u in units} == set(paths) and all(u["node"] for u in units)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def two_node_cluster(monkeypatch):
    """`ray start --head` and a second `ray start --address`, one CPU each, with a fresh
    authentication token; stopped afterwards."""
    env = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    port = free_port()
    start = [RAY, "start", "--num-cpus=1", "--disable-usage-stats"]
    try:
        subprocess.run(
            [*start, "--head", f"--port={port}", "--include-dashboard=false"],
            check=True,
            capture_output=True,
        )
        subprocess.run([*start, f"--address=127.0.0.1:{port}"], check=True, capture_output=True)
        yield port
    finally:
        subprocess.run([RAY, "stop", "--force"], capture_output=True)


def latest_eval(uri: str):
    client = mlflow.MlflowClient(uri)
    runs = client.search_runs(
        [client.get_experiment_by_name("drone-racing").experiment_id],
        "tags.stage = 'eval'",
        order_by=["attributes.start_time DESC"],
    )
    return next(r for r in runs if "mlflow.parentRunId" not in r.data.tags)


@pytest.fixture(scope="module")
def local_flights(smoke_models) -> list[dict[str, str]]:
    """flights.csv of the one-level smoke eval on the local pool: what Ray must reproduce."""
    with tracking_uri(smoke_models["uri"]):
        local = evaluate.main([*smoke_models["overrides"], ONE_LEVEL, "executor=local"])
    return flights_csv(smoke_models["uri"], local.run_id)


def test_eval_on_a_two_node_cluster_flies_the_local_flights(
    smoke_models, local_flights, two_node_cluster
):
    """As a user would: the smoke eval with `executor=ray ray.address=auto` in its own process
    (the cluster's token in its environment), against the local pool in this one."""
    overrides = [*smoke_models["overrides"], ONE_LEVEL, "eval.workers=2"]
    env = {**os.environ, "MLFLOW_TRACKING_URI": smoke_models["uri"]}
    command = [sys.executable, "-m", "pipeline.stages.eval", *overrides]
    subprocess.run([*command, "executor=ray", "ray.address=auto"], check=True, env=env)
    on_ray = latest_eval(smoke_models["uri"])
    assert on_ray.data.params["executor"] == "ray"
    ray_rows = flights_csv(smoke_models["uri"], on_ray.info.run_id)
    assert len(ray_rows) == 5 and without_node(ray_rows) == without_node(local_flights)
    assert len({r["node"] for r in ray_rows}) == 2  # both nodes flew
    assert {r["node"] for r in local_flights} == {socket.gethostname()}


def ray_worker_pids() -> set[int]:
    found = subprocess.run(["pgrep", "-f", "ray::_RayWorker"], capture_output=True, text=True)
    return {int(p) for p in found.stdout.split()}


def test_a_killed_ray_worker_is_restarted_and_its_flight_flown_again(smoke_models, local_flights):
    """SIGKILL both Ray workers after the first flight of the smoke eval's flights (so the one
    flying is hit, whichever it is): new worker processes take their place and every flight
    still comes back, equal to the local pool's."""
    cfg = load_config([*smoke_models["overrides"], ONE_LEVEL, "executor=ray"])
    specs = closed_loop.model_specs(cfg)
    with tracking_uri(smoke_models["uri"]):
        encoder, heads, _ = closed_loop.load_trained(cfg, specs)
    protocol = closed_loop.Protocol.of_eval(cfg)
    jobs = flight_worker.make_jobs(
        list(cfg.eval.models), [[1.5, 2.5]], protocol.tracks, protocol.trials, protocol.seed
    )
    plain = as_dict(cfg)
    results, before, after = [], set(), set()
    for result in closed_loop.run_jobs(plain, jobs, 2, encoder, heads, specs):
        results.append(result)
        if len(results) == 1:
            before = ray_worker_pids()
            assert len(before) == 2
            for pid in before:
                os.kill(pid, signal.SIGKILL)
            deadline = time.monotonic() + 120
            while not after and time.monotonic() < deadline:  # Ray restarts them
                after = ray_worker_pids() - before
                time.sleep(0.2)
    flown = [(r.job.model, str(r.flight.gates_passed), r.flight.ending_name) for r in results]
    assert flown == [(f["model"], f["gates_passed"], f["ending"]) for f in local_flights]
    assert len(results) == len(jobs) == 5
    assert after, "no worker replaced the killed ones"


def test_a_stage_whose_local_worker_is_killed_fails_in_one_line_and_its_rerun_flies_all(
    smoke_models, tmp_path
):
    """As the OOM killer would: SIGKILL one of the two local workers of a smoke eval of 20
    flights after its second flight, while both fly. The stage exits 2 with a one-line error
    naming the exit code (before, it waited for ever for the lost flight), its run is FAILED,
    and the same command again flies every flight."""
    uri = copy_store(tmp_path, smoke_models["uri"])
    env = {**os.environ, "MLFLOW_TRACKING_URI": uri}
    command = [
        sys.executable,
        "-m",
        "pipeline.stages.eval",
        *smoke_models["overrides"],
        ONE_LEVEL,
        "eval.tracks=4",
        "executor=local",
        "eval.workers=2",
    ]
    log = tmp_path / "stderr"
    with log.open("w") as stderr:
        stage = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=stderr, text=True)
    try:
        assert stage.stdout is not None
        for line in stage.stdout:  # without a terminal eval prints a line per tenth
            if line.startswith("eval: 2/20 flights"):
                break
        workers = [
            p for p in psutil.Process(stage.pid).children() if "spawn_main" in " ".join(p.cmdline())
        ]
        assert len(workers) == 2, workers
        workers[0].kill()  # 18 flights left for two workers: it was flying one
        stage.communicate(timeout=60)
    finally:
        stage.kill()
    last = log.read_text().strip().splitlines()[-1]
    assert stage.returncode == 2, last
    assert last.startswith("error: a worker process") and "exit code -9" in last, last
    assert latest_eval(uri).info.status == "FAILED"
    subprocess.run(command, env=env, check=True, capture_output=True)
    rerun = latest_eval(uri)
    assert rerun.info.status == "FINISHED"
    assert len(flights_csv(uri, rerun.info.run_id)) == 20


def _no_world() -> None:
    """A worker with nothing to build."""


def _sleep_then_return(unit: float) -> tuple[float, int]:
    time.sleep(unit)
    return unit, os.getpid()


@pytest.mark.slow
def test_ray_results_come_in_unit_order_and_no_worker_waits_for_a_slower_one():
    """Units that finish out of order come back in the order given, and while one worker runs
    the long first unit the other runs all the short ones (Ray's ordered ActorPool.map would
    hold it idle after its first short unit until the long one's result had been taken)."""
    import ray

    units = [1.5, 0.1, 0.1, 0.1, 0.1, 0.1]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        settings = {"executor": "ray", "ray": {"address": ""}}
        with executor.worker_pool(settings, 2, _no_world, ()) as pool:
            list(pool.imap(_sleep_then_return, [0.0, 0.0]))  # both actors started
            results = [result for _, result in pool.imap(_sleep_then_return, units)]
    finally:
        ray.shutdown()
    assert [unit for unit, _ in results] == units
    long_worker = results[0][1]
    assert all(pid != long_worker for _, pid in results[1:]), results


FAILING_INIT = """
from pipeline import executor, flight_worker
from pipeline.config import as_dict, load_config

plain = as_dict(load_config(["scale=smoke", "executor={executor}"]))
# weights that do not fit the network they name: every worker's init raises
broken = {{"vae": {{"latent_dim": 10, "decoder": "light", "gate_head": "unconstrained"}}}}
broken["state_dict"] = {{}}
jobs = flight_worker.make_jobs(["expert"], [[0.0, 0.0]], 2, 1, seed=7)
init_args = (plain, broken, {{}}, {{}})
with executor.worker_pool(plain, 2, flight_worker.init_worker, init_args) as pool:
    list(pool.imap(flight_worker.run_fleet, flight_worker.fleets(jobs, 1)))
"""


@pytest.mark.slow
@pytest.mark.parametrize("name", ["local", "ray"])
def test_a_worker_whose_init_fails_fails_the_pool_with_its_error(name):
    """multiprocessing.Pool replaces a worker whose initializer raised, forever: a stage
    whose workers cannot build their networks hung. Its first unit now raises the init's error
    (run in a subprocess, so that a hang fails the test instead of the suite)."""
    script = FAILING_INIT.format(executor=name)
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert done.returncode != 0
    assert "Missing key(s) in state_dict" in done.stderr.splitlines()[-1], done.stderr[-2000:]


LOST_WORKER = """
import multiprocessing, os, signal, time
from pipeline import executor

with executor.worker_pool({"executor": "local"}, 2, time.sleep, (0,)) as pool:
    list(pool.imap(time.sleep, [0, 0]))
    units = pool.imap(time.sleep, [60, 60])
    time.sleep(0.5)  # both workers in their 60 s unit
    os.kill(multiprocessing.active_children()[0].pid, signal.SIGKILL)
    list(units)
"""


@pytest.mark.slow
def test_a_local_worker_killed_under_a_unit_fails_the_stage():
    """multiprocessing.Pool replaces a worker killed under a unit (the OOM killer) but never
    sends its unit again, so the stage waited for ever. It now fails within a second or two with
    a one-line error; the subprocess's 50 s is less than the 60 s unit it would otherwise wait."""
    done = subprocess.run(
        [sys.executable, "-c", LOST_WORKER], capture_output=True, text=True, timeout=50
    )
    assert done.returncode != 0
    last = done.stderr.splitlines()[-1]
    assert last.startswith("pipeline.errors.WorkerLostError:") and "exit code -9" in last, last


STUCK_TERMINATE = """
import os, threading, time
import psutil
from pipeline import executor


def dead(pid):
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


executor.TERMINATE_S = 1.0
# as when Pool.terminate waits for ever on a lock that a worker it killed held (CPython #96995)
executor._Processes._terminate = lambda self: threading.Event().wait()
with executor.worker_pool({"executor": "local"}, 2, time.sleep, (0,)) as pool:
    list(pool.imap(time.sleep, [0, 0]))
    workers = pool.workers
# The exit codes are not read: the pool's own worker handler, still running in this fake, reaps
# (and replaces) the killed workers beside close(), so a Process may not learn its code.
print(len(workers), [dead(w.pid) for w in workers], flush=True)
# A stuck terminate has already run the pool's exit finalizer; this fake one has not, and that
# finalizer would wait on the killed workers' queue lock at exit.
os._exit(0)
"""


@pytest.mark.slow
def test_a_stuck_pool_terminate_ends_after_its_bound_with_the_workers_killed():
    """Pool.terminate can wait for ever (10 in 300 tries when both workers' failed inits raise
    at once, docs/analysis/pool_terminate.py; once in CI, which then timed out): the stage's
    pool now gives it TERMINATE_S and then kills the workers itself."""
    done = subprocess.run(
        [sys.executable, "-c", STUCK_TERMINATE], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "2 [True, True]", done.stdout


KILLED_STAGE = """
import time
from pipeline import executor

with executor.worker_pool({"executor": "local"}, 2, time.sleep, (0,)) as pool:
    list(pool.imap(time.sleep, [0, 0]))
    print("started", flush=True)
    list(pool.imap(time.sleep, [60, 60]))  # each worker in a long unit
"""


@pytest.mark.slow
def test_the_local_pool_ends_with_a_stage_killed_outright():
    """A SIGKILLed stage cannot terminate its pool: its workers went on with their units
    (a whole flight or shard) beside the rerun. They now end with it (about 0.2 s; 5 s allowed)."""
    stage = subprocess.Popen(
        [sys.executable, "-c", KILLED_STAGE], stdout=subprocess.PIPE, text=True
    )
    workers: list[psutil.Process] = []
    try:
        assert stage.stdout is not None and stage.stdout.readline().strip() == "started"
        time.sleep(0.5)  # both workers asleep in their 60 s unit
        workers = [
            p for p in psutil.Process(stage.pid).children() if "spawn_main" in " ".join(p.cmdline())
        ]
        assert len(workers) == 2, workers
        stage.kill()
        stage.wait(timeout=10)
        _, alive = psutil.wait_procs(workers, timeout=5)
        assert not alive, f"workers outlived their stage by 5 s: {alive}"
    finally:
        stage.kill()
        for worker in workers:  # orphans now, out of this process's tree
            with contextlib.suppress(psutil.NoSuchProcess):
                worker.kill()
