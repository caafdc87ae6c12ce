"""LeRobot-format datasets: export our demo files with lerobot, read them back through LeRobotDataset."""

import os

import numpy as np
import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from fixtures import write_tiny_suite  # noqa: E402

from tracepolicy.training.dataset import DemoDataset  # noqa: E402
from tracepolicy.training.lerobot_io import LeRobotLiberoDataset, export_lerobot  # noqa: E402


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    files = write_tiny_suite(
        root, tasks=(0, 1), demos_per_task=2, lengths=(12, 17), size=32, convention="raw"
    )
    out = export_lerobot(files, "local/tiny_libero", root / "lerobot", fps=10, progress=False)
    return files, out


def test_export_writes_rot180_images_and_reads_back_upright(exported):
    files, root = exported
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    raw = LeRobotDataset("local/tiny_libero", root=root)
    assert raw.num_episodes == 4 and raw.fps == 10
    ours = DemoDataset(files, image_size=32, requery_every=15, progress=False)
    lr = LeRobotLiberoDataset(
        "local/tiny_libero", root=root, image_size=32, requery_every=15, progress=False
    )
    assert len(lr) == len(ours) == 2 * (12 + 17)
    # lerobot holds the raw render rotated by 180 degrees, i.e. the upright frame mirrored left-right.
    stored = (
        (raw[0]["observation.images.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    )
    np.testing.assert_array_equal(stored, ours.images["agentview"][0][:, ::-1])
    idx = np.arange(len(ours))
    a, b = ours.get_batch(idx), lr.get_batch(idx)
    for key in ("images.agentview", "images.robot0_eye_in_hand", "action_is_pad", "trace_valid"):
        np.testing.assert_array_equal(a[key].numpy(), b[key].numpy(), err_msg=key)
    for key in ("state", "action", "trace"):
        np.testing.assert_allclose(a[key].numpy(), b[key].numpy(), atol=1e-6, err_msg=key)
    assert a["instruction"] == b["instruction"]
    assert lr.stats()["action"]["min"] == pytest.approx(ours.stats()["action"]["min"], abs=1e-6)


def test_episodes_are_filtered_by_the_suite_instructions(exported):
    files, root = exported
    ours = DemoDataset(files[1:], image_size=32, progress=False)
    lr = LeRobotLiberoDataset(
        "local/tiny_libero",
        root=root,
        instructions=ours.instructions,
        image_size=32,
        progress=False,
    )
    assert lr.num_episodes == 2 and lr.instructions == ours.instructions
    np.testing.assert_array_equal(
        lr.get_batch([0, 5])["action"].numpy(), ours.get_batch([0, 5])["action"].numpy()
    )
    with pytest.raises(ValueError, match="no episode has a task"):
        LeRobotLiberoDataset(
            "local/tiny_libero", root=root, instructions=["fly to the moon"], progress=False
        )


def test_missing_trace_sidecar_is_a_clear_error(exported, tmp_path):
    _, root = exported
    with pytest.raises(FileNotFoundError, match="trace sidecar not found"):
        LeRobotLiberoDataset(
            "local/tiny_libero", root=root, traces_path=tmp_path / "none.hdf5", progress=False
        )
    # Without our sidecar the frames are taken for upstream renders (the public sets are).
    lr = LeRobotLiberoDataset(
        "local/tiny_libero",
        root=root,
        traces_path=tmp_path / "none.hdf5",
        require_traces=False,
        progress=False,
    )
    assert lr.source_info["render_profile"] == "libero"


@pytest.mark.parametrize(
    "names",
    [
        {},  # HuggingFaceVLA/libero: observation.images.image / image2
        {"robot0_eye_in_hand": "observation.images.wrist_image"},  # lerobot/libero_*_image
        {  # openpi-style conversions
            "agentview": "image",
            "robot0_eye_in_hand": "wrist_image",
            "state": "state",
            "action": "actions",
        },
    ],
    ids=["image2", "wrist_image", "openpi"],
)
def test_public_set_conventions_rot180_256px_10fps_are_read(names, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    files = write_tiny_suite(
        tmp_path / "demos", tasks=(0,), demos_per_task=2, lengths=(12, 17), size=32
    )
    root = export_lerobot(
        files,
        "local/public_like",
        tmp_path / "lerobot",
        fps=10,
        image_size=256,
        feature_names=names,
        progress=False,
    )
    meta = LeRobotDatasetMetadata("local/public_like", root=root)
    wrist = names.get("robot0_eye_in_hand", "observation.images.image2")
    assert meta.fps == 10 and tuple(meta.features[wrist]["shape"]) == (256, 256, 3)
    assert names.get("state", "observation.state") in meta.features
    ours = DemoDataset(files, image_size=32, requery_every=15, progress=False)
    lr = LeRobotLiberoDataset(
        "local/public_like", root=root, image_size=32, requery_every=15, progress=False
    )
    assert lr.camera_keys["robot0_eye_in_hand"] == wrist
    assert lr.source_info["render_profile"] == "fast"  # what the exported files were rendered with
    idx = np.arange(len(ours))
    a, b = ours.get_batch(idx), lr.get_batch(idx)
    for key in ("images.agentview", "images.robot0_eye_in_hand"):
        # Up to 256 and back down: the same upright frame up to resampling, never mirrored.
        diff = np.abs(a[key].numpy().astype(int) - b[key].numpy().astype(int))
        mirrored = np.abs(a[key].numpy().astype(int) - b[key].numpy()[..., ::-1, :].astype(int))
        assert diff.mean() < 3 and mirrored.mean() > 3 * diff.mean(), key
    for key in ("state", "action", "trace"):
        np.testing.assert_allclose(a[key].numpy(), b[key].numpy(), atol=1e-6, err_msg=key)


def test_unknown_feature_names_are_named(tmp_path):
    files = write_tiny_suite(tmp_path / "demos", tasks=(0,), demos_per_task=1, size=32)
    with pytest.raises(ValueError, match="unknown keys \\['wrist'\\]"):
        export_lerobot(files, "local/x", tmp_path / "out", feature_names={"wrist": "w"})
