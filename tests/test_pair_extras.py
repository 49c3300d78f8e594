"""Photometric camera differences, reference choice and multi-store training data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from r2c.data.datamodule import PairDataset, StoreUnion, open_split
from r2c.data.degrade import pair_rng
from r2c.data.pair_store import Pair, PairStore, write_manifest, write_shard
from r2c.data.photometric import PhotometricConfig, apply_photometric
from r2c.data.references import ReferenceConfig, draw_reference
from r2c.errors import R2CError


def _image(seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((48, 64, 3)) * 200 + 20).astype(np.uint8)


def test_photometric_changes_valid_pixels_only_and_is_seeded() -> None:
    image = _image()
    valid = np.ones((48, 64), bool)
    valid[10:20, 10:30] = False
    image[~valid] = 0
    always = PhotometricConfig(probability=1.0)
    a, pa = apply_photometric(image, valid, pair_rng(0, 1, 2, 4), always)
    b, pb = apply_photometric(image, valid, pair_rng(0, 1, 2, 4), always)
    np.testing.assert_array_equal(a, b)
    assert pa == pb and pa["photometric"] is True
    assert (a[~valid] == 0).all()  # holes stay black
    assert np.abs(a[valid].astype(int) - image[valid].astype(int)).mean() > 1.0
    never, params = apply_photometric(image, valid, pair_rng(0, 1, 2, 4), PhotometricConfig(probability=0.0))
    assert never is image and params == {"photometric": False}


def test_reference_kinds_follow_the_shares_and_fall_back() -> None:
    scenes = {0: "a", 1: "a", 2: "b", 3: "b"}
    lengths = dict.fromkeys(scenes, 10)
    config = ReferenceConfig()
    picks = [draw_reference(0, e, f, scenes, lengths, config) for e in scenes for f in range(50)]
    share = np.mean([p.kind == "same-scene" for p in picks])
    assert 0.6 < share < 0.8
    for (e, f), p in zip([(e, f) for e in scenes for f in range(50)], picks, strict=True):
        assert p == draw_reference(0, e, f, scenes, lengths, config)  # a pure function of (seed, episode, frame)
        if p.kind == "same-scene":
            assert p.episode_index != e and scenes[p.episode_index] == scenes[e]
        elif p.kind == "unrelated":
            assert scenes[p.episode_index] != scenes[e]
        if p.frame_index is not None:
            assert 0 <= p.frame_index < 10
    alone = draw_reference(0, 0, 0, {0: "a"}, {0: 10}, ReferenceConfig(same_scene=1.0, unrelated=0.0, none=0.0))
    assert alone.kind == "none" and alone.requested == "same-scene"


def _store(root: Path, size: tuple[int, int], episodes: int = 2) -> Path:
    shards = []
    for e in range(episodes):
        image = _image(e)[: size[0], : size[1]]
        pair = Pair(image, image, np.zeros(size, bool), {"split": "train" if e else "val", "episode_index": e,
                                                         "frame_index": 0, "seed": 0})  # fmt: skip
        write_shard(root, f"episode_{e:06d}", [pair])
        shards.append({"name": f"episode_{e:06d}", "count": 1, "episode_index": e, "split": pair.meta["split"]})
    write_manifest(root, shards, {}, {})
    return root


def test_several_stores_train_as_one(tmp_path: Path) -> None:
    a, b = _store(tmp_path / "a", (48, 64)), _store(tmp_path / "b", (48, 64), episodes=3)
    union = open_split([str(a), str(b)], "train")
    assert isinstance(union, StoreUnion) and len(union) == 1 + 2
    np.testing.assert_array_equal(union[1]["target"], PairStore(b, split="train")[0]["target"])
    item = PairDataset(union)[2]
    assert item["reference"].shape == (3, 48, 64) and int(item["reference"].max()) == 0  # no reference: zeros
    with pytest.raises(IndexError):
        union[3]
    c = _store(tmp_path / "c", (32, 32))
    with pytest.raises(R2CError, match="different frame sizes"):
        open_split([str(a), str(c)], "train")


def test_training_inputs_get_the_references_shading_as_at_run_time() -> None:
    smooth = np.repeat(np.repeat(_image(3)[:12, :16], 4, axis=0), 4, axis=1)  # 48x64, cell-sized patches
    target = (smooth // 2 + 60).astype(np.uint8)
    mask = np.zeros((48, 64), bool)
    mask[:, :12] = True
    darker = np.where(mask[..., None], 0, (target * 0.8).round()).astype(np.uint8)
    pairs = [
        {"input": darker, "target": target, "mask": mask, "reference": target},
        {"input": darker, "target": target, "mask": mask},  # no reference: nothing to take the shading from
        # another scene: it fails the runtime's agreement gate, so it shades nothing
        {"input": darker, "target": target, "mask": mask, "reference": np.full_like(target, 250)},
    ]
    plain, shaded = PairDataset(pairs), PairDataset(pairs, shading=True)

    def error(item: dict) -> float:
        valid = ~item["mask"][0]
        return float((item["input"].int() - item["target"].int()).abs()[:, valid].float().mean())

    assert error(shaded[0]) < 0.5 * error(plain[0])
    assert int(shaded[0]["input"][:, mask].max()) == 0  # holes stay black
    assert error(shaded[1]) == error(plain[1])
    assert error(shaded[2]) == error(plain[2])
