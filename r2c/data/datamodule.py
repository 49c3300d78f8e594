"""LightningDataModule over a pair store: random crops and flips for training, whole frames for validation.

Batches carry uint8 tensors (4x less inter-process traffic than float); the LightningModule converts them to
float in [0, 1] on its device. A batch is a dict:
``input`` uint8 (B, 3, h, w), ``target`` uint8 (B, 3, h, w), ``mask`` bool (B, 1, h, w) True where the input pixel is
missing, ``reference`` uint8 (B, 3, h, w) the pair's reference frame (all zeros where the pair has none), ``index``
int64 (B,) the pair's index in its split (which pairs a process saw, e.g. under DDP). Crops and flips are the same
for all images of a pair (the reference is a frame of the same camera). With ``shading`` the input's valid pixels
first get the reference's shading, as ``RestorePipeline`` gives a reference-guided model at run time.
"""

from __future__ import annotations

from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch.utils.data import DataLoader, Dataset

from r2c.data.empty_split import empty_split_reason
from r2c.data.pair_store import PairStore
from r2c.errors import R2CError
from r2c.runtime.reference import usable_reference
from r2c.runtime.shading import correct_shading


def _chw(image: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, C) or bool (H, W) -> (C, H, W) tensor (C = 1 for a mask), contiguous."""
    if image.ndim == 2:
        image = image[:, :, None]
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


class StoreUnion:
    """Several pair stores read as one (index order: the stores in the order given), same interface as a split of
    :class:`PairStore` for :class:`PairDataset`: ``len``, ``[i]``, ``manifest`` (the first store's)."""

    def __init__(self, stores: list[PairStore]) -> None:
        self.stores = stores
        self.offsets = np.cumsum([0] + [len(s) for s in stores])
        self.manifest = stores[0].manifest

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"pair index {index} out of range for {len(self)} pairs")
        which = int(np.searchsorted(self.offsets, index, side="right")) - 1
        return self.stores[which][index - int(self.offsets[which])]


class ShareMix:
    """Two sets of pairs read as one, the second making up ``share`` of it (same interface as a split of
    :class:`PairStore`: ``len``, ``[i]``, ``manifest`` (the first set's)).

    Indices below ``len(primary)`` are the primary's pairs; the ``n = round(len(primary) * share / (1 - share))``
    indices after them map onto the secondary's pairs: evenly spread over it when it has more than n, repeated in
    turn when fewer. A shuffling loader therefore draws a secondary pair with probability ``share``. ``share`` 1
    is the secondary alone, 0 the primary alone.
    """

    def __init__(self, primary: PairStore | StoreUnion, secondary: PairStore | StoreUnion, share: float) -> None:
        if not 0.0 <= share <= 1.0:
            raise R2CError(f"data.mix_share is a share of training pairs in [0, 1], got {share}.")
        self.primary, self.secondary, self.share = primary, secondary, float(share)
        self.manifest = primary.manifest
        if share >= 1.0:
            self.n_primary, self.n_secondary = 0, len(secondary)
        else:
            self.n_primary = len(primary)
            self.n_secondary = round(self.n_primary * share / (1.0 - share)) if len(secondary) else 0

    def __len__(self) -> int:
        return self.n_primary + self.n_secondary

    def secondary_index(self, k: int) -> int:
        """The secondary pair behind mixed index ``n_primary + k``."""
        size = len(self.secondary)
        return k % size if self.n_secondary >= size else (k * size) // self.n_secondary

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"pair index {index} out of range for {len(self)} pairs")
        if index < self.n_primary:
            return self.primary[index]
        return self.secondary[self.secondary_index(index - self.n_primary)]


def open_split(root: str | list[str], split: str, references: bool = True) -> PairStore | StoreUnion:
    """One split of the store ``root``, or of several stores read as one (a list of folders); ``references``
    False skips reading the pairs' reference images."""
    if isinstance(root, str):
        return PairStore(root, split=split, references=references)
    if not root:
        raise R2CError("data.root is an empty list; give a pair store folder or a list of them.")
    stores = [PairStore(r, split=split, references=references) for r in root]
    sizes = {s[0]["input"].shape[:2] for s in stores if len(s)}
    if len(sizes) > 1:
        raise R2CError(f"the pair stores of data.root have different frame sizes {sorted(sizes)}; rebuild them at one.")
    return StoreUnion(stores)


class PairDataset(Dataset):
    """One split of a pair store as tensors; optional random square crop and flips (training only).

    crop: side of the random square crop in pixels, or None for whole frames (clamped to the frame size).
    Randomness comes from torch's generator, which Lightning seeds per worker (``seed_everything(workers=True)``),
    so a seeded run crops identically every time. shading: apply :func:`r2c.runtime.shading.correct_shading` to
    the input of pairs whose reference passes the runtime's agreement gate (the whole frame, before the crop), as
    ``RestorePipeline`` does.
    """

    def __init__(
        self, store: PairStore | StoreUnion | ShareMix, crop: int | None = None, hflip: bool = False,
        vflip: bool = False, shading: bool = False,
    ) -> None:
        self.store = store
        self.shading = shading
        self.crop = crop
        self.hflip = hflip
        self.vflip = vflip

    def __len__(self) -> int:
        return len(self.store)

    def __getitem__(self, index: int) -> dict[str, Any]:
        pair = self.store[index]
        reference, image = pair.get("reference"), pair["input"]
        if reference is None:
            reference = np.zeros_like(image)
        elif self.shading:
            valid = ~pair["mask"].astype(bool)
            # Only behind the runtime's agreement gate: a reference of another scene would shade the view wrongly.
            if usable_reference(image, valid, reference)[0] is not None:
                image = correct_shading(image, valid, reference)
        images = [_chw(image), _chw(pair["target"]), _chw(pair["mask"]), _chw(reference)]
        if self.crop is not None:
            h, w = images[0].shape[-2:]
            ch, cw = min(self.crop, h), min(self.crop, w)
            top = int(torch.randint(0, h - ch + 1, ()))
            left = int(torch.randint(0, w - cw + 1, ()))
            images = [t[:, top : top + ch, left : left + cw] for t in images]
        flip_dims = []
        if self.hflip and bool(torch.rand(()) < 0.5):
            flip_dims.append(2)
        if self.vflip and bool(torch.rand(()) < 0.5):
            flip_dims.append(1)
        if flip_dims:
            images = [t.flip(flip_dims) for t in images]
        x, y, m, r = (t.contiguous() for t in images)
        return {"input": x, "target": y, "mask": m, "reference": r, "index": index}


class R2CDataModule(L.LightningDataModule):
    """Train/val loaders over ``PairStore(root)`` (split by episode at build time).

    Args:
        root: the pair store folder (``r2c build-pairs --out``), or a list of them trained on as one.
        crop_size: side of the random training crops in pixels (clamped to the frame size, with a warning).
        batch_size: training batch size per process (the global batch is this times the number of processes).
        val_batch_size: validation batch size (whole frames; a store's frames share one size).
        num_workers: loader worker processes per training process (0 = load in the main process).
        hflip: random horizontal flips; the robot scenes are left/right symmetric enough for this to be safe.
        vflip: random vertical flips; off by default because tabletop views have a fixed up direction.
        max_val_pairs: validate on at most this many val pairs, evenly spread over the split (None = all).
        references: read the pairs' reference images; False for models without a reference input, which then
            skip one PNG decode per pair (batches carry zeros).
        shading: give each input whose reference passes the agreement gate the reference's shading first
            (:func:`r2c.runtime.shading.correct_shading`), as ``RestorePipeline`` does for reference-guided models;
            off by default so recipes before it train as they did.
        mix_root: a second pair store (or a list of them), e.g. posed-view pairs of real re-renders
            (``r2c build-pairs --shift-set`` / ``--sweep``), mixed into the training pairs of ``root`` by
            ``mix_share``; None (default): ``root``'s pairs alone.
        mix_share: share of training pairs drawn from ``mix_root`` (:class:`ShareMix`), in [0, 1]: 0 (default)
            trains on ``root`` alone (the demo-frame pairs), 1 on ``mix_root`` alone. Validation stays on
            ``root``'s val pairs, except at 1 (``mix_root``'s): judge runs on camera-shift views (``r2c eval``).
    """

    def __init__(
        self,
        root: str | list[str] = "datasets/examples-pairs",
        crop_size: int = 128,
        batch_size: int = 8,
        val_batch_size: int = 4,
        num_workers: int = 2,
        hflip: bool = True,
        vflip: bool = False,
        max_val_pairs: int | None = None,
        references: bool = True,
        shading: bool = False,
        mix_root: str | list[str] | None = None,
        mix_share: float = 0.0,
    ) -> None:
        super().__init__()
        if not 0.0 <= mix_share <= 1.0:
            raise R2CError(f"data.mix_share is a share of training pairs in [0, 1], got {mix_share}.")
        if mix_share > 0 and mix_root is None:
            raise R2CError(f"data.mix_share={mix_share} needs data.mix_root, the pair store to mix in.")
        if crop_size < 8 or batch_size < 1 or val_batch_size < 1 or num_workers < 0 or (max_val_pairs or 1) < 1:
            raise R2CError("data.crop_size must be >= 8, batch sizes and max_val_pairs >= 1 and num_workers >= 0.")
        self.save_hyperparameters()
        self.root = root
        self.crop_size = crop_size
        self.batch_size = batch_size
        self.val_batch_size = val_batch_size
        self.num_workers = num_workers
        self.hflip = hflip
        self.vflip = vflip
        self.max_val_pairs = max_val_pairs
        self.references = references
        self.shading = shading
        self.mix_root = mix_root
        self.mix_share = float(mix_share)
        self.train_set: PairDataset | None = None
        self.val_set: torch.utils.data.Dataset | None = None

    def check(self) -> None:
        """Open the store and check both splits; raises R2CError (missing, incomplete or empty store)."""
        if self.train_set is not None:
            return
        mixing = self.mix_root is not None and self.mix_share > 0
        train: PairStore | StoreUnion | ShareMix = open_split(self.root, "train", self.references)
        val = open_split(self.root, "val", self.references)
        checks = [(self.root, "train", train), (self.root, "val", val)]
        if mixing:
            assert self.mix_root is not None
            mix_train = open_split(self.mix_root, "train", self.references)
            checks.append((self.mix_root, "train", mix_train))
            if self.mix_share >= 1.0:
                val = open_split(self.mix_root, "val", self.references)
                checks = [(self.mix_root, "train", mix_train), (self.mix_root, "val", val)]
        for root, split, pairs in checks:
            if len(pairs) == 0:  # say why, from the manifest (the fix depends on it)
                m = pairs.manifest
                why = empty_split_reason(m.get("shards", []), m.get("skipped") or [], m.get("build") or {}, split)
                what, fix = why or ("its shards hold no pairs", "r2c build-pairs")
                word = "training" if split == "train" else "validation"
                raise R2CError(
                    f"pair store {root} has no {word} pairs: {what}; rebuild it (r2c build-pairs) with {fix}."
                )
        if mixing:
            sizes = {s[0]["input"].shape[:2] for s in (train, mix_train)}
            if len(sizes) > 1:
                raise R2CError(f"data.root and data.mix_root hold frames of different sizes {sorted(sizes)}; "
                               "rebuild them at one size (--size H W).")  # fmt: skip
            train = ShareMix(train, mix_train, self.mix_share)
        h, w = train[0]["input"].shape[:2]
        if self.crop_size > min(h, w):
            rank_zero_warn(f"data.crop_size={self.crop_size} exceeds the {h}x{w} frames; training on whole frames.")
        self.train_set = PairDataset(train, crop=self.crop_size, hflip=self.hflip, vflip=self.vflip,
                                     shading=self.shading)
        val_set = PairDataset(val, shading=self.shading)
        if self.max_val_pairs is not None and len(val) > self.max_val_pairs:
            keep = np.linspace(0, len(val) - 1, self.max_val_pairs).round().astype(int).tolist()
            self.val_set = torch.utils.data.Subset(val_set, keep)
        else:
            self.val_set = val_set

    def setup(self, stage: str) -> None:
        self.check()

    def _loader(self, dataset: Dataset, batch_size: int, train: bool) -> DataLoader:
        # Validation frames are few and whole: one worker at most leaves the cores to training.
        workers = self.num_workers if train else min(self.num_workers, 1)
        return DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=train,
            # Equal-sized training batches; never drop validation frames.
            drop_last=train and len(dataset) >= batch_size,
            num_workers=workers,
            persistent_workers=workers > 0,
            pin_memory=torch.cuda.is_available(),
        )

    def train_dataloader(self) -> DataLoader:
        self.check()
        assert self.train_set is not None
        return self._loader(self.train_set, self.batch_size, train=True)

    def val_dataloader(self) -> DataLoader:
        self.check()
        assert self.val_set is not None
        return self._loader(self.val_set, self.val_batch_size, train=False)
