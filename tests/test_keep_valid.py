"""The re-render's valid pixels are kept after small moves when an image-only model restores the view."""

from __future__ import annotations

import numpy as np
import pytest

from r2c.runtime import keep_valid_pixels
from r2c.runtime.keep_valid import KEEP_VALID_BELOW


def _view(missing_share: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    valid = rng.random((30, 40)) >= missing_share
    rerender = (rng.random((30, 40, 3)) * 255).astype(np.uint8) * valid[..., None]
    restored = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    return rerender, valid, restored


def test_few_holes_keep_the_rerenders_valid_pixels_and_the_models_holes() -> None:
    rerender, valid, restored = _view(0.03)
    assert 0 < 1 - valid.mean() < KEEP_VALID_BELOW
    out = keep_valid_pixels(rerender, valid, restored)
    np.testing.assert_array_equal(out[valid], rerender[valid])
    np.testing.assert_array_equal(out[~valid], restored[~valid])


def test_many_holes_or_a_zero_share_leave_the_models_output() -> None:
    rerender, valid, restored = _view(0.3)
    assert keep_valid_pixels(rerender, valid, restored) is restored
    rerender, valid, restored = _view(0.03)
    assert keep_valid_pixels(rerender, valid, restored, below=0.0) is restored
    # The share is of missing pixels: a view with none missing keeps the re-render whole.
    full = np.ones_like(valid)
    np.testing.assert_array_equal(keep_valid_pixels(rerender, full, restored), rerender)


def test_mismatched_sizes_are_refused() -> None:
    rerender, valid, restored = _view(0.03)
    with pytest.raises(ValueError, match="share the image size"):
        keep_valid_pixels(rerender[:20], valid, restored)
    with pytest.raises(ValueError, match="share the image size"):
        keep_valid_pixels(rerender, valid[:, :10], restored)
