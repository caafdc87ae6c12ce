"""The one atomic write: whole old file or whole new file, fsynced before the rename, no leftovers."""

import json
import os

import pytest

from tracepolicy import io


def test_text_bytes_and_json_replace_the_file_whole(tmp_path):
    path = tmp_path / "sub" / "out.json"
    io.atomic_write(path, "old")
    assert path.read_text() == "old"
    io.atomic_write(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    io.atomic_write_json(path, {"a": [1, 2]})
    assert json.loads(path.read_text()) == {"a": [1, 2]} and path.read_text().endswith("\n")
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.json"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # an ordinary file, not mkstemp's 0600


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "video.mp4"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), io.atomic_path(path, keep_suffix=True) as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".mp4" and tmp.name.startswith(".")
        tmp.write_bytes(b"half")
        raise RuntimeError("the writer died")
    assert path.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [path]


def test_the_data_and_the_rename_reach_the_disk(tmp_path, disk_events):
    io.atomic_write(tmp_path / "a.txt", "x")
    (kind, tmp), rename, folder = disk_events
    assert kind == "fsync" and rename == ("replace", tmp, str(tmp_path / "a.txt"))
    assert folder == ("fsync", str(tmp_path))
    disk_events.clear()
    io.atomic_write(tmp_path / "cache.json", "{}", durable=False)
    assert [e[0] for e in disk_events] == ["replace"]
