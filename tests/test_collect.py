"""`make collect` at smoke scale, through the real MLflow store in a temporary directory."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import mlflow
import numpy as np
import pytest
import torch
import yaml
from torch.utils.data import DataLoader

from pipeline import locking
from pipeline.config import ConfigError, load_config
from pipeline.data import units
from pipeline.data.dataset import RacingDataset
from pipeline.data.schema import content_hash, open_dataset, verify
from pipeline.errors import BusyError
from pipeline.stages import collect
from tests.conftest import copy_store, dataset_inputs, tracking_uri
from tests.test_schema import DAMAGE, flip_chunk_bytes


def test_files_and_counts(smoke_data):
    cfg = load_config(["scale=smoke"])
    for kind in ("perception", "policy"):
        with open_dataset(smoke_data["paths"][kind], kind, (64, 64)) as file:
            assert len(file["images"]) == cfg.collect[kind].images
            assert file["images"].dtype == np.uint8
            assert file.attrs["seed"] == cfg.collect.seed
    with h5py.File(smoke_data["paths"]["policy"]) as file:
        labels, executed = file["commands"][:], file["executed"][:]
        assert np.abs(labels - executed).max() > 0.1  # perturbation was applied
        assert len(np.unique(file["episode"][:])) >= 1


def test_heldout_sets_fly_the_noisy_levels(smoke_data):
    """One labelled policy-schema file per level of collect.heldout, on tracks of that noise."""
    cfg = load_config(["scale=smoke"])
    policy_tracks = {}
    for rn, hn in cfg.collect.heldout.levels:
        path = smoke_data["paths"][f"heldout-{rn:g}-{hn:g}"]
        with open_dataset(path, "policy", (64, 64)) as file:
            assert len(file["images"]) == cfg.collect.heldout.images
            assert yaml.safe_load(file.attrs["config"])["heldout"]["level"] == [rn, hn]
            policy_tracks[(rn, hn)] = file["images"][:50]
    with open_dataset(smoke_data["paths"]["policy"], "policy") as file:
        nominal = file["images"][:50]
    first, second = policy_tracks.values()
    assert not np.array_equal(first, nominal) and not np.array_equal(first, second)


def test_perception_labels_are_in_view_and_in_range(smoke_data):
    with h5py.File(smoke_data["paths"]["perception"]) as file:
        pose = file["gate_pose"][:]
    assert pose[:, 0].min() > 0.0 and pose[:, 0].max() < 12.0
    assert np.abs(pose[:, 1]).max() <= np.radians(38.25) + 1e-6
    assert np.abs(pose[:, 2] - np.pi / 2).max() <= np.radians(38.25) + 1e-6


def test_perception_attitude_is_the_drawn_tilt(smoke_data):
    cfg = load_config(smoke_data["overrides"])
    tilt = np.radians(cfg.collect.perception.roll_pitch_deg)
    with h5py.File(smoke_data["paths"]["perception"]) as file:
        attitude = file["attitude"][:]
    assert attitude.shape == (len(attitude), 2) and np.abs(attitude).max() <= tilt + 1e-6
    # uniform draws over [-tilt, tilt]: spread out and uncorrelated between roll and pitch
    assert attitude.std(axis=0).min() > 0.4 * tilt
    assert abs(np.corrcoef(attitude.T)[0, 1]) < 0.3


def test_mlflow_run(smoke_data):
    mlflow.set_tracking_uri(smoke_data["uri"])
    runs = mlflow.search_runs(  # the fixture's own run: other tests collect into this store too
        experiment_names=["drone-racing"],
        filter_string=(
            f"tags.stage = 'collect' and params.`paths.datasets` = '{smoke_data['root'] / 'data'}'"
        ),
        output_format="list",
    )
    assert len(runs) == 1
    run = runs[0]
    assert run.info.status == "FINISHED"
    assert run.data.tags["scale"] == "smoke"
    assert run.data.params["collect.perception.images"] == "300"
    assert run.data.metrics["policy_images"] == 300
    assert run.data.metrics["perception_frames_per_s"] > 0
    assert run.data.metrics["policy_expert_gates_passed"] > 0
    assert run.data.metrics["heldout-1.5-2.5_images"] == 100
    assert run.data.params["policy_content_hash"] == content_hash(smoke_data["paths"]["policy"])
    assert "system/cpu_utilization_percentage" in run.data.metrics  # psutil system metrics
    inputs = dataset_inputs(run)
    assert {name for name, _ in inputs} == set(smoke_data["paths"])
    assert inputs[("policy", "collected")] == content_hash(smoke_data["paths"]["policy"])[:32]
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id)}
    assert {"perception_samples.png", "policy_samples.png"} <= artifacts


def test_same_seed_same_bytes_whatever_the_workers(smoke_data, tmp_path, mlflow_store):
    """A second collection in one process gives identical data; a changed seed does not."""
    again = collect.main(["scale=smoke", f"paths.datasets={tmp_path / 'a'}", "collect.workers=1"])
    assert set(again) == set(smoke_data["paths"])  # perception, policy and the held-out sets
    assert not units._WORKER, "the inline pool left its world open"
    for name, path in again.items():
        assert content_hash(path) == content_hash(smoke_data["paths"][name])
    other = collect.main(
        [
            "scale=smoke",
            f"paths.datasets={tmp_path / 'b'}",
            "collect.workers=1",
            "collect.seed=1",
            "collect.perception.images=100",
            "collect.policy.images=100",
            "collect.heldout.levels=[[1.0,2.0]]",  # one held-out set: its phase, a third the cost
        ]
    )
    with h5py.File(other["policy"]) as a, h5py.File(again["policy"]) as b:
        assert not np.array_equal(a["images"][:100], b["images"][:100])


def test_episode_batches_fly_what_the_remaining_frames_need():
    assert collect.episodes_to_fly(300, flown=0, episodes=0, workers=2) == 2  # one per worker
    assert collect.episodes_to_fly(100, flown=700, episodes=1, workers=2) == 1
    assert collect.episodes_to_fly(1000, flown=1400, episodes=2, workers=2) == 2
    assert collect.episodes_to_fly(4000, flown=1400, episodes=2, workers=2) == 4  # two per worker


SMALL = [  # one held-out level: each held-out set costs at least one whole expert episode
    "scale=smoke",
    "collect.workers=1",
    "collect.perception.images=50",
    "collect.policy.images=50",
    "collect.heldout.levels=[[1.0,2.0]]",
]


def latest_run(uri: str):
    mlflow.set_tracking_uri(uri)
    return mlflow.search_runs(
        experiment_names=["drone-racing"],
        order_by=["attributes.start_time DESC"],
        output_format="list",
    )[0]


@pytest.fixture(scope="module")
def small_collection(tmp_path_factory, empty_store) -> Path:
    """One SMALL collection (in its own store), copied by the tests that collect on top of it."""
    folder = tmp_path_factory.mktemp("small-collection")
    with tracking_uri(copy_store(folder, empty_store)):
        collect.main([*SMALL, f"paths.datasets={folder / 'data'}"])
    return folder / "data"


def copy_of(collection: Path, target: Path) -> dict[str, Path]:
    """The collection's files in `target` (the config hash that reuse checks names no path)."""
    shutil.copytree(collection, target, ignore=shutil.ignore_patterns(".lock"))
    return {path.stem: path for path in target.glob("*.h5")}


def test_existing_dataset_is_reused(small_collection, tmp_path, mlflow_store):
    target = tmp_path / "data"
    copy_of(small_collection, target)
    mtime = (target / "policy.h5").stat().st_mtime_ns
    collect.main([*SMALL, f"paths.datasets={target}"])
    assert (target / "policy.h5").stat().st_mtime_ns == mtime
    latest = latest_run(mlflow_store)
    assert latest.data.metrics["policy_reused"] == 1


@pytest.mark.parametrize(
    "override,match",
    [
        ("collect.policy.radius_noise=-1", "non-negative"),
        ("track.num_gates=0", "at least 2 gates"),
        ("collect.nonsense=3", "unknown config key collect.nonsense"),
        ("collect.perception.images=0", "at least 1"),
        ("collect.heldout.images=0", "at least 1"),
        ("collect.heldout.levels=[[1.0]]", "pairs"),
        ("collect.heldout.levels=[[-1.0,2.0]]", "non-negative"),
        ("paths.datasets=/proc/forbidden", "not writable"),
    ],
)
def test_bad_input_fails_before_any_work(override, match, tmp_path, mlflow_store):
    with pytest.raises(ConfigError, match=match):
        collect.main(["scale=smoke", override])
    mlflow.set_tracking_uri(mlflow_store)
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def test_cli_error_is_one_line(mlflow_store):
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.stages.collect", "scale=smoke", "track.gates=3"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and proc.stderr.startswith("error: ")


def test_inspect_command(smoke_data, tmp_path):
    grid = tmp_path / "grid.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.data",
            "inspect",
            str(smoke_data["paths"]["policy"]),
            "--grid",
            str(grid),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    summary = json.loads(proc.stdout)
    assert summary["kind"] == "policy" and summary["count"] == 300
    assert set(summary["ranges"]) == {"gate_pose", "commands", "executed"}
    assert grid.stat().st_size > 1000
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"nope")
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.data", "inspect", str(bad)], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "not a readable HDF5 file" in proc.stderr


def test_inspect_reports_damage_in_one_line_and_writes_its_grid_outside_a_read_only_folder(
    smoke_data, tmp_path
):
    folder = tmp_path / "read-only"
    folder.mkdir()
    copy = folder / "policy.h5"
    shutil.copy(smoke_data["paths"]["policy"], copy)
    folder.chmod(0o555)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "pipeline.data", "inspect", str(copy)],
            capture_output=True,
            text=True,
        )
        assert proc.returncode == 0, proc.stderr
        assert Path(json.loads(proc.stdout)["grid"]).exists()
    finally:
        folder.chmod(0o755)
    flip_chunk_bytes(copy, "commands")
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline.data", "inspect", str(copy)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "is damaged" in proc.stderr and "force=true" in proc.stderr


@pytest.mark.parametrize("damage", ["flipped chunk bytes", "ragged columns", "changed values"])
def test_a_damaged_dataset_is_never_reused_and_comes_back_identical(
    damage, small_collection, tmp_path, mlflow_store
):
    target = tmp_path / "data"
    paths = copy_of(small_collection, target)
    original = verify(paths["policy"])
    corrupt, _ = DAMAGE[damage]
    corrupt(paths["policy"], "images")
    (target / "perception.h5.tmp").write_bytes(b"left by a killed writer")
    collect.main([*SMALL, f"paths.datasets={target}"])
    assert verify(paths["policy"]) == original
    assert not list(target.glob("*.tmp"))
    latest = latest_run(mlflow_store)
    assert latest.data.metrics["policy_reused"] == 0
    assert latest.data.metrics["perception_reused"] == 1


def test_a_second_collect_of_the_same_folder_is_refused_in_one_line(tmp_path, mlflow_store):
    target = tmp_path / "data"
    with (
        locking.exclusive(target / ".lock", "test holder"),
        pytest.raises(BusyError, match="in use by pid"),
    ):
        collect.main([*SMALL, f"paths.datasets={target}"])
    mlflow.set_tracking_uri(mlflow_store)
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def test_torch_dataset_in_worker_processes(smoke_data):
    dataset = RacingDataset(smoke_data["paths"]["policy"], "policy", ("images", "commands"))
    assert dataset._file is None
    loader = DataLoader(
        dataset,
        batch_size=16,
        shuffle=True,
        num_workers=2,
        generator=torch.Generator().manual_seed(0),
    )
    batch = next(iter(loader))
    assert batch["images"].shape == (16, 3, 64, 64)
    assert batch["images"].min() >= -1.0 and batch["images"].max() <= 1.0
    assert batch["commands"].shape == (16, 4)
