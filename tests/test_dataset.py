"""The HDF5 + sidecar training dataset: windows and padding, conventions, stats, traces, clear errors."""

import h5py
import numpy as np
import pytest
from fixtures import write_tiny_suite

from tracepolicy.data.hdf5 import DemoFileError, DemoFileReader
from tracepolicy.paths import trace_sidecar
from tracepolicy.training.augment import TraceAugmentation
from tracepolicy.training.dataset import BatchIndexSampler, DemoDataset

LENGTHS = (20, 27)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return write_tiny_suite(tmp_path_factory.mktemp("ours"), tasks=(0, 1), lengths=LENGTHS, size=64)


@pytest.fixture(scope="module")
def dataset(files):
    return DemoDataset(files, image_size=64, requery_every=15, progress=False)


def _demo(path, key="demo_1"):
    with DemoFileReader(path) as r:
        return r.demo(key)


def test_every_frame_is_a_sample_with_padded_windows(files, dataset):
    assert len(dataset) == 2 * sum(LENGTHS) and dataset.num_episodes == 4
    demo = _demo(files[0])  # demo_1 of task 0 starts after demo_0
    start, length = LENGTHS[0], LENGTHS[1]
    b = dataset.get_batch([start, start + 5, start + length - 1])
    # t = 0: both observation steps are frame 0; the chunk starts one step before it (padded).
    np.testing.assert_array_equal(b["images.agentview"][0, 0], demo.obs["agentview_rgb"][0])
    np.testing.assert_array_equal(b["images.agentview"][0, 1], demo.obs["agentview_rgb"][0])
    assert b["action_is_pad"][0].tolist() == [True] + [False] * 15
    np.testing.assert_allclose(b["action"][0, 1:], demo.actions[:15], rtol=1e-6)
    # t = 5: observations 4 and 5, actions 4 .. 19, nothing padded.
    np.testing.assert_allclose(b["state"][1, :, :3], demo.obs["ee_pos"][4:6], rtol=1e-6)
    np.testing.assert_allclose(b["action"][1], demo.actions[4:20], rtol=1e-6)
    assert not b["action_is_pad"][1].any()
    # Last step: actions past the end repeat the last action and are marked.
    assert b["action_is_pad"][2].tolist() == [False, False] + [True] * 14
    np.testing.assert_allclose(b["action"][2, 2:], np.repeat(demo.actions[-1:], 14, 0), rtol=1e-6)
    assert b["images.agentview"].dtype.is_floating_point is False
    assert b["instruction"][0] == dataset.instructions[0]


def test_stats_are_min_max_over_all_frames(files, dataset):
    actions = np.concatenate([_demo(f, k).actions for f in files for k in ("demo_0", "demo_1")])
    stats = dataset.stats()
    np.testing.assert_allclose(stats["action"]["min"], actions.min(0), rtol=1e-6)
    np.testing.assert_allclose(stats["action"]["max"], actions.max(0), rtol=1e-6)
    assert len(stats["state"]["min"]) == 8


def test_raw_upstream_files_become_upright_and_are_resized(files, dataset, tmp_path):
    raw_files = write_tiny_suite(tmp_path, tasks=(0, 1), lengths=LENGTHS, size=64, convention="raw")
    with DemoFileReader(raw_files[0]) as r:
        assert r.image_convention == "raw"
    raw = DemoDataset(raw_files, image_size=64, requery_every=15, progress=False)
    # Upstream files were rendered by upstream LIBERO: a checkpoint must say so, whatever the
    # config's data.render_profile (the profile of data the project would generate) is.
    assert raw.source_info["render_profile"] == "libero"
    assert dataset.source_info["render_profile"] == "fast"
    np.testing.assert_array_equal(raw.images["agentview"], dataset.images["agentview"])
    small = DemoDataset(files, image_size=32, requery_every=15, progress=False)
    assert small.images["agentview"].shape == (len(dataset), 32, 32, 3)
    # The orientation marker (top-left red block) survives the resize where it was.
    assert (
        small.images["agentview"][0, 2, 2, 0] == 200
        and small.images["agentview"][0, 29, 29, 0] == 40
    )


def test_trace_comes_from_the_configured_schedule(files, dataset):
    with h5py.File(trace_sidecar(files[0])) as f:
        requery, once = f["demo_0/trace_requery"][()], f["demo_0/trace_once"][()]
    once_ds = DemoDataset(files, image_size=64, requery_every=None, progress=False)
    for t in (0, 14, 15, 19):
        np.testing.assert_array_equal(dataset.get_batch([t])["trace"][0], requery[t])
        np.testing.assert_array_equal(once_ds.get_batch([t])["trace"][0], once[t])
    assert not np.array_equal(requery[15], once[15])  # the re-query at step 15 starts a new trace
    assert dataset.trace_valid.all()
    with pytest.raises(DemoFileError, match="requery_every=15.*asks for 10"):
        DemoDataset(files, image_size=64, requery_every=10, progress=False)


def test_trace_augmentation_noise_dropout_missing():
    rng = np.random.default_rng(0)
    traces = np.tile(np.linspace(0.1, 0.9, 8)[:, None], (512, 1, 2)).astype(np.float32)
    valid = np.ones(512, bool)
    out, ok = TraceAugmentation(noise_px=2.0)(traces, valid, 64, rng)
    assert np.std(out - traces) == pytest.approx(2.0 / 64, rel=0.1) and ok.all()
    out, ok = TraceAugmentation(missing_prob=0.25)(traces, valid, 64, rng)
    assert 0.18 < 1 - ok.mean() < 0.32 and (out[~ok] == 0).all() and (out[ok] == traces[ok]).all()
    out, _ = TraceAugmentation(point_dropout=0.5)(traces, valid, 64, rng)
    np.testing.assert_allclose(out[:, [0, -1]], traces[:, [0, -1]], atol=1e-6)  # ends are kept
    a, _ = TraceAugmentation(noise_px=1.0)(traces, valid, 64, np.random.default_rng(3))
    b, _ = TraceAugmentation(noise_px=1.0)(traces, valid, 64, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="missing_prob"):
        TraceAugmentation(missing_prob=1.5)


def test_sampler_is_stateless_and_ranks_split_the_global_batch():
    one = BatchIndexSampler(100, 8, seed=3)
    ranks = [BatchIndexSampler(100, 4, seed=3, rank=r, world_size=2) for r in (0, 1)]
    for step in (0, 11, 12, 40):
        np.testing.assert_array_equal(
            np.concatenate([s.indices(step) for s in ranks]), one.indices(step)
        )
    epoch = np.concatenate([one.indices(s) for s in range(12)])
    assert len(set(epoch.tolist())) == 96  # one epoch draws without replacement
    np.testing.assert_array_equal(BatchIndexSampler(100, 8, seed=3).indices(11), one.indices(11))


def test_corrupt_file_missing_key_and_missing_sidecar_are_clear(files, tmp_path):
    bad = tmp_path / "broken_demo.hdf5"
    bad.write_bytes(b"this is not hdf5" * 10)
    with pytest.raises(DemoFileError, match="broken_demo.hdf5.*not a readable HDF5"):
        DemoDataset([bad], progress=False)
    copy = tmp_path / files[0].name
    copy.write_bytes(files[0].read_bytes())
    with h5py.File(copy, "a") as f:
        del f["data/demo_0/obs/ee_pos"]
    with pytest.raises(DemoFileError, match="demo_0/obs has no 'ee_pos'"):
        DemoDataset([copy], image_size=64, progress=False)
    unlabelled = _no_sidecar(files[1], tmp_path)
    with pytest.raises(
        FileNotFoundError, match="trace sidecar not found.*python -m tracepolicy.data label"
    ):
        DemoDataset([unlabelled], image_size=64, progress=False)
    without = DemoDataset([unlabelled], image_size=64, require_traces=False, progress=False)
    assert not without.trace_valid.any()


def _no_sidecar(path, folder):
    out = folder / "nosidecar" / path.name
    out.parent.mkdir(exist_ok=True)
    out.write_bytes(path.read_bytes())
    return out


def test_the_dataset_and_the_harness_batches_share_the_named_keys(dataset):
    from tracepolicy import batch_keys as K
    from tracepolicy.observations import ObsHistory, build_obs_batch

    images = {K.image_key(c) for c in dataset.cameras}
    observed = images | {K.STATE, K.TRACE, K.TRACE_VALID, K.INSTRUCTION}
    assert set(dataset.get_batch([0, 1])) == observed | {K.ACTION, K.ACTION_IS_PAD}
    history = ObsHistory(2, dataset.cameras)
    history.reset(
        {
            "images": {c: np.zeros((8, 8, 3), np.uint8) for c in dataset.cameras},
            "state": np.zeros(8),
        }
    )
    live = build_obs_batch([history], ["task"], np.zeros((1, 8, 2)), np.ones(1, bool))
    assert set(live) == observed  # what the policy reads at inference, minus the training targets
