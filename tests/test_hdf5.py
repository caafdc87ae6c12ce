"""The official-layout reader/writer: round trip, atomic writes, and errors that name file and key."""

import h5py
import numpy as np
import pytest

from tracepolicy.data.hdf5 import DemoData, DemoFileError, DemoFileReader, write_demo_file


def _demo(T=5, H=8, seed=0):
    rng = np.random.default_rng(seed)
    return DemoData(
        actions=rng.uniform(-1, 1, (T, 7)),
        states=rng.normal(size=(T, 20)),
        obs={
            "agentview_rgb": rng.integers(0, 255, (T, H, H, 3), dtype=np.uint8),
            "eye_in_hand_rgb": rng.integers(0, 255, (T, H, H, 3), dtype=np.uint8),
            "ee_pos": rng.normal(size=(T, 3)),
            "ee_ori": rng.normal(size=(T, 3)),
            "gripper_states": rng.normal(size=(T, 2)),
        },
        rewards=np.r_[np.zeros(T - 1), 1],
        dones=np.r_[np.zeros(T - 1), 1],
        attrs={
            "init_state_id": 3,
            "tracepolicy_stages": [{"kind": "pick_place", "object": "bowl", "start": 0, "end": T}],
        },
    )


def test_round_trip_keeps_arrays_and_attrs(tmp_path):
    path = write_demo_file(
        tmp_path / "t_demo.hdf5",
        [_demo(seed=0), _demo(T=7, seed=1)],
        {"env_args": {"env_name": "x"}, "tracepolicy_image_convention": "upright"},
    )
    with DemoFileReader(path) as r:
        assert r.demo_keys == ["demo_0", "demo_1"]
        assert r.image_convention == "upright"
        assert r.data_attrs["env_args"] == {"env_name": "x"}
        assert r.data_attrs["total"] == 12
        d = r.demo("demo_1")
        ref = _demo(T=7, seed=1)
        np.testing.assert_array_equal(d.obs["agentview_rgb"], ref.obs["agentview_rgb"])
        np.testing.assert_allclose(d.actions, ref.actions)
        assert d.attrs["tracepolicy_stages"][0]["object"] == "bowl"
        assert sorted(r.image_keys) == ["agentview_rgb", "eye_in_hand_rgb"]


def test_upstream_file_without_convention_is_raw(tmp_path):
    path = write_demo_file(tmp_path / "u.hdf5", [_demo()], {"bddl_file_name": "x.bddl"})
    with DemoFileReader(path) as r:
        assert r.image_convention == "raw"


def test_demo_keys_sorted_numerically(tmp_path):
    path = write_demo_file(tmp_path / "n.hdf5", [_demo(T=3, seed=i) for i in range(11)], {})
    with DemoFileReader(path) as r:
        assert r.demo_keys[:3] == ["demo_0", "demo_1", "demo_2"] and r.demo_keys[-1] == "demo_10"


def test_failed_write_keeps_the_old_file(tmp_path):
    path = write_demo_file(tmp_path / "keep.hdf5", [_demo()], {})
    before = path.read_bytes()

    def broken():
        yield _demo()
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_demo_file(path, broken(), {})
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.hdf5"]


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda f: f.__delitem__("data/demo_0/actions"), "data/demo_0 is missing 'actions'"),
        (
            lambda f: (
                f.__delitem__("data/demo_0/obs/ee_pos")
                or f.create_dataset("data/demo_0/obs/ee_pos", data=np.zeros((5, 4)))
            ),
            "obs/ee_pos has shape (5, 4)",
        ),
        (
            lambda f: (
                f.__delitem__("data/demo_0/dones")
                or f.create_dataset("data/demo_0/dones", data=np.zeros(4))
            ),
            "dones has 4 rows",
        ),
    ],
)
def test_corrupt_files_name_file_and_key(tmp_path, corrupt, message):
    path = write_demo_file(tmp_path / "bad.hdf5", [_demo()], {})
    with h5py.File(path, "a") as f:
        corrupt(f)
    with pytest.raises(DemoFileError) as e:
        DemoFileReader(path)
    assert message in str(e.value) and "bad.hdf5" in str(e.value)


def test_not_hdf5_and_missing_group(tmp_path):
    junk = tmp_path / "junk.hdf5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(DemoFileError, match="junk.hdf5"):
        DemoFileReader(junk)
    empty = tmp_path / "empty.hdf5"
    h5py.File(empty, "w").close()
    with pytest.raises(DemoFileError, match="missing group 'data'"):
        DemoFileReader(empty)
