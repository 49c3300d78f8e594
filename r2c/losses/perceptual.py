"""VGG16 perceptual loss (the paper's L_per); weights from torchvision's cache or a named file, never downloaded."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from r2c.errors import R2CError

# torchvision's VGG16_Weights.IMAGENET1K_V1 file; kept as a literal so resolving the path needs no torchvision import.
VGG16_URL = "https://download.pytorch.org/models/vgg16-397923af.pth"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# VGG16 ("D") feature layout: channel counts and 'M' for the max-pools.
_VGG16_CFG: list[int | str] = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]


def vgg16_layer_names() -> list[str]:
    """Names of the modules of ``torchvision.models.vgg16().features`` in order: conv1_1, relu1_1, ..., pool5."""
    names, block, conv = [], 1, 0
    for item in _VGG16_CFG:
        if item == "M":
            names.append(f"pool{block}")
            block, conv = block + 1, 0
        else:
            conv += 1
            names += [f"conv{block}_{conv}", f"relu{block}_{conv}"]
    return names


def default_vgg16_path() -> Path:
    """Where torchvision caches the ImageNet VGG16 weights: ``torch.hub.get_dir()/checkpoints/vgg16-397923af.pth``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(VGG16_URL)


def resolve_vgg16_weights(path: str | os.PathLike[str] | None = None) -> Path:
    """The weight file to use (``path`` or torchvision's cache); raises R2CError when it does not exist."""
    file = Path(path).expanduser() if path else default_vgg16_path()
    if not file.is_file():
        where = "the recipe's model.vgg_weights_path" if path else "torchvision's cache"
        raise R2CError(
            f"the perceptual loss needs VGG16 ImageNet weights, which are not at {file} ({where}): download "
            f"{VGG16_URL} on a machine with internet and put it there, or set model.vgg_weights_path to the file "
            "(or model.lambda_per=0 to train without the perceptual loss)."
        )
    return file


class VGGPerceptualLoss(nn.Module):
    """sum_l a_l / N_l * ||phi_l(pred) - phi_l(target)||_1 with frozen ImageNet VGG16 features.

    pred, target: float (B, 3, H, W) RGB in [0, 1]; ImageNet mean/std normalisation is applied here. Returns a 0-d
    tensor. layers: VGG16 module names (``conv3_3`` is the feature *before* its ReLU, as in BasicSR; ``relu3_3`` after).
    N_l is the element count of a feature map, so each term is a mean absolute difference (averaged over the batch).
    ``weights[i]`` belongs to ``layers[i]`` in whatever order the layers are listed; a layer listed twice is refused.

    The VGG is held outside the module's registered children on purpose: it is not trained, not in ``state_dict``
    (checkpoints stay small and load without VGG weights), not seen by DDP or the optimiser, and follows the
    input's device on first use.
    """

    def __init__(
        self,
        layers: Sequence[str] = ("conv1_2", "conv2_2", "conv3_3", "conv4_3"),
        weights: Sequence[float] | None = None,
        weights_path: str | os.PathLike[str] | None = None,
    ) -> None:
        super().__init__()
        names = vgg16_layer_names()
        self.layers = list(layers)
        self.weights = [1.0] * len(self.layers) if weights is None else [float(w) for w in weights]
        if not self.layers or len(self.weights) != len(self.layers):
            raise R2CError(
                f"VGG perceptual loss needs one weight per layer, got layers {self.layers} and weights {self.weights}."
            )
        unknown = [name for name in self.layers if name not in names]
        if unknown:
            raise R2CError(f"unknown VGG16 layer(s) {', '.join(unknown)}; valid names: {', '.join(names)}.")
        twice = sorted({name for name in self.layers if self.layers.count(name) > 1}, key=names.index)
        if twice:
            raise R2CError(
                f"VGG perceptual loss layer(s) {', '.join(twice)} listed more than once; list each layer once with "
                "its weight."
            )
        self.weights_path = resolve_vgg16_weights(weights_path)
        # Network index -> weight, sorted by depth: _features yields maps in network order, whatever order the
        # user listed the layers in, so each weight must be keyed by its layer, not by its position in the list.
        self._index = dict(sorted((names.index(name), w) for name, w in zip(self.layers, self.weights, strict=True)))
        self._holder: list[nn.Sequential] = [self._load(max(self._index) + 1)]
        self._mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
        self._std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)

    def _load(self, depth: int) -> nn.Sequential:
        from torchvision.models.vgg import make_layers

        features = make_layers(_VGG16_CFG)[:depth]
        try:
            state = torch.load(self.weights_path, map_location="cpu", weights_only=True)
        except Exception as err:  # any unreadable file is the same user error
            raise R2CError(f"cannot read VGG16 weights from {self.weights_path} ({type(err).__name__}).") from err
        # Accept a whole torchvision VGG16 state dict ("features.N.*") or a features-only one ("N.*").
        state = {k.removeprefix("features."): v for k, v in state.items() if not k.startswith("classifier.")}
        wanted = features.state_dict().keys()
        missing = [k for k in wanted if k not in state]
        if missing:
            raise R2CError(f"{self.weights_path} is not a VGG16 state dict (missing {missing[0]}).")
        features.load_state_dict({k: state[k] for k in wanted}, strict=True)
        # torchvision's ReLUs are in-place: a deeper layer would overwrite a kept pre-ReLU map (conv3_3) with its
        # ReLU, so the loss would compare relu3_3 while saying conv3_3.
        for module in features:
            if isinstance(module, nn.ReLU):
                module.inplace = False
        features.eval().requires_grad_(False)
        return features

    @property
    def vgg(self) -> nn.Sequential:
        return self._holder[0]

    def _features(self, x: torch.Tensor) -> dict[int, torch.Tensor]:
        """Feature maps of the chosen layers, keyed by their index in ``self.vgg``."""
        x = (x - self._mean) / self._std
        out = {}
        for i, layer in enumerate(self.vgg):
            x = layer(x)
            if i in self._index:
                out[i] = x
        return out

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if self._mean.device != pred.device:
            self._holder[0] = self.vgg.to(pred.device)
            self._mean, self._std = self._mean.to(pred.device), self._std.to(pred.device)
        with torch.no_grad():
            target_feats = self._features(target.float())
        pred_feats = self._features(pred.float())
        total = pred.new_zeros((), dtype=torch.float32)
        for index, weight in self._index.items():
            total = total + weight * (pred_feats[index].float() - target_feats[index].float()).abs().mean()
        return total
