import h5py
import numpy as np
import pytest

from pipeline.data.schema import (
    COLUMNS,
    DatasetError,
    DatasetWriter,
    content_hash,
    open_dataset,
    read_column,
    verify,
)


def batch(n, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "images": rng.integers(0, 255, (n, 64, 64, 3), dtype=np.uint8),
        "gate_pose": rng.normal(size=(n, 4)).astype(np.float32),
        "attitude": rng.normal(size=(n, 2)).astype(np.float32),
        "episode": np.zeros(n, dtype=np.int32),
    }


def check(*args) -> None:
    """Open and close a dataset: the checks of `open_dataset`."""
    with open_dataset(*args):
        pass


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
    with pytest.raises(DatasetError, match="not a readable HDF5 file"):
        check(path)


def test_foreign_hdf5(tmp_path):
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        f["data"] = np.zeros(3)
    with pytest.raises(DatasetError, match="not a dataset of this pipeline"):
        check(path)


def test_wrong_version_kind_and_size(tmp_path):
    path = tmp_path / "perception.h5"
    with DatasetWriter(path, "perception", (64, 64), {"seed": 0}) as writer:
        writer.append(batch(1))
    with pytest.raises(DatasetError, match="is a perception dataset, expected policy"):
        check(path, "policy")
    with pytest.raises(DatasetError, match="64x64 images, expected 32x32"):
        check(path, "perception", (32, 32))
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(DatasetError, match="schema version 99"):
        check(path)


def test_missing_file_and_bad_batch(tmp_path):
    with pytest.raises(DatasetError, match="no dataset at"):
        check(tmp_path / "nope.h5")
    with (
        pytest.raises(DatasetError, match="schema"),
        DatasetWriter(tmp_path / "p.h5", "perception", (64, 64), {}) as w,
    ):
        w.append({"images": batch(1)["images"]})


def policy_batch(n, seed=0):
    rng = np.random.default_rng(seed)
    out = batch(n, seed)
    del out["attitude"]  # a policy file's attitude is in its state
    out.update(
        commands=rng.normal(size=(n, 4)).astype(np.float32),
        executed=rng.normal(size=(n, 4)).astype(np.float32),
        state=rng.normal(size=(n, 12)).astype(np.float32),
        step=np.arange(n, dtype=np.int32),
    )
    return out


def written(tmp_path, kind, n=40):
    path = tmp_path / f"{kind}.h5"
    rows = batch(n) if kind == "perception" else policy_batch(n)
    with DatasetWriter(path, kind, (64, 64), {"seed": 0}) as writer:
        writer.append(rows)
    return path


def test_stored_hash_is_the_recomputed_one_and_depends_on_the_values(tmp_path):
    path = written(tmp_path, "policy")
    assert verify(path) == content_hash(path)
    other = tmp_path / "other.h5"
    rows = policy_batch(40)
    rows["commands"][7, 2] += 1.0
    with DatasetWriter(other, "policy", (64, 64), {"seed": 0}) as writer:
        writer.append(rows)
    assert content_hash(other) != content_hash(path)


def flip_chunk_bytes(path, column):
    """Invert 16 bytes in the middle of the column's first stored chunk."""
    with h5py.File(path, "r") as file:
        info = file[column].id.get_chunk_info(0)
    offset = info.byte_offset + info.size // 2
    with open(path, "r+b") as raw:
        raw.seek(offset)
        original = raw.read(16)
        raw.seek(offset)
        raw.write(bytes(255 - b for b in original))


def make_ragged(path, column):
    with h5py.File(path, "a") as file:
        file[column].resize(len(file[column]) // 2, axis=0)


def truncate(path, column):
    with open(path, "r+b") as raw:
        raw.truncate(path.stat().st_size // 2)


def foreign(path, column):
    path.unlink()
    with h5py.File(path, "w") as file:
        file[column] = np.zeros(3)


def change_value(path, column):
    """Values rewritten through HDF5 itself (checksums stay valid): only the hash can tell."""
    with h5py.File(path, "a") as file:
        file[column][0] = file[column][0] + 1


DAMAGE = {
    "flipped chunk bytes": (flip_chunk_bytes, "is damaged"),
    "ragged columns": (make_ragged, "differ in length"),
    "truncated file": (truncate, "not a readable HDF5 file"),
    "foreign file": (foreign, "not a dataset of this pipeline"),
    "changed values": (change_value, "content hash"),
}


@pytest.mark.parametrize("kind", list(COLUMNS))
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_every_damage_is_one_line_error_naming_force(tmp_path, kind, damage):
    path = written(tmp_path, kind)
    corrupt, match = DAMAGE[damage]
    corrupt(path, "gate_pose")
    with pytest.raises(DatasetError, match=match) as caught:
        verify(path)
    message = str(caught.value)
    assert "\n" not in message
    if damage != "foreign file":
        assert "force=true" in message


def test_reading_a_damaged_chunk_inside_open_dataset_is_a_dataset_error(tmp_path):
    path = written(tmp_path, "perception")
    flip_chunk_bytes(path, "images")
    with pytest.raises(DatasetError, match="is damaged"), open_dataset(path) as file:
        file["images"][:]


def test_attitude_is_a_column_of_perception_files_and_read_from_the_state_of_policy_files(
    tmp_path,
):
    perception = batch(6)
    policy = policy_batch(6, seed=1)
    with DatasetWriter(tmp_path / "p.h5", "perception", (64, 64), {"seed": 0}) as writer:
        writer.append(perception)
    with DatasetWriter(tmp_path / "q.h5", "policy", (64, 64), {"seed": 0}) as writer:
        writer.append(policy)
    with open_dataset(tmp_path / "p.h5") as file:
        np.testing.assert_array_equal(read_column(file, "attitude"), perception["attitude"])
    with open_dataset(tmp_path / "q.h5") as file:
        # the state vector is position (3), roll, pitch, yaw, velocity (3), body rates (3)
        np.testing.assert_array_equal(read_column(file, "attitude"), policy["state"][:, 3:5])
        np.testing.assert_array_equal(read_column(file, "gate_pose"), policy["gate_pose"])


def test_a_perception_file_without_attitude_asks_for_a_recollection(tmp_path):
    path = tmp_path / "old.h5"
    with DatasetWriter(path, "perception", (64, 64), {"seed": 0}) as writer:
        writer.append(batch(3))
    with h5py.File(path, "a") as file:
        del file["attitude"]
    with pytest.raises(DatasetError, match=r"lacks columns \['attitude'\]; collect it again"):
        check(path, "perception")
