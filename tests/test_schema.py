import h5py
import numpy as np
import pytest

from pipeline.data.schema import DatasetError, DatasetWriter, content_hash, open_dataset


def batch(n, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "images": rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8),
        "gate_pose": rng.normal(size=(n, 4)).astype(np.float32),
        "episode": np.zeros(n, dtype=np.int32),
    }


def test_round_trip(tmp_path):
    path = tmp_path / "perception.h5"
    first, second = batch(5, 0), batch(3, 1)
    with DatasetWriter(path, "perception", (64, 64), {"seed": 3}) as writer:
        writer.append(first)
        writer.append(second)
    with open_dataset(path, "perception", (64, 64)) as file:
        assert file.attrs["seed"] == 3
        np.testing.assert_array_equal(file["images"][:5], first["images"])
        np.testing.assert_array_equal(file["gate_pose"][5:], second["gate_pose"])
    assert content_hash(path) == content_hash(path)


def test_interrupted_write_leaves_nothing_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "perception.h5"
    with DatasetWriter(path, "perception", (64, 64), {"seed": 0}) as writer:
        writer.append(batch(2))
    before = content_hash(path)
    with (
        pytest.raises(KeyboardInterrupt),
        DatasetWriter(path, "perception", (64, 64), {"seed": 1}) as writer,
    ):
        writer.append(batch(4, 9))
        raise KeyboardInterrupt
    assert content_hash(path) == before
    assert not (tmp_path / "perception.h5.tmp").exists()


def test_not_hdf5(tmp_path):
    path = tmp_path / "x.h5"
    path.write_text("hello")
    with pytest.raises(DatasetError, match="not an HDF5 file"):
        open_dataset(path)


def test_foreign_hdf5(tmp_path):
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(DatasetError, match="not a dataset of this pipeline"):
        open_dataset(path)


def test_wrong_version_kind_and_size(tmp_path):
    path = tmp_path / "perception.h5"
    with DatasetWriter(path, "perception", (64, 64), {"seed": 0}) as writer:
        writer.append(batch(1))
    with pytest.raises(DatasetError, match="is a perception dataset, expected policy"):
        open_dataset(path, "policy")
    with pytest.raises(DatasetError, match="64x64 images, expected 32x32"):
        open_dataset(path, "perception", (32, 32))
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(DatasetError, match="schema version 99"):
        open_dataset(path)


def test_missing_file_and_bad_batch(tmp_path):
    with pytest.raises(DatasetError, match="no dataset at"):
        open_dataset(tmp_path / "nope.h5")
    with (
        pytest.raises(DatasetError, match="schema"),
        DatasetWriter(tmp_path / "p.h5", "perception", (64, 64), {}) as w,
    ):
        w.append({"images": batch(1)["images"]})
