"""The MLflow UI server on a free loopback port, read back over its REST API."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from pipeline.config import PROJECT_ROOT


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def server_command(kind: str, port: int, uri: str, tmp_path: Path) -> tuple[list[str], Path]:
    """`mlflow server` itself, or `make ui` run from a copy of the Makefile in a folder whose
    path has a space, reading the store from MLFLOW_TRACKING_URI."""
    if kind == "mlflow":
        command = [sys.executable, "-m", "mlflow", "server", "--backend-store-uri", uri]
        return [*command, "--host", "127.0.0.1", "--port", str(port), "--workers", "1"], tmp_path
    venv = PROJECT_ROOT / ".venv"
    if not (venv / "bin" / "mlflow").exists():
        pytest.skip("make ui needs the project's .venv (make setup)")
    folder = tmp_path / "a folder with spaces"
    folder.mkdir()
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy(PROJECT_ROOT / name, folder / name)
    (folder / ".venv").symlink_to(venv)
    return ["make", "-o", "setup", "-o", ".venv/.installed-stamp", "ui", f"UI_PORT={port}"], folder


@pytest.fixture(scope="module", params=["mlflow", "make ui"])
def server(request, smoke_models, tmp_path_factory):
    """One server of each kind for the module's tests (each start takes ~10 s)."""
    port = free_port()
    folder = tmp_path_factory.mktemp("ui")
    command, cwd = server_command(request.param, port, smoke_models["uri"], folder)
    proc = subprocess.Popen(
        command,
        cwd=cwd,
        env={**os.environ, "MLFLOW_TRACKING_URI": smoke_models["uri"]},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # make's children go with it
    )
    base = f"http://127.0.0.1:{port}"
    deadline = time.time() + 90
    while time.time() < deadline:
        try:
            with urllib.request.urlopen(f"{base}/health", timeout=2) as response:
                if response.status == 200:
                    break
        except OSError:
            time.sleep(0.5)
    else:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail(f"{request.param} did not come up within 90 s")
    yield base
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=20)


def post(url: str, body: dict) -> dict:
    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=10) as response:
        return json.load(response)


def test_ui_serves_runs_and_artifacts(server):
    with urllib.request.urlopen(
        f"{server}/api/2.0/mlflow/experiments/get-by-name?experiment_name=drone-racing", timeout=10
    ) as response:
        experiment = json.load(response)["experiment"]
    runs = post(
        f"{server}/api/2.0/mlflow/runs/search",
        {"experiment_ids": [experiment["experiment_id"]], "filter": "tags.stage = 'collect'"},
    )["runs"]
    assert runs and all(r["info"]["status"] == "FINISHED" for r in runs)
    run_id = runs[0]["info"]["run_id"]
    params = {p["key"]: p["value"] for p in runs[0]["data"]["params"]}
    assert "policy_content_hash" in params
    query = urllib.parse.urlencode({"run_uuid": run_id, "path": "policy_samples.png"})
    with urllib.request.urlopen(f"{server}/get-artifact?{query}", timeout=10) as response:
        assert response.read(8) == b"\x89PNG\r\n\x1a\n"


def get(url: str, **query: str) -> dict:
    with urllib.request.urlopen(f"{url}?{urllib.parse.urlencode(query)}", timeout=10) as response:
        return json.load(response)


def test_ui_shows_registered_models_datasets_system_metrics_and_config(server):
    """The Models tab: the flying policy by alias, its version pointing at its train-ensemble
    run; that run's dataset inputs with digests and its config.yaml; the CM-VAE by alias, its
    train-vae run; system metrics of a stage run."""
    api = f"{server}/api/2.0/mlflow"
    version = get(
        f"{api}/registered-models/alias", name="drone-racing-ensemble", alias="smoke-latest"
    )["model_version"]
    run = get(f"{api}/runs/get", run_id=version["run_id"])["run"]
    tags = {t["key"]: t["value"] for t in run["data"]["tags"]}
    assert tags["stage"] == "train-ensemble" and tags["policy"] == "ensemble"
    inputs = run["inputs"]["dataset_inputs"]
    assert {i["dataset"]["name"] for i in inputs} >= {"policy"}
    assert all(len(i["dataset"]["digest"]) == 32 for i in inputs)
    files = {f["path"] for f in get(f"{api}/artifacts/list", run_id=version["run_id"])["files"]}
    assert {"config.yaml", "model", "checkpoints"} <= files
    cmvae = get(f"{api}/registered-models/alias", name="drone-racing-cmvae", alias="smoke-latest")
    vae_run = get(f"{api}/runs/get", run_id=cmvae["model_version"]["run_id"])["run"]
    assert {t["key"]: t["value"] for t in vae_run["data"]["tags"]}["stage"] == "train-vae"
    # System metrics: on the collect run (~30 s). A smoke training lasts a few seconds and
    # MLflow's monitor may log its first sample after the run ended (seen in CI: 5 s, none).
    experiment = get(f"{api}/experiments/get-by-name", experiment_name="drone-racing")
    collect_runs = post(
        f"{api}/runs/search",
        {
            "experiment_ids": [experiment["experiment"]["experiment_id"]],
            "filter": "tags.stage = 'collect'",
        },
    )["runs"]
    metrics = {m["key"] for r in collect_runs for m in r["data"].get("metrics", [])}
    assert "system/cpu_utilization_percentage" in metrics
