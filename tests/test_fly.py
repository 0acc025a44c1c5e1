import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # each test runs the fly stage in a subprocess


def test_fly_prints_json_lines_and_a_summary(tmp_path):
    plot = tmp_path / "flights.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.stages.fly",
            "scale=smoke",
            "track.radius_noise=1.0",
            "track.height_noise=2.0",
            "fly.tracks=2",
            f"fly.plot={plot}",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    lines = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert len(lines) == 3
    assert [line["track_seed"] for line in lines[:2]] == [1000, 1001]
    summary = lines[-1]
    assert summary["summary"] and summary["gates_max"] == 8
    assert summary["gates_mean"] == 8.0 and summary["crashes"] == 0
    assert plot.stat().st_size > 1000


def test_unknown_pilot():
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.stages.fly", "scale=smoke", "fly.pilot=nobody"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "fly.pilot takes one of expert" in proc.stderr


@pytest.mark.parametrize(
    "override,match",
    [("track.num_gates=0", "at least 2 gates"), ("track.laps=0", "track.laps must be at least 1")],
)
def test_bad_track_is_one_line(override, match):
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.stages.fly", "scale=smoke", override],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and match in proc.stderr and proc.stderr.count("\n") == 1
