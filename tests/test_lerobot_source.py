"""Frame reading: decoding and I/O failures become an unreadable-episode error, bugs do not; depth units are checked."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import r2c.data.lerobot_source as src
from r2c.data.lerobot_source import DepthSource, EpisodeReadError, EpisodeSource, read_depth, read_frames
from r2c.runtime.reproject import DepthUnitWarning

VIDEO = EpisodeSource(
    episode_index=4, length=3, camera="observation.images.front", kind="video", file="/data/ep4.mp4",
    from_timestamp=0.0, fps=10, data_file="/data/chunk-000/file-000.parquet",
)
IMAGE = EpisodeSource(
    episode_index=4, length=3, camera="observation.images.side", kind="image",
    file="/data/chunk-000/file-000.parquet", from_timestamp=0.0, fps=10, data_file="/data/chunk-000/file-000.parquet",
)


def raising(err: BaseException):
    def fail(*args, **kwargs):
        raise err

    return fail


def test_decoding_errors_name_the_episode(monkeypatch) -> None:
    import av

    for err in (av.error.InvalidDataError(1094995529, "Invalid data found"), FileNotFoundError("/data/ep4.mp4"),
                EOFError("truncated")):
        monkeypatch.setattr(src, "_decode_video", raising(err))
        with pytest.raises(EpisodeReadError, match=r"cannot read episode 4 from /data/ep4\.mp4"):
            list(read_frames(VIDEO, [0, 1], None))


def test_programming_errors_are_not_taken_for_unreadable_episodes(monkeypatch) -> None:
    # --on-error skip would otherwise drop every episode silently because of a bug.
    for err in (TypeError("unsupported operand"), AttributeError("no attribute 'numpy'"), KeyError("bug")):
        monkeypatch.setattr(src, "_decode_video", raising(err))
        with pytest.raises(type(err)):
            list(read_frames(VIDEO, [0, 1], None))


def test_a_frame_missing_from_the_parquet_is_unreadable_data(monkeypatch) -> None:
    monkeypatch.setattr(src, "_read_parquet_column", lambda path, key, ep: ([0, 1], [b"x", b"y"]))
    monkeypatch.setattr(src, "_decode_png", lambda cell, root, flags: np.zeros((4, 4, 3), np.uint8))
    assert len(list(read_frames(IMAGE, [0, 1], None))) == 2
    with pytest.raises(EpisodeReadError, match=r"frame 2 is not in file-000\.parquet"):
        list(read_frames(IMAGE, [0, 2], None))


@pytest.mark.parametrize(("unit", "warns"), [(None, True), ("mm", False)])
def test_image_depth_in_millimetres_read_as_metres_warns(monkeypatch, unit: str | None, warns: bool) -> None:
    depth = DepthSource("observation.depth.side", "image", IMAGE.file, 0.0, {}, unit)
    source = EpisodeSource(**{**IMAGE.__dict__, "depth": depth})
    monkeypatch.setattr(src, "_read_parquet_column", lambda path, key, ep: ([0], [b"png"]))
    monkeypatch.setattr(src, "_decode_png", lambda cell, root, flags: np.full((8, 8), 1200, np.uint16))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames = read_depth(source, [0], None)
    units = [w for w in caught if issubclass(w.category, DepthUnitWarning)]
    assert bool(units) == warns
    if warns:
        assert "observation.depth.side" in str(units[0].message)
    assert frames.shape == (1, 8, 8)
