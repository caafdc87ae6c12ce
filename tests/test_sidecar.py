"""The trace label sidecar's one owner: q(t), the atomic resumable writer, validation, up-to-date check."""

import h5py
import numpy as np
import pytest
from fixtures import write_tiny_suite
from tracepolicy.planners.schedule import TraceSchedule

from tracepolicy.data import sidecar
from tracepolicy.paths import trace_sidecar


def _labels(length: int, k: int = 15) -> sidecar.DemoLabels:
    trace = np.linspace(0, 1, length * 16, dtype=np.float32).reshape(length, 8, 2)
    no = np.zeros(length, bool)
    return sidecar.DemoLabels(
        trace,
        sidecar.query_steps(length, k),
        trace.copy(),
        sidecar.query_steps(length, None),
        np.zeros(length, np.int32),
        no,
        no,
        [sidecar.Stage("move", "square", None, 0, length)],
    )


def test_the_query_step_rule_is_the_schedules_and_the_labels():
    assert [sidecar.query_step(t, 15) for t in (0, 14, 15, 31)] == [0, 0, 15, 30]
    assert sidecar.query_step(7, None) == 0
    np.testing.assert_array_equal(sidecar.query_steps(35, 15), [0] * 15 + [15] * 15 + [30] * 5)
    assert sidecar.query_steps(35, 15).dtype == np.int32
    schedule = TraceSchedule(15)
    assert [schedule.query_step(t) for t in range(35)] == sidecar.query_steps(35, 15).tolist()
    assert sidecar.trace_key(None) == "trace_once" and sidecar.trace_key(15) == "trace_requery"


def test_writer_replaces_atomically_and_resumes_only_matching_partial_files(tmp_path):
    out = tmp_path / "t_demo.traces.hdf5"
    attrs = {**sidecar.FORMAT, sidecar.ATTR_REQUERY_EVERY: 15}
    with sidecar.writer(out, attrs, resume=True) as f:
        sidecar.write_group(f, "demo_0", _labels(20))
    assert out.is_file() and not sidecar.partial_path(out).exists()

    # An interrupted resumable run keeps its partial file; the finished sidecar is untouched.
    with pytest.raises(RuntimeError), sidecar.writer(out, attrs, resume=True) as f:
        sidecar.write_group(f, "demo_1", _labels(20))
        raise RuntimeError("interrupted")
    with h5py.File(sidecar.partial_path(out), "r") as f:
        assert sidecar.is_complete(f, "demo_1")
    with h5py.File(out, "r") as f:
        assert list(f) == ["demo_0"]
    # Same attrs: the complete group is kept; other attrs (another K): the partial file starts over.
    with sidecar.writer(out, attrs, resume=True) as f:
        assert sidecar.is_complete(f, "demo_1")
    with pytest.raises(RuntimeError), sidecar.writer(out, attrs, resume=True) as f:
        sidecar.write_group(f, "demo_2", _labels(20))
        raise RuntimeError("interrupted")
    with sidecar.writer(out, {**attrs, sidecar.ATTR_REQUERY_EVERY: 10}, resume=True) as f:
        assert "demo_2" not in f
    # Not resumable: a failed write leaves no partial file behind.
    with pytest.raises(RuntimeError), sidecar.writer(out, attrs) as f:
        raise RuntimeError("failed")
    assert not sidecar.partial_path(out).exists()


def test_readers_name_the_file_and_key_of_a_bad_sidecar(tmp_path):
    out = tmp_path / "t_demo.traces.hdf5"
    with sidecar.writer(out, {**sidecar.FORMAT, "coords": "pixels", "requery_every": 15}) as f:
        sidecar.write_group(f, "demo_0", _labels(20))
    with pytest.raises(
        sidecar.SidecarError, match=r"t_demo.traces.hdf5: attr 'coords' is 'pixels'"
    ):
        sidecar.open_sidecar(out)
    with sidecar.writer(out, {**sidecar.FORMAT, "requery_every": 15}) as f:
        sidecar.write_group(f, "demo_0", _labels(20))
    with pytest.raises(sidecar.SidecarError, match="requery_every=15, but training asks for 10"):
        sidecar.open_sidecar(out, requery_every=10)
    with sidecar.open_sidecar(out, requery_every=15) as f:
        assert sidecar.read(f, "demo_0", sidecar.TRACE_ONCE, 20).shape == (20, 8, 2)
        with pytest.raises(sidecar.SidecarError, match=r"demo_1/trace_once is missing"):
            sidecar.read(f, "demo_1", sidecar.TRACE_ONCE)
        with pytest.raises(
            sidecar.SidecarError, match=r"shape \(20, 8, 2\); expected \(21, 8, 2\)"
        ):
            sidecar.read(f, "demo_0", sidecar.TRACE_ONCE, 21)
    (tmp_path / "junk.traces.hdf5").write_bytes(b"not hdf5")
    with pytest.raises(sidecar.SidecarError, match="junk.traces.hdf5: not a readable HDF5"):
        sidecar.open_sidecar(tmp_path / "junk.traces.hdf5")


def test_a_sidecar_is_current_for_its_source_schedule_and_complete_groups(tmp_path):
    (path,) = write_tiny_suite(tmp_path, tasks=(0,), lengths=(20, 27), sidecars=False)
    assert not sidecar.is_current(path)
    attrs, keys = sidecar.source_attrs(path, 15)
    assert (
        attrs["suite"] == "libero_goal" and attrs["task_id"] == 0 and keys == ["demo_0", "demo_1"]
    )
    with sidecar.writer(trace_sidecar(path), attrs) as f:
        sidecar.write_group(f, "demo_0", _labels(20))
    assert not sidecar.is_current(path)  # demo_1 is not labelled
    with sidecar.writer(trace_sidecar(path), attrs, resume=True) as f:
        sidecar.write_group(f, "demo_0", _labels(20))
        sidecar.write_group(f, "demo_1", _labels(27))
    assert sidecar.is_current(path) and not sidecar.is_current(path, requery_every=10)
    with h5py.File(path, "a") as f:  # the source changes: its size and mtime no longer match
        f["data/demo_0/obs"].create_dataset("extra", data=np.zeros(100))
    assert not sidecar.is_current(path)
