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


@pytest.fixture(params=["mlflow", "make ui"])
def server(request, smoke_data, tmp_path):
    port = free_port()
    command, cwd = server_command(request.param, port, smoke_data["uri"], tmp_path)
    proc = subprocess.Popen(
        command,
        cwd=cwd,
        env={**os.environ, "MLFLOW_TRACKING_URI": smoke_data["uri"]},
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
