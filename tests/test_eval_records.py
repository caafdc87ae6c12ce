"""The append-only episode log that makes evaluations resumable."""

import json

import pytest

from tracepolicy.eval.records import EpisodeLog, EpisodeRecord
from tracepolicy.io import atomic_write_json, read_json


def _rec(k, success=True):
    return EpisodeRecord(
        suite="libero_goal",
        task_id=8,
        task_name="t",
        init_state_id=k,
        seed=k,
        success=success,
        length=10,
        limit=300,
    )


def test_log_appends_and_reloads(tmp_path):
    log = EpisodeLog(tmp_path / "episodes.jsonl")
    log.append(_rec(1))
    log.append(_rec(0, success=False))
    again = EpisodeLog(tmp_path / "episodes.jsonl")
    assert again.done("libero_goal", 8, 0) and again.done("libero_goal", 8, 1)
    assert not again.done("libero_goal", 8, 2)
    assert [r["init_state_id"] for r in again.records()] == [0, 1]
    with pytest.raises(ValueError, match="already recorded"):
        again.append(_rec(1))


def test_torn_last_line_is_dropped_and_rerun(tmp_path):
    path = tmp_path / "episodes.jsonl"
    EpisodeLog(path).append(_rec(0))
    with open(path, "a") as f:
        f.write('{"suite": "libero_goal", "task_id": 8, "init_st')  # a killed writer
    log = EpisodeLog(path)
    assert list(log.episodes) == [("libero_goal", 8, 0)]
    log.append(_rec(1))
    lines = path.read_text().splitlines()
    assert [json.loads(ln)["init_state_id"] for ln in lines] == [0, 1]


def test_corrupt_middle_line_and_duplicates_are_errors(tmp_path):
    path = tmp_path / "episodes.jsonl"
    path.write_text(
        json.dumps(_rec(0).to_dict()) + "\nnot json\n" + json.dumps(_rec(1).to_dict()) + "\n"
    )
    with pytest.raises(ValueError, match=r"episodes.jsonl:2: corrupt"):
        EpisodeLog(path)
    path.write_text(json.dumps(_rec(0).to_dict()) + "\n" + json.dumps(_rec(0).to_dict()) + "\n")
    with pytest.raises(ValueError, match="recorded twice"):
        EpisodeLog(path)


def test_atomic_json_and_clear_read_errors(tmp_path):
    atomic_write_json(tmp_path / "a" / "s.json", {"x": 1})
    assert read_json(tmp_path / "a" / "s.json") == {"x": 1}
    assert not [p for p in (tmp_path / "a").iterdir() if p.name.startswith(".")]  # no temp left
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        read_json(tmp_path / "bad.json")
