"""Reference shading correction of a re-render's valid pixels (r2c.runtime.shading)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from r2c.runtime.shading import ShadingConfig, correct_shading, shading_gain

SIZE = (96, 112)


def scene(seed: int = 0) -> np.ndarray:
    """A mid-grey textured frame (uint8 HxWx3), values well inside 0..255 so gains do not clip."""
    noise = np.random.default_rng(seed).random((SIZE[0] // 4, SIZE[1] // 4, 3)).astype(np.float32)
    texture = cv2.resize(noise, (SIZE[1], SIZE[0]), interpolation=cv2.INTER_CUBIC)
    return np.clip(70 + 110 * texture, 0, 255).astype(np.uint8)


def holes() -> np.ndarray:
    valid = np.ones(SIZE, dtype=bool)
    valid[:, :20] = False
    valid[60:80, 70:100] = False
    return valid


def shaded(image: np.ndarray, gain: np.ndarray, valid: np.ndarray) -> np.ndarray:
    out = np.clip(image.astype(np.float32) * gain[..., None], 0, 255).round().astype(np.uint8)
    return np.where(valid[..., None], out, 0).astype(np.uint8)


def test_a_fitting_reference_leaves_the_rerender_as_it_is() -> None:
    reference, valid = scene(), holes()
    rerender = np.where(valid[..., None], reference, 0).astype(np.uint8)
    np.testing.assert_array_equal(shading_gain(rerender, valid, reference), np.ones(SIZE, np.float32))
    np.testing.assert_array_equal(correct_shading(rerender, valid, reference), rerender)


def test_a_smooth_brightness_change_is_undone_and_holes_stay_black() -> None:
    reference, valid = scene(), holes()
    # The new view lights the left half 25 % darker, fading to 10 % brighter on the right.
    true_gain = np.tile(np.linspace(0.75, 1.1, SIZE[1], dtype=np.float32), (SIZE[0], 1))
    rerender = shaded(reference, true_gain, valid)
    corrected = correct_shading(rerender, valid, reference)
    error_before = np.abs(rerender.astype(int) - reference)[valid].mean()
    error_after = np.abs(corrected.astype(int) - reference)[valid].mean()
    assert error_after < 0.5 * error_before, (error_before, error_after)
    assert not corrected[~valid].any()


def test_moved_objects_in_the_reference_do_not_shade_the_view() -> None:
    reference, valid = scene(1), holes()
    rerender = np.where(valid[..., None], reference, 0).astype(np.uint8)
    moved = reference.copy()
    moved[10:30, 40:60] = 15  # a dark object, in the reference only, where the view is lit
    moved[50:54, 30:90] = np.clip(reference[50:54, 30:90].astype(int) - 30, 0, 255)  # its shadow, thinner than a cell
    corrected = correct_shading(rerender, valid, moved)
    assert np.abs(corrected.astype(int) - rerender)[valid].mean() < 0.5


def test_no_agreeing_pixel_means_no_correction_and_shapes_must_agree() -> None:
    reference, valid = scene(), holes()
    unrelated = np.full_like(reference, 250)
    rerender = np.where(valid[..., None], reference, 0).astype(np.uint8)
    np.testing.assert_array_equal(shading_gain(rerender, valid, unrelated), np.ones(SIZE, np.float32))
    gain = shading_gain(rerender, valid, reference, ShadingConfig(grid=3))
    assert gain.shape == SIZE and gain.dtype == np.float32
    with pytest.raises(ValueError, match="must agree"):
        shading_gain(rerender, valid[:, :10], reference)
