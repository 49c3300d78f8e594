"""An inference-only rewrite of a trained NAFNet that computes the same function with fewer, cheaper graph ops.

``fast_inference_net(net)`` returns a torch module with ``forward(image[, valid[, reference]])`` equal to
``net``'s up to float rounding (max |difference| ~1e-6 on [0, 1] images), built for ONNX Runtime's CPU provider,
where this small network is bound by memory traffic and per-op overhead rather than arithmetic:

- each LayerNorm2d's affine (weight, bias) is folded into the 1x1 convolution after it (``conv1``, ``conv4``),
  and ``beta``/``gamma`` into the 1x1 convolution before them (``conv3``, ``conv5``): two elementwise passes
  fewer per normalisation and per residual;
- each LayerNorm2d is computed as channel means of the NCHW tensor (``x - mean``, times the reciprocal square
  root of the mean square plus eps), which ONNX Runtime runs faster than ``LayerNormalization`` between two
  transposes for these small channel counts (the export of ``r2c export onnx`` keeps the standard op);
- each SimpleGate's two halves come from two convolutions of half the width (``conv1`` and the depthwise
  ``conv2``, ``conv4``), so no ``Slice`` copies the halves out of one tensor;
- each up-sampling (1x1 convolution + PixelShuffle(2)) is one ``ConvTranspose`` of kernel 2, stride 2;
- with ``pixel_unshuffle`` s > 1, the pixel-unshuffle of every input followed by ``intro`` (k x k) is one
  convolution of kernel s*k and stride s on the full-resolution inputs: no transposes of the inputs, and the
  global residual is added after the final pixel-shuffle, at full resolution;
- the in-graph hole fill (push-pull and reference composite) blends as ``b + m * (a - b)``: one pass fewer per
  blend than ``m * a + (1 - m) * b``.

The parameters keep no official names (they are re-arranged), so such a graph is for running, not for a warm
start: ``r2c.train.init_weights`` reads the float model it came from.
"""

from __future__ import annotations

import copy
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from r2c.model.nafnet import NAFBlock, NAFNet

REWRITES = (
    "fold-affine",
    "split-gates",
    "channel-mean-layernorm",
    "transposed-ups",
    "strided-intro",
    "full-res-residual",
    "fewer-pass-fill",
)


def _pre_affine(conv: nn.Conv2d, weight: torch.Tensor, bias: torch.Tensor) -> nn.Conv2d:
    """A 1x1 ``conv`` applied to ``weight * x + bias`` (per input channel), as one 1x1 convolution of x."""
    out = copy.deepcopy(conv)
    w = conv.weight.detach()[:, :, 0, 0]
    with torch.no_grad():
        out.bias.copy_(conv.bias.detach() + w @ bias.detach())
        out.weight.mul_(weight.detach().view(1, -1, 1, 1))
    return out


def _post_scale(conv: nn.Conv2d, scale: torch.Tensor) -> nn.Conv2d:
    """``conv`` followed by a per-output-channel ``scale`` ((1, C, 1, 1)), as one convolution."""
    out = copy.deepcopy(conv)
    s = scale.detach().flatten()
    with torch.no_grad():
        out.weight.mul_(s.view(-1, 1, 1, 1))
        out.bias.mul_(s)
    return out


def _half(conv: nn.Conv2d, part: int) -> nn.Conv2d:
    """The first (``part`` 0) or second (1) half of ``conv``'s output channels as a convolution of its own."""
    half = conv.out_channels // 2
    depthwise = conv.groups == conv.in_channels == conv.out_channels and conv.groups > 1
    out = nn.Conv2d(
        half if depthwise else conv.in_channels, half, conv.kernel_size, stride=conv.stride, padding=conv.padding,
        groups=half if depthwise else 1, bias=conv.bias is not None,
    )  # fmt: skip
    rows = slice(part * half, (part + 1) * half)
    with torch.no_grad():
        out.weight.copy_(conv.weight.detach()[rows])
        if conv.bias is not None:
            out.bias.copy_(conv.bias.detach()[rows])
    return out


class _LayerNormNoAffine(nn.Module):
    """Normalisation over the channels of each pixel of (N, C, H, W) float (biased variance, NAFNet's eps), no
    weight/bias, as channel means in NCHW: no transposes to and from channels-last around it."""

    def __init__(self, channels: int, eps: float) -> None:
        super().__init__()
        self.channels, self.eps = int(channels), float(eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        d = x - x.mean(dim=1, keepdim=True)
        return d * torch.rsqrt((d * d).mean(dim=1, keepdim=True) + self.eps)


class _FastBlock(nn.Module):
    """A NAFBlock with its affines folded and its gates split: (N, c, H, W) -> (N, c, H, W), same function."""

    def __init__(self, block: NAFBlock) -> None:
        super().__init__()
        self.norm1 = _LayerNormNoAffine(block.norm1.channels, block.norm1.eps)
        self.norm2 = _LayerNormNoAffine(block.norm2.channels, block.norm2.eps)
        conv1 = _pre_affine(block.conv1, block.norm1.weight, block.norm1.bias)
        conv4 = _pre_affine(block.conv4, block.norm2.weight, block.norm2.bias)
        self.conv1a, self.conv1b = _half(conv1, 0), _half(conv1, 1)
        self.conv2a, self.conv2b = _half(block.conv2, 0), _half(block.conv2, 1)
        self.conv4a, self.conv4b = _half(conv4, 0), _half(conv4, 1)
        self.sca = copy.deepcopy(block.sca)
        self.conv3 = _post_scale(block.conv3, block.beta)
        self.conv5 = _post_scale(block.conv5, block.gamma)

    def forward(self, inp: torch.Tensor) -> torch.Tensor:
        x = self.norm1(inp)
        x = self.conv2a(self.conv1a(x)) * self.conv2b(self.conv1b(x))
        y = inp + self.conv3(x * self.sca(x))
        x = self.norm2(y)
        return y + self.conv5(self.conv4a(x) * self.conv4b(x))


def _transposed_up(up: nn.Sequential) -> nn.ConvTranspose2d:
    """``Conv2d(c, 4c', 1, bias=False)`` + ``PixelShuffle(2)`` as ``ConvTranspose2d(c, c', 2, stride 2)``."""
    conv = up[0]
    cin, cout = conv.in_channels, conv.out_channels // 4
    out = nn.ConvTranspose2d(cin, cout, 2, stride=2, bias=False)
    # PixelShuffle reads input channel c * 4 + dy * 2 + dx into output pixel (2i + dy, 2j + dx) of channel c.
    weight = conv.weight.detach()[:, :, 0, 0].reshape(cout, 2, 2, cin).permute(3, 0, 1, 2)
    with torch.no_grad():
        out.weight.copy_(weight)
    return out


def _strided_intro(intro: nn.Conv2d, scale: int, channels: list[int]) -> nn.Conv2d:
    """``intro`` (k x k, padding (k-1)/2) on the pixel-unshuffled inputs as one convolution of the full-resolution
    inputs (concatenated, ``channels`` each): kernel s*k, stride s, padding s*(k-1)/2."""
    k = intro.kernel_size[0]
    pad = intro.padding[0]
    parts, offset = [], 0
    for c in channels:
        # pixel_unshuffle's channel c * s * s + dy * s + dx holds pixel (s*i + dy, s*j + dx) of channel c.
        w = intro.weight.detach()[:, offset : offset + c * scale * scale]
        w = w.reshape(intro.out_channels, c, scale, scale, k, k).permute(0, 1, 4, 2, 5, 3)
        parts.append(w.reshape(intro.out_channels, c, k * scale, k * scale))
        offset += c * scale * scale
    out = nn.Conv2d(sum(channels), intro.out_channels, k * scale, stride=scale, padding=pad * scale)
    with torch.no_grad():
        out.weight.copy_(torch.cat(parts, dim=1))
        out.bias.copy_(intro.bias.detach())
    return out


class FastNAFNet(nn.Module):
    """The rewritten network (see the module docstring): same inputs, outputs and padding as ``net``."""

    def __init__(self, net: NAFNet) -> None:
        super().__init__()
        net = net.float().eval()
        self.base = net  # the conditioning and padding (parameter-free) and the kept layers come from it
        self.config = net.config
        self.padder_size = net.padder_size

        def blocks(seq: nn.Sequential) -> nn.Sequential:
            return nn.Sequential(*[_FastBlock(b) for b in seq])

        self.encoders = nn.ModuleList(blocks(e) for e in net.encoders)
        self.middle_blks = blocks(net.middle_blks)
        self.decoders = nn.ModuleList(blocks(d) for d in net.decoders)
        self.ups = nn.ModuleList(_transposed_up(u) for u in net.ups)
        s = net.config.pixel_unshuffle
        channels = [net.config.img_channel] + [
            1 if name == "valid" else net.config.img_channel for name in net.config.inputs[1:]
        ]
        self.intro = _strided_intro(net.intro, s, channels) if s > 1 else net.intro

    def forward(
        self, inp: torch.Tensor, valid: torch.Tensor | None = None, reference: torch.Tensor | None = None
    ) -> torch.Tensor:
        """float (N, C, H, W) in [0, 1] (+ valid (N, 1, H, W), reference (N, C, H, W)) -> (N, C, H, W)."""
        net = self.base
        h, w = inp.shape[-2:]
        s = self.config.pixel_unshuffle
        base, extras = _condition(net, net._pad(inp), valid, reference)
        # With s > 1 ``intro`` is the strided convolution of the full-resolution inputs (see _strided_intro).
        x = self.intro(torch.cat([base, *extras], dim=1) if extras else base)
        skips = []
        for encoder, down in zip(self.encoders, net.downs, strict=True):
            x = encoder(x)
            skips.append(x)
            x = down(x)
        x = self.middle_blks(x)
        for decoder, up, skip in zip(self.decoders, self.ups, reversed(skips), strict=True):
            x = decoder(up(x) + skip)
        x = net.ending(x)
        # The global residual added after the pixel-shuffle, at full resolution: the same sums, and no
        # pixel-unshuffle (a transpose) of the input just for the residual.
        x = (F.pixel_shuffle(x, s) if s > 1 else x) + base
        return x[:, :, :h, :w]


def _blend(mask: torch.Tensor, inside: torch.Tensor, outside: torch.Tensor) -> torch.Tensor:
    """``mask * inside + (1 - mask) * outside`` in three elementwise passes instead of four."""
    return outside + mask * (inside - outside)


def _push_pull(image: torch.Tensor, valid: torch.Tensor, levels: int) -> torch.Tensor:
    """:func:`r2c.model.nafnet.push_pull_fill` with its per-level blend in fewer passes (same values)."""
    pyramid = [(image * valid, valid)]
    for _ in range(levels):
        pyramid.append((F.avg_pool2d(pyramid[-1][0], 2), F.avg_pool2d(pyramid[-1][1], 2)))
    weighted, weight = pyramid[-1]
    mean = weighted.sum(dim=(2, 3), keepdim=True) / weight.sum(dim=(2, 3), keepdim=True).clamp_min(1e-6)
    fill = mean.expand_as(weighted)
    for i, (weighted, weight) in enumerate(reversed(pyramid)):
        if i:
            fill = F.interpolate(fill, scale_factor=2.0, mode="nearest")
        known = (weight > 1e-6).to(weighted.dtype)
        fill = _blend(known, weighted / weight.clamp_min(1e-6), fill)
    return fill


def _condition(
    net: NAFNet, image: torch.Tensor, valid: torch.Tensor | None, reference: torch.Tensor | None
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``NAFNet._condition`` (the in-graph hole fill) with its blends in fewer passes; ``image`` is padded."""
    wanted = net.config.inputs
    if "valid" not in wanted:
        return image, []
    if valid is None:
        return net._condition(image, valid, reference)  # raises the model's own error
    valid = net._pad(valid.to(image.dtype))
    fill = _push_pull(image, valid, net.fill_levels)
    if "reference" not in wanted:
        return _blend(valid, image, fill), [valid]
    ref = torch.zeros_like(image) if reference is None else net._pad(reference.to(image.dtype))
    has_ref = (ref.flatten(1).amax(dim=1) > 0).to(image.dtype).view(-1, 1, 1, 1)
    return _blend(valid, image, _blend(has_ref, ref, fill)), [valid, ref]


def fast_inference_net(net: Any) -> FastNAFNet:
    """The inference rewrite of ``net`` (an ``r2c.model.NAFNet``), in eval mode; ``net`` is left unchanged."""
    if not isinstance(net, NAFNet):
        raise TypeError(f"expected an r2c NAFNet, got {type(net).__name__}")
    return FastNAFNet(copy.deepcopy(net)).eval()
