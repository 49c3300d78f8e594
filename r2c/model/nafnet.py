"""NAFNet (Chen et al. 2022, "Simple Baselines for Image Restoration") and its named configurations.

The module layout and parameter names follow the official implementation (``intro``, ``encoders``, ``downs``,
``middle_blks``, ``ups``, ``decoders``, ``ending``; inside a block ``norm1``, ``conv1`` .. ``conv5``, ``sca``,
``norm2``, ``beta``, ``gamma``), so official checkpoints load with ``strict=True``.

Two deliberate differences from the official code, neither of which changes the numbers beyond float rounding:
- LayerNorm2d is ``F.layer_norm`` over a channels-last permute (the channel count is a Python int), which
  exports to the ONNX opset-17 ``LayerNormalization`` op instead of a decomposed ReduceMean/Pow/Sqrt graph.
- The blocks run at any input size: the input is zero-padded on the bottom/right to a multiple of 2**levels and
  the output is cropped back, as the official ``check_image_size`` does.

One addition, off (1) in the published configurations: ``pixel_unshuffle`` s > 1 folds each s x s patch into
channels before ``intro`` and unfolds after ``ending`` (a lossless space-to-depth), so every level runs at 1/s of
the resolution. On a CPU the full-resolution levels are memory-bound (LayerNorm, gates and layout copies over
large activations), so s = 2 makes a 224x224 frame ~4x faster at the same parameter count.

Conditioning (``inputs``): besides the re-rendered image, a model may take the re-render's valid mask and a
reference frame of the training camera (another moment of the same workspace). The holes of the image are then
filled inside the graph before the network sees it, with the reference where one is given and otherwise with a
push-pull fill of the valid pixels (mask-weighted averages over a pyramid), and the global residual is added to
that composite. A fresh network therefore returns the reference-filled (or push-pull-filled) re-render, a much
better starting point than black holes, and training only has to learn corrections. The extra channels only
widen ``intro``; every parameter keeps its official name, and :func:`load_image_weights` initialises the image
path from an official 3-channel checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from r2c.errors import R2CError


class LayerNorm2d(nn.Module):
    """Layer normalisation over the channels of each pixel of an NCHW tensor (biased variance, eps 1e-6).

    Same maths as the official custom autograd Function; written as ``F.layer_norm`` on an NHWC view so that
    autograd, autocast (layer_norm runs in fp32 under CUDA AMP) and the ONNX exporter all see a native op.
    """

    def __init__(self, channels: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.channels = int(channels)
        self.eps = float(eps)
        self.weight = nn.Parameter(torch.ones(self.channels))
        self.bias = nn.Parameter(torch.zeros(self.channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # A channels_last tensor permuted to NHWC is already contiguous, so this costs no copy there.
        y = F.layer_norm(x.permute(0, 2, 3, 1), (self.channels,), self.weight, self.bias, self.eps)
        return y.permute(0, 3, 1, 2)


class SimpleGate(nn.Module):
    """Split the channels in two halves and multiply them: (N, 2C, H, W) -> (N, C, H, W)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1, x2 = x.chunk(2, dim=1)
        return x1 * x2


class NAFBlock(nn.Module):
    """The NAFNet block: a gated depthwise-conv branch with simplified channel attention, then a gated FFN.

    ``beta`` and ``gamma`` scale the two residual branches and start at zero, so a fresh block is the identity.
    Shape-preserving: (N, c, H, W) -> (N, c, H, W).
    """

    def __init__(self, c: int, dw_expand: int = 2, ffn_expand: int = 2, drop_out_rate: float = 0.0) -> None:
        super().__init__()
        dw = c * dw_expand
        self.conv1 = nn.Conv2d(c, dw, 1, bias=True)
        self.conv2 = nn.Conv2d(dw, dw, 3, padding=1, groups=dw, bias=True)
        self.conv3 = nn.Conv2d(dw // 2, c, 1, bias=True)
        # Simplified channel attention: global average pool + 1x1 conv, no non-linearity (as in the paper).
        self.sca = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(dw // 2, dw // 2, 1, bias=True))
        self.sg = SimpleGate()
        ffn = c * ffn_expand
        self.conv4 = nn.Conv2d(c, ffn, 1, bias=True)
        self.conv5 = nn.Conv2d(ffn // 2, c, 1, bias=True)
        self.norm1 = LayerNorm2d(c)
        self.norm2 = LayerNorm2d(c)
        self.dropout1 = nn.Dropout(drop_out_rate) if drop_out_rate > 0 else nn.Identity()
        self.dropout2 = nn.Dropout(drop_out_rate) if drop_out_rate > 0 else nn.Identity()
        self.beta = nn.Parameter(torch.zeros((1, c, 1, 1)))
        self.gamma = nn.Parameter(torch.zeros((1, c, 1, 1)))

    def forward(self, inp: torch.Tensor) -> torch.Tensor:
        x = self.conv2(self.conv1(self.norm1(inp)))
        x = self.sg(x)
        x = x * self.sca(x)
        x = self.dropout1(self.conv3(x))
        y = inp + x * self.beta
        x = self.conv5(self.sg(self.conv4(self.norm2(y))))
        return y + self.dropout2(x) * self.gamma


@dataclass(frozen=True)
class NAFNetConfig:
    """Everything needed to rebuild a NAFNet: ``NAFNet(**asdict(config))``.

    width: channels after ``intro`` (doubles at each encoder level).
    enc_blocks / dec_blocks: NAFBlocks per encoder / decoder level (same length = number of levels L; the input is
    padded to a multiple of 2**L). middle_blocks: blocks at 1/2**L resolution. img_channel: 3 for RGB.
    pixel_unshuffle: space-to-depth factor s; the network runs on (s*s*img_channel)-channel images at 1/s of the
    resolution and the input is padded to a multiple of s * 2**L. 1 = the official architecture.
    intro_kernel: kernel size of ``intro`` (odd; 3 in the official architecture). 1 on pixel-unshuffled input
    maps each s x s patch to features on its own (the blocks' depthwise convolutions bring the context): at
    s = 4 it is a ninth of ``intro``'s arithmetic, its most expensive layer at 224x224.
    """

    width: int = 16
    enc_blocks: tuple[int, ...] = (1, 1, 2)
    middle_blocks: int = 2
    dec_blocks: tuple[int, ...] = (1, 1, 1)
    img_channel: int = 3
    pixel_unshuffle: int = 1
    inputs: tuple[str, ...] = ("image",)
    intro_kernel: int = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple(str(i) for i in self.inputs))
        if self.inputs not in INPUT_SETS:
            choices = "; ".join(", ".join(i) for i in INPUT_SETS)
            raise R2CError(f"NAFNet inputs must be one of: {choices}; got {', '.join(self.inputs) or 'none'}.")
        object.__setattr__(self, "enc_blocks", tuple(int(b) for b in self.enc_blocks))
        object.__setattr__(self, "dec_blocks", tuple(int(b) for b in self.dec_blocks))
        if len(self.enc_blocks) != len(self.dec_blocks):
            raise R2CError(
                f"NAFNet needs as many decoder levels as encoder levels, got enc_blocks={list(self.enc_blocks)} "
                f"and dec_blocks={list(self.dec_blocks)}."
            )
        blocks = (*self.enc_blocks, *self.dec_blocks, self.middle_blocks)
        if self.width < 1 or self.img_channel < 1 or self.pixel_unshuffle < 1 or any(b < 0 for b in blocks):
            raise R2CError(f"invalid NAFNet configuration {self.to_dict()}: sizes must be positive.")
        if self.intro_kernel < 1 or self.intro_kernel % 2 == 0:
            raise R2CError(f"NAFNet intro_kernel must be a positive odd number, got {self.intro_kernel}.")

    def to_dict(self) -> dict[str, Any]:
        """JSON/YAML-friendly dict (lists instead of tuples)."""
        d = asdict(self)
        d["enc_blocks"] = list(self.enc_blocks)
        d["dec_blocks"] = list(self.dec_blocks)
        d["inputs"] = list(self.inputs)
        return d

    @property
    def in_channels(self) -> int:
        """Channels the network sees per pixel before pixel-unshuffle: image, then mask (1), then reference (3)."""
        extra = {"image": 0, "valid": 1, "reference": self.img_channel}
        return self.img_channel + sum(extra[name] for name in self.inputs)


# What a model may take, in graph-input order. A reference needs the mask (it fills the holes the mask marks).
INPUT_SETS: tuple[tuple[str, ...], ...] = (("image",), ("image", "valid"), ("image", "valid", "reference"))


# Named configurations. The four published ones are the NAFNet paper's SIDD (denoising) and GoPro (deblurring)
# models; the r2c-* ones are this project's lightweight models for CPU and embedded use, where R2C runs once per
# control step next to the VLA:
# - r2c-lite: 3 levels, width 16, blocks (1,1,2)/2/(1,1,1), 0.44 M parameters, all at full resolution. ~50-60 ms
#   per 224x224 frame on a 2-core CPU; trains usefully on a CPU in an hour. The default preset of a recipe that
#   names none (export/r2c-lite-libero.onnx).
# - r2c-small: the SIDD layout at width 16 ([2,2,4,8]/12/[2,2,2,2], 7.3 M): a step up in capacity for a GPU-trained
#   R2C that still runs at ~130-230 ms on a CPU.
# - r2c-tiny: 2 levels, width 8; a few thousand parameters, for smoke tests and CI only (not a useful restorer).
# - r2c-fast: r2c-lite's layout on 2x2 pixel-unshuffled input (0.44 M). Same parameters, levels at half resolution:
#   ~15 ms per 224x224 frame on the 2-core CPU against ~50-60 ms for r2c-lite (``r2c bench restore``). The
#   real-time model the runtime ships (export/r2c-fast-libero.onnx).
# - r2c-fast-l: r2c-fast with a fourth level (blocks (1,1,2,2)/2/(1,1,1,1), 1.76 M): more context and capacity
#   at about the same CPU cost, because the added level runs at 1/32 of the input resolution.
# - r2c-fast-mask / r2c-fast-ref (and -l): the same networks taking the re-render's valid mask (image-only R2C
#   that knows where the holes are, filled in-graph by push-pull) and a reference frame of the training camera
#   (reference-guided R2C). Only ``intro`` widens: r2c-fast-ref has 0.45 M parameters.
# - r2c-fast4-ref: reference-guided R2C on 4x4 pixel-unshuffled input at width 24 (r2c-fast's blocks, 1.0 M): the
#   levels at a quarter of the input resolution, 0.63x r2c-fast-ref's ONNX Runtime time at 224x224 (11.8 against
#   18.7 ms on one thread of the 2-core CPU), for the 15 ms pipeline target.
# - r2c-fast4s-ref: r2c-fast4-ref slimmed where ONNX Runtime spends its time rather than its arithmetic: a 1x1
#   ``intro`` on the unshuffled patches, one block per encoder level and one middle block ((1,1,1)/1/(1,1,1),
#   0.65 M); 0.77x r2c-fast4-ref's rewritten graph at 224x224 (6.8 against 8.8 ms, 2 threads, interleaved). Warm
#   starts from a trained r2c-fast4-ref (:func:`slim_state`).
PRESETS: dict[str, NAFNetConfig] = {
    "sidd-w32": NAFNetConfig(32, (2, 2, 4, 8), 12, (2, 2, 2, 2)),
    "sidd-w64": NAFNetConfig(64, (2, 2, 4, 8), 12, (2, 2, 2, 2)),
    "gopro-w32": NAFNetConfig(32, (1, 1, 1, 28), 1, (1, 1, 1, 1)),
    "gopro-w64": NAFNetConfig(64, (1, 1, 1, 28), 1, (1, 1, 1, 1)),
    "r2c-small": NAFNetConfig(16, (2, 2, 4, 8), 12, (2, 2, 2, 2)),
    "r2c-lite": NAFNetConfig(16, (1, 1, 2), 2, (1, 1, 1)),
    "r2c-tiny": NAFNetConfig(8, (1, 1), 1, (1, 1)),
    "r2c-fast": NAFNetConfig(16, (1, 1, 2), 2, (1, 1, 1), pixel_unshuffle=2),
    "r2c-fast-l": NAFNetConfig(16, (1, 1, 2, 2), 2, (1, 1, 1, 1), pixel_unshuffle=2),
    "r2c-fast-mask": NAFNetConfig(16, (1, 1, 2), 2, (1, 1, 1), pixel_unshuffle=2, inputs=("image", "valid")),
    "r2c-fast-ref": NAFNetConfig(
        16, (1, 1, 2), 2, (1, 1, 1), pixel_unshuffle=2, inputs=("image", "valid", "reference")
    ),
    "r2c-fast-l-ref": NAFNetConfig(
        16, (1, 1, 2, 2), 2, (1, 1, 1, 1), pixel_unshuffle=2, inputs=("image", "valid", "reference")
    ),
    "r2c-fast4-ref": NAFNetConfig(
        24, (1, 1, 2), 2, (1, 1, 1), pixel_unshuffle=4, inputs=("image", "valid", "reference")
    ),
    "r2c-fast4s-ref": NAFNetConfig(
        24, (1, 1, 1), 1, (1, 1, 1), pixel_unshuffle=4, inputs=("image", "valid", "reference"), intro_kernel=1
    ),
}
DEFAULT_PRESET = "r2c-lite"


class NAFNet(nn.Module):
    """NAFNet image restorer: float (N, C, H, W) -> (N, C, H, W), same size, any H and W.

    ``forward(image, valid=None, reference=None)``: image float (N, C, H, W) in [0, 1]; valid float (N, 1, H, W),
    1 where the image pixel was re-rendered (needed when ``config.inputs`` has "valid"); reference float
    (N, C, H, W), a training-camera frame, all zeros for "no reference" (used when ``inputs`` has "reference").
    Predicts a residual added to the input (global skip; with a mask, to the in-graph hole fill), so a fresh
    network returns its (filled) input unchanged. No output clamp: callers clamp to [0, 1] for display and
    metrics, losses see the raw output.
    """

    def __init__(
        self,
        width: int = 16,
        enc_blocks: Sequence[int] = (1, 1, 2),
        middle_blocks: int = 2,
        dec_blocks: Sequence[int] = (1, 1, 1),
        img_channel: int = 3,
        pixel_unshuffle: int = 1,
        inputs: Sequence[str] = ("image",),
        intro_kernel: int = 3,
    ) -> None:
        super().__init__()
        self.config = NAFNetConfig(
            width, tuple(enc_blocks), middle_blocks, tuple(dec_blocks), img_channel, int(pixel_unshuffle),
            tuple(inputs), int(intro_kernel),
        )
        inner_channels = img_channel * self.config.pixel_unshuffle**2
        k = self.config.intro_kernel
        self.intro = nn.Conv2d(self.config.in_channels * self.config.pixel_unshuffle**2, width, k, padding=k // 2)
        self.ending = nn.Conv2d(width, inner_channels, 3, padding=1, bias=True)
        self.encoders = nn.ModuleList()
        self.decoders = nn.ModuleList()
        self.ups = nn.ModuleList()
        self.downs = nn.ModuleList()
        chan = width
        for num in self.config.enc_blocks:
            self.encoders.append(nn.Sequential(*[NAFBlock(chan) for _ in range(num)]))
            self.downs.append(nn.Conv2d(chan, 2 * chan, 2, 2))
            chan *= 2
        self.middle_blks = nn.Sequential(*[NAFBlock(chan) for _ in range(middle_blocks)])
        for num in self.config.dec_blocks:
            self.ups.append(nn.Sequential(nn.Conv2d(chan, chan * 2, 1, bias=False), nn.PixelShuffle(2)))
            chan //= 2
            self.decoders.append(nn.Sequential(*[NAFBlock(chan) for _ in range(num)]))
        self.padder_size = self.config.pixel_unshuffle * 2 ** len(self.encoders)
        # Push-pull halvings the padded size allows: the padding multiple's power of two.
        self.fill_levels = (self.padder_size & -self.padder_size).bit_length() - 1
        if "valid" in self.config.inputs:
            # A conditioned model starts as exactly its in-graph fill (reference or push-pull) of the holes.
            nn.init.zeros_(self.ending.weight)
            nn.init.zeros_(self.ending.bias)

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> NAFNet:
        """Build a named configuration (see ``PRESETS``), optionally overriding some of its fields."""
        return cls(**resolve_config(name, overrides).to_dict())

    def forward(
        self, inp: torch.Tensor, valid: torch.Tensor | None = None, reference: torch.Tensor | None = None
    ) -> torch.Tensor:
        h, w = inp.shape[-2:]
        s = self.config.pixel_unshuffle
        base, extras = self._condition(self._pad(inp), valid, reference)
        # Each input is unshuffled on its own, so the image path's channels come first in ``intro`` (as in an
        # official 3-channel model) and the conditioning channels after them.
        x_in = F.pixel_unshuffle(base, s) if s > 1 else base
        planes = [x_in] + [F.pixel_unshuffle(e, s) if s > 1 else e for e in extras]
        x = self.intro(torch.cat(planes, dim=1) if extras else x_in)
        skips = []
        for encoder, down in zip(self.encoders, self.downs, strict=True):
            x = encoder(x)
            skips.append(x)
            x = down(x)
        x = self.middle_blks(x)
        for decoder, up, skip in zip(self.decoders, self.ups, reversed(skips), strict=True):
            x = decoder(up(x) + skip)
        x = self.ending(x) + x_in
        if s > 1:
            x = F.pixel_shuffle(x, s)
        return x[:, :, :h, :w]

    def _condition(
        self, image: torch.Tensor, valid: torch.Tensor | None, reference: torch.Tensor | None
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """(the image the residual is added to, the conditioning planes), all padded like ``image``."""
        wanted = self.config.inputs
        if "valid" not in wanted:
            return image, []
        if valid is None:
            raise R2CError(f"this NAFNet takes {', '.join(wanted)}; the valid mask was not given.")
        valid = self._pad(valid.to(image.dtype))
        fill = push_pull_fill(image, valid, self.fill_levels)
        if "reference" not in wanted:
            return image * valid + fill * (1 - valid), [valid]
        ref = torch.zeros_like(image) if reference is None else self._pad(reference.to(image.dtype))
        # An all-black reference means "none": such holes get the push-pull fill instead.
        has_ref = (ref.flatten(1).amax(dim=1) > 0).to(image.dtype).view(-1, 1, 1, 1)
        hole_fill = has_ref * ref + (1 - has_ref) * fill
        return image * valid + hole_fill * (1 - valid), [valid, ref]

    def _pad(self, x: torch.Tensor) -> torch.Tensor:
        # Zero padding on the bottom/right like the official check_image_size; (-n) % p is 0 when n fits already.
        h, w = x.shape[-2:]
        pad_h = (-h) % self.padder_size
        pad_w = (-w) % self.padder_size
        return F.pad(x, (0, pad_w, 0, pad_h))


def push_pull_fill(image: torch.Tensor, valid: torch.Tensor, levels: int) -> torch.Tensor:
    """A smooth fill of the invalid pixels from the valid ones: (N, C, H, W), (N, 1, H, W) -> (N, C, H, W).

    Push: mask-weighted 2x2 averages, ``levels`` times (H and W must be multiples of 2**levels, as NAFNet's
    padding makes them). Pull: from the coarsest level up, every pixel without valid support takes the
    upsampled coarser value; what no level reaches gets the image's mean valid colour. Convolution-free, so it
    costs well under a millisecond at 224x224 and exports to plain ONNX pooling, resize and arithmetic ops.
    """
    pyramid = [(image * valid, valid)]
    for _ in range(levels):
        pyramid.append((F.avg_pool2d(pyramid[-1][0], 2), F.avg_pool2d(pyramid[-1][1], 2)))
    weighted, weight = pyramid[-1]
    mean = weighted.sum(dim=(2, 3), keepdim=True) / weight.sum(dim=(2, 3), keepdim=True).clamp_min(1e-6)
    fill = mean.expand_as(weighted)
    for i, (weighted, weight) in enumerate(reversed(pyramid)):
        if i:  # every level is exactly twice the size of the next coarser one
            fill = F.interpolate(fill, scale_factor=2.0, mode="nearest")
        known = (weight > 1e-6).to(weighted.dtype)
        fill = known * weighted / weight.clamp_min(1e-6) + (1 - known) * fill
    return fill


def load_image_weights(net: NAFNet, state_dict: Mapping[str, torch.Tensor]) -> None:
    """Initialise ``net`` from an image-only (e.g. official 3-channel) NAFNet state dict of the same layout.

    Every tensor is copied by its official name; ``intro.weight`` fills the image channels and the
    conditioning channels start at zero, so the result first behaves like the image-only model on the filled
    input. Raises R2CError when names or shapes do not match.
    """
    own = net.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    if missing or unexpected:
        raise R2CError(f"the state dict does not fit this NAFNet: missing {missing[:3]}, unexpected {unexpected[:3]}.")
    merged = {}
    for name, value in state_dict.items():
        target = own[name]
        # Only a narrower input side widens (the same outputs and kernel): anything else is refused below.
        widens = name == "intro.weight" and value.ndim == 4 and value.shape[1] < target.shape[1]
        if widens and (value.shape[0], *value.shape[2:]) == (target.shape[0], *target.shape[2:]):
            widened = torch.zeros_like(target)
            widened[:, : value.shape[1]] = value
            value = widened
        if value.shape != target.shape:
            raise R2CError(f"parameter {name} has shape {tuple(value.shape)}, this NAFNet needs {tuple(target.shape)}.")
        merged[name] = value
    net.load_state_dict(merged, strict=True)


def deepen_state(net: NAFNet, state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Fit the state dict of a NAFNet one level shallower than ``net`` to ``net``, keeping its function.

    The shallow network's middle blocks become ``net``'s deepest encoder level (``net.config.enc_blocks[-1]`` must
    equal their count), its ups and decoders shift one place down the lists, and ``net``'s new parts keep their
    own initialisation except the deepest up-projection, set to zero: the new level's output is then added as
    zero and the new decoder blocks start as the identity (zero ``beta``/``gamma``), so the deeper network first
    computes what the shallow one did and training grows the extra context from there. Any other state dict is
    returned unchanged (for :func:`load_image_weights` to accept or refuse).
    """
    levels = len(net.config.enc_blocks)
    has_level = {i: any(k.startswith(f"encoders.{i}.") for k in state_dict) for i in (levels - 2, levels - 1)}
    middle = {k.split(".")[1] for k in state_dict if k.startswith("middle_blks.")}
    if levels < 2 or has_level[levels - 1] or not has_level[levels - 2] or len(middle) != net.config.enc_blocks[-1]:
        return dict(state_dict)
    own = net.state_dict()
    deepened = dict(own)  # load_state_dict copies, so the live tensors can stand for the new parts
    for name, value in state_dict.items():
        first, _, rest = name.partition(".")
        if first == "middle_blks":
            name = f"encoders.{levels - 1}.{rest}"
        elif first in ("ups", "decoders"):
            index, _, tail = rest.partition(".")
            name = f"{first}.{int(index) + 1}.{tail}"
        deepened[name] = value
    for name in own:
        if name.startswith("ups.0."):
            deepened[name] = torch.zeros_like(own[name])
    return deepened


def slim_state(net: NAFNet, state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Fit the state dict of a NAFNet with more blocks per level, or a larger ``intro`` kernel, to ``net``.

    Each encoder level, the middle and each decoder level keep their first blocks (the later ones, residual
    branches, are dropped), and a larger ``intro`` kernel is cropped to its centre taps (the weights that read the
    pixel's own patch). The result is a good start for fine-tuning, not the same function. A state dict that
    already fits, or whose layout differs in any other way, is returned unchanged (for :func:`load_image_weights`
    to accept or refuse).
    """
    own = net.state_dict()
    blocks = ("encoders.", "decoders.", "middle_blks.")
    slimmed = {name: value for name, value in state_dict.items() if name in own or not name.startswith(blocks)}
    intro = slimmed.get("intro.weight")
    target = own.get("intro.weight")
    if intro is not None and target is not None and intro.shape[-1] > target.shape[-1]:
        trim = (intro.shape[-1] - target.shape[-1]) // 2
        slimmed["intro.weight"] = intro[..., trim : intro.shape[-2] - trim, trim : intro.shape[-1] - trim].clone()
    if set(slimmed) != set(own):
        return dict(state_dict)
    return slimmed


def resolve_config(net: str | Mapping[str, Any] | NAFNetConfig | None, overrides: Mapping[str, Any] | None = None
                   ) -> NAFNetConfig:
    """Turn a preset name, a dict (optionally with a ``preset`` key plus field overrides) or a config into a config.

    Unknown preset names and unknown keys raise R2CError with the valid choices.
    """
    if isinstance(net, NAFNetConfig):
        base: dict[str, Any] = net.to_dict()
        extra: dict[str, Any] = {}
    elif net is None or isinstance(net, str):
        base, extra = _preset_dict(net or DEFAULT_PRESET), {}
    elif isinstance(net, Mapping):
        extra = dict(net)
        preset = extra.pop("preset", None)
        # Without a preset, the dict must spell out the whole architecture (an empty dict means the default).
        no_preset: dict[str, Any] = {} if extra else _preset_dict(DEFAULT_PRESET)
        base = _preset_dict(preset) if preset is not None else no_preset
    else:
        raise R2CError(f"a NAFNet configuration must be a preset name or a mapping, got {type(net).__name__}.")
    extra.update(overrides or {})
    valid = {f.name for f in fields(NAFNetConfig)}
    unknown = sorted(set(extra) - valid)
    if unknown:
        raise R2CError(f"unknown NAFNet option(s) {', '.join(unknown)}; valid: preset, {', '.join(sorted(valid))}.")
    merged = {**base, **extra}
    missing = sorted(valid - set(merged) - {"img_channel", "pixel_unshuffle", "inputs", "intro_kernel"})
    if missing:
        raise R2CError(f"NAFNet configuration without a preset needs {', '.join(missing)}.")
    return NAFNetConfig(**merged)


def preset_name(config: NAFNetConfig) -> str | None:
    """The preset whose configuration equals ``config`` exactly, else None."""
    return next((name for name, cfg in PRESETS.items() if cfg == config), None)


def build_nafnet(net: str | Mapping[str, Any] | NAFNetConfig | None = None) -> NAFNet:
    """Build a NAFNet from a preset name, a ``{"preset": ..., <field>: ...}`` dict or a config."""
    return NAFNet(**resolve_config(net).to_dict())


def _preset_dict(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise R2CError(f"unknown NAFNet preset '{name}'; choose one of: {', '.join(PRESETS)}.")
    return PRESETS[name].to_dict()
