"""The MLflow UI server on a free loopback port, read back over its REST API."""

import json
import socket
import subprocess
import sys
import time
import urllib.parse
import urllib.request

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def server(smoke_data):
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--backend-store-uri",
            smoke_data["uri"],
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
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
        proc.kill()
        pytest.fail("mlflow server did not come up within 90 s")
    yield base
    proc.terminate()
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
