"""The generalisation curve over LIBERO-PRO's graded position-shift suites."""

import json

import numpy as np
import pytest
from PIL import Image
from test_eval_compare import _write_run

from tracepolicy.eval.cli import main
from tracepolicy.eval.curve import generalisation_curve


def _series(tmp_path, label, wins_by_suite):
    return [
        _write_run(tmp_path / f"{label}_{suite}", label, {0: wins}, suite=suite)
        for suite, wins in wins_by_suite.items()
    ]


def test_curve_one_line_per_arm_ordered_by_size(tmp_path):
    dp = _series(
        tmp_path,
        "DP",
        {
            "libero_object_temp_x0.3": [0] * 9 + [1],
            "libero_object": [1] * 9 + [0],
            "libero_object_temp_x0.1": [1] * 5 + [0] * 5,
        },
    )
    tr = _series(
        tmp_path,
        "DP+oracle",
        {"libero_object": [1] * 10, "libero_object_temp_x0.3": [1] * 7 + [0] * 3},
    )
    out = tmp_path / "curve"
    assert main(["curve", *map(str, dp + tr), "--out", str(out)]) == 0
    curve = json.loads((out / "curve.json").read_text())
    assert curve["base_suite"] == "libero_object" and curve["axis"] == "x"
    assert [p["size"] for p in curve["arms"]["DP"]] == [0.0, 0.1, 0.3]
    assert [p["success_rate"] for p in curve["arms"]["DP"]] == [0.9, 0.5, 0.1]
    assert curve["arms"]["DP+oracle"][1]["ci95"] == pytest.approx([0.397, 0.892], abs=5e-4)
    md = (out / "curve.md").read_text()
    assert "| arm | 0 | 0.1 | 0.3 |" in md
    assert "| DP+oracle | 100.0 [72, 100] (10/10) | - | 70.0 [40, 89] (7/10) |" in md
    png = np.asarray(Image.open(out / "curve.png"))
    assert png.ndim == 3 and png.std() > 0


def test_curve_refuses_mixed_series_and_double_points(tmp_path):
    mixed = _series(
        tmp_path, "DP", {"libero_object_temp_x0.1": [1], "libero_object_temp_y0.2": [0]}
    )
    with pytest.raises(ValueError, match="axes"):
        generalisation_curve(mixed)
    twice = _series(tmp_path / "a", "DP", {"libero_object_temp_x0.1": [1]})
    twice += _series(tmp_path / "b", "DP", {"libero_object_temp_x0.1": [0]})
    with pytest.raises(ValueError, match="already has a run at size 0.1"):
        generalisation_curve(twice)
