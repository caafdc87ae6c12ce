"""Trace geometry on paths whose answer is known in closed form."""

import numpy as np
import pytest

from tracepolicy.traces import (
    arc_length_gaps_along,
    arc_length_spacing,
    denormalize,
    draw_trace,
    is_arc_length_ordered,
    make_trace,
    normalize,
    resample_arc_length,
    smooth_path,
    spacing_uniformity,
    trace_colors,
)


def semicircle(n=60, radius=100.0):
    t = np.linspace(0.0, np.pi, n)
    return np.stack([radius * np.cos(t), radius * np.sin(t)], axis=1)


def test_resample_straight_line_is_evenly_spaced():
    out = resample_arc_length([[0, 0], [7, 0]], 8)
    assert out.shape == (8, 2) and out.dtype == np.float32
    np.testing.assert_allclose(out[:, 0], np.arange(8), atol=1e-5)
    np.testing.assert_allclose(out[:, 1], 0.0)


def test_resample_l_shape_follows_arc_length_not_index():
    # 10 points on the first leg, 2 on the second: index-based sampling would bunch on leg one.
    leg1 = np.stack([np.linspace(0, 10, 10), np.zeros(10)], axis=1)
    path = np.vstack([leg1, [[10, 10]]])
    out = resample_arc_length(path, 5)  # total length 20 -> every 5 units
    np.testing.assert_allclose(out, [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10]], atol=1e-5)


def test_make_trace_of_noisy_repeated_semicircle_is_on_circle_and_equally_spaced():
    rng = np.random.default_rng(0)
    clean = semicircle()
    noisy = np.repeat(clean + rng.normal(0, 0.5, clean.shape), 3, axis=0)  # held frames repeat
    trace = make_trace(noisy)
    assert trace.shape == (8, 2)
    # Smoothed points stay within a couple of noise sigmas of the true circle.
    assert np.abs(np.linalg.norm(trace, axis=1) - 100.0).max() < 1.5
    # Ends pinned to where the path starts and stops.
    np.testing.assert_allclose(trace[0], noisy[0], atol=1e-4)
    np.testing.assert_allclose(trace[-1], noisy[-1], atol=1e-4)
    # Chords of an evenly sampled semicircle: 2 r sin(pi / 14) each.
    np.testing.assert_allclose(arc_length_spacing(trace), 200 * np.sin(np.pi / 14), rtol=0.03)
    assert spacing_uniformity(trace) < 0.03


def test_make_trace_of_static_path_repeats_the_point():
    trace = make_trace(np.tile([[12.5, 40.0]], (30, 1)))
    np.testing.assert_array_equal(trace, np.tile([[12.5, 40.0]], (8, 1)))
    assert spacing_uniformity(trace) == 0.0


def test_make_trace_few_points_keeps_corner():
    trace = make_trace([[0, 0], [10, 0], [10, 10]], 5)
    np.testing.assert_allclose(trace, [[0, 0], [5, 0], [10, 0], [10, 5], [10, 10]], atol=1e-5)


def test_make_trace_is_unit_free():
    path = semicircle() + 150
    np.testing.assert_allclose(make_trace(path / 300) * 300, make_trace(path), atol=1e-3)


def test_arc_length_order_and_spacing_checks_detect_bad_traces():
    curve = smooth_path(semicircle())
    good = make_trace(semicircle())
    assert is_arc_length_ordered(good, curve)
    gaps = arc_length_gaps_along(good, curve)
    np.testing.assert_allclose(gaps, gaps.mean(), rtol=1e-2)
    swapped = good[[0, 1, 2, 4, 3, 5, 6, 7]]
    assert not is_arc_length_ordered(swapped, curve)
    bunched = resample_arc_length(curve[: len(curve) // 4], 7)
    bunched = np.vstack([bunched, curve[-1:]])
    assert spacing_uniformity(bunched) > 1.0


def test_normalize_round_trip_and_convention():
    px = np.array([[0.0, 0.0], [64.0, 32.0], [-10.0, 300.0]])
    norm = normalize(px, (64, 128))  # (H, W): x / 128, y / 64; points outside are kept
    np.testing.assert_allclose(norm, [[0, 0], [0.5, 0.5], [-10 / 128, 300 / 64]], rtol=1e-6)
    np.testing.assert_allclose(denormalize(norm, (64, 128)), px, rtol=1e-6)
    np.testing.assert_allclose(normalize([[64, 64]], 128), [[0.5, 0.5]])


@pytest.mark.parametrize(
    "bad",
    [np.zeros((0, 2)), np.zeros((4, 3)), np.zeros(4), [[0, np.nan], [1, 1]]],
)
def test_bad_paths_raise(bad):
    with pytest.raises(ValueError, match="must have shape|non-finite"):
        make_trace(bad)


def test_bad_sizes_and_counts_raise():
    with pytest.raises(ValueError, match="n_points"):
        make_trace([[0, 0], [1, 1]], n_points=1)
    with pytest.raises(ValueError, match="size"):
        normalize([[1, 1]], (0, 10))


def test_draw_trace_colours_start_and_end_pixels():
    img = np.zeros((96, 128, 3), np.uint8)
    trace = normalize(resample_arc_length([[16.5, 48.5], [111.5, 48.5]], 8), (96, 128))
    out = draw_trace(img, trace)
    assert out.shape == img.shape and out is not img and img.max() == 0
    cols = trace_colors(8)
    # Pixel centres at the first / last points carry the start (blue) / end (red) colour.
    start, end = out[48, 16].astype(int), out[48, 111].astype(int)
    assert start[2] > start[0] and end[0] > end[2]
    np.testing.assert_array_equal(cols[0], [48, 18, 200])
    # The line is drawn between the points, off the line stays black.
    assert out[48, 64].any() and not out[10, 64].any()


def test_draw_trace_invalid_trace_leaves_image():
    img = np.full((32, 32, 3), 7, np.uint8)
    out = draw_trace(img, np.full((8, 2), np.nan))
    np.testing.assert_array_equal(out, img)
    with pytest.raises(ValueError, match="uint8"):
        draw_trace(img.astype(np.float32), np.zeros((8, 2)))
