import json
import signal
import subprocess
import sys

import pytest

from pipeline import cli
from pipeline.stages import fly


@pytest.fixture
def fly_command(capsys):
    """`python -m pipeline.stages.fly ARGS` run in this process (its command-line wrapper,
    exit status and stderr), the signal handlers and unraisable hook it installs put back
    afterwards."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    unraisablehook = sys.unraisablehook

    def run(*overrides: str) -> tuple[int, str]:
        with pytest.raises(SystemExit) as exited:
            cli.run(fly.main, list(overrides))
        return exited.value.code, capsys.readouterr().err

    yield run
    for signum, handler in handlers.items():
        signal.signal(signum, handler)
    sys.unraisablehook = unraisablehook


@pytest.mark.slow  # the fly stage in a subprocess, as a user runs it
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


def test_unknown_pilot(fly_command):
    status, stderr = fly_command("scale=smoke", "fly.pilot=nobody")
    assert status == 2 and "fly.pilot takes one of expert" in stderr


@pytest.mark.parametrize(
    "override,match",
    [("track.num_gates=0", "at least 2 gates"), ("track.laps=0", "track.laps must be at least 1")],
)
def test_bad_track_is_one_line(fly_command, override, match):
    status, stderr = fly_command("scale=smoke", override)
    assert status == 2 and match in stderr and stderr.count("\n") == 1
