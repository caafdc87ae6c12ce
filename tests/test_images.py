import numpy as np
import pytest

from tracepolicy.images import (
    CONVENTIONS,
    from_upright,
    points_from_upright,
    points_to_upright,
    to_upright,
)


def _image(h=6, w=9, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_round_trip(convention):
    img = _image()
    assert np.array_equal(to_upright(from_upright(img, convention), convention), img)
    assert np.array_equal(from_upright(to_upright(img, convention), convention), img)


def test_raw_is_vertical_flip_and_rot180_is_upright_mirrored():
    upright = _image()
    raw = from_upright(upright, "raw")
    assert np.array_equal(raw, upright[::-1])
    # rot180 is defined from the raw render: raw rotated by 180 degrees.
    rot180 = np.rot90(raw, 2)
    assert np.array_equal(rot180, upright[:, ::-1])  # = upright mirrored left-right
    assert np.array_equal(to_upright(rot180, "rot180"), upright)
    assert np.array_equal(from_upright(upright, "rot180"), rot180)


def test_batches_and_grayscale_keep_leading_axes():
    stack = np.stack([_image(seed=s) for s in range(4)])  # (T, H, W, 3)
    out = to_upright(stack, "raw")
    assert out.shape == stack.shape
    for t in range(4):
        assert np.array_equal(out[t], stack[t][::-1])
    gray = _image()[..., 0]
    assert np.array_equal(to_upright(gray, "rot180"), gray[:, ::-1])
    assert out.flags["C_CONTIGUOUS"]


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_points_follow_the_pixels(convention):
    h, w = 6, 9
    upright = np.zeros((h, w), np.uint8)
    col, row = 2, 1
    upright[row, col] = 255
    other = from_upright(upright, convention)
    r, c = np.argwhere(other == 255)[0]
    centre_other = np.array([c + 0.5, r + 0.5])
    mapped = points_to_upright(centre_other, convention, h, w)
    np.testing.assert_allclose(mapped, [col + 0.5, row + 0.5])
    np.testing.assert_allclose(points_from_upright(mapped, convention, h, w), centre_other)


def test_points_outside_are_not_clipped():
    xy = np.array([[-3.0, 20.0]])
    np.testing.assert_allclose(points_to_upright(xy, "raw", 10, 10), [[-3.0, -10.0]])


def test_unknown_convention_is_named():
    with pytest.raises(ValueError, match="'flipped'.*upright, raw, rot180"):
        to_upright(_image(), "flipped")
    with pytest.raises(ValueError, match="shape"):
        to_upright(np.zeros(5), "raw")


def test_frames_and_policy_inputs_are_resized_by_one_function():
    import torch

    from tracepolicy.images import resize_frames, resize_images

    frames = np.random.default_rng(0).integers(0, 256, (5, 48, 40, 3), dtype=np.uint8)
    out = resize_frames(frames, 32, chunk=2)  # chunking changes nothing
    assert out.shape == (5, 32, 32, 3) and out.dtype == np.uint8
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float()
    direct = resize_images(x, 32).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1)
    np.testing.assert_array_equal(out, direct.numpy())
    np.testing.assert_array_equal(resize_frames(out, 32), out)  # the right size: unchanged
