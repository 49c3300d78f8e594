"""NAFNet: official sizes and names, LayerNorm2d maths and ONNX op, any input size, presets."""

from __future__ import annotations

import io

import pytest
import torch

from r2c.errors import R2CError
from r2c.model import PRESETS, NAFNet, NAFNetConfig, build_nafnet, preset_name, resolve_config
from r2c.model.nafnet import LayerNorm2d


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_published_parameter_counts() -> None:
    # The NAFNet paper's configurations; SIDD width 32 is the reference 29.16 M model.
    assert round(n_params(build_nafnet("sidd-w32")) / 1e6, 2) == 29.16
    assert round(n_params(build_nafnet("gopro-w32")) / 1e6, 2) == 17.11
    assert round(n_params(build_nafnet("r2c-lite")) / 1e6, 2) == 0.44


def test_official_parameter_names_load_strict() -> None:
    model = NAFNet(width=8, enc_blocks=(1, 2), middle_blocks=1, dec_blocks=(1, 1))
    keys = set(model.state_dict())
    for key in [
        "intro.weight", "ending.bias", "encoders.1.1.conv2.weight", "downs.0.weight", "downs.0.bias",
        "middle_blks.0.sca.1.weight", "ups.0.0.weight", "decoders.1.0.norm2.bias", "encoders.0.0.beta",
        "decoders.0.0.gamma", "middle_blks.0.norm1.weight",
    ]:
        assert key in keys
    assert "ups.0.0.bias" not in keys  # the official upsampling conv has no bias
    # A state dict from another instance with the same names loads strictly and gives the same output.
    other = NAFNet(width=8, enc_blocks=(1, 2), middle_blocks=1, dec_blocks=(1, 1))
    for p in other.parameters():
        torch.nn.init.normal_(p, std=0.05)
    model.load_state_dict(other.state_dict(), strict=True)
    x = torch.rand(1, 3, 20, 20)
    torch.testing.assert_close(model(x), other(x))


def official_layer_norm(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, eps: float) -> torch.Tensor:
    mu = x.mean(1, keepdim=True)
    var = (x - mu).pow(2).mean(1, keepdim=True)
    y = (x - mu) / (var + eps).sqrt()
    return weight.view(1, -1, 1, 1) * y + bias.view(1, -1, 1, 1)


def test_layer_norm_matches_official_maths() -> None:
    torch.manual_seed(0)
    norm = LayerNorm2d(6)
    torch.nn.init.normal_(norm.weight)
    torch.nn.init.normal_(norm.bias)
    x = torch.randn(2, 6, 5, 7) * 3 + 1
    torch.testing.assert_close(norm(x), official_layer_norm(x, norm.weight, norm.bias, 1e-6), atol=1e-5, rtol=1e-5)
    # channels_last inputs give the same answer.
    torch.testing.assert_close(norm(x.to(memory_format=torch.channels_last)), norm(x))


# A width-8, 2-level network on 2x2 pixel-unshuffled input: r2c-fast's structure at test size.
TINY_UNSHUFFLED = {"preset": "r2c-tiny", "pixel_unshuffle": 2}


@pytest.mark.parametrize("net", ["r2c-tiny", TINY_UNSHUFFLED])
@pytest.mark.parametrize("size", [(16, 16), (17, 30), (5, 3)])
def test_any_input_size_and_identity_at_init(size: tuple[int, int], net: object) -> None:
    model = build_nafnet(net).eval()
    x = torch.rand(2, 3, *size)
    with torch.no_grad():
        y = model(x)
    assert y.shape == x.shape
    # beta = gamma = 0 makes every block the identity; the rest is the global residual plus intro/ending convs.
    torch.nn.init.zeros_(model.ending.weight)
    torch.nn.init.zeros_(model.ending.bias)
    with torch.no_grad():
        torch.testing.assert_close(model(x), x)


def test_gradients_reach_every_parameter() -> None:
    model = build_nafnet("r2c-tiny")
    for block in model.modules():
        if hasattr(block, "beta"):
            torch.nn.init.constant_(block.beta, 0.1)
            torch.nn.init.constant_(block.gamma, 0.1)
    model(torch.rand(1, 3, 12, 12)).square().mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())


def test_pixel_unshuffle_runs_the_levels_at_half_resolution() -> None:
    model = build_nafnet(TINY_UNSHUFFLED).eval()
    assert model.padder_size == 8 and model.intro.weight.shape[1] == 12 and model.ending.weight.shape[0] == 12
    seen: list[tuple[int, ...]] = []
    model.intro.register_forward_hook(lambda _m, _i, out: seen.append(tuple(out.shape)))
    with torch.no_grad():
        model(torch.rand(1, 3, 32, 48))
    assert seen == [(1, 8, 16, 24)]
    # Same parameter names as the official layout; only intro/ending change their channel counts.
    plain = build_nafnet("r2c-tiny")
    assert list(model.state_dict()) == list(plain.state_dict())
    fast = PRESETS["r2c-fast"]
    assert fast.pixel_unshuffle == 2 and NAFNet(**fast.to_dict()).padder_size == 16
    with pytest.raises(R2CError, match="sizes must be positive"):
        NAFNetConfig(pixel_unshuffle=0)


def test_presets_and_config_round_trip() -> None:
    assert set(PRESETS) >= {"sidd-w32", "sidd-w64", "gopro-w32", "gopro-w64", "r2c-lite", "r2c-tiny"}
    cfg = resolve_config({"preset": "r2c-lite", "width": 24})
    assert cfg == NAFNetConfig(24, (1, 1, 2), 2, (1, 1, 1))
    assert preset_name(cfg) is None and preset_name(resolve_config("r2c-lite")) == "r2c-lite"
    model = NAFNet(**cfg.to_dict())
    assert model.config == cfg and model.padder_size == 8
    assert NAFNet.from_preset("gopro-w32").config == PRESETS["gopro-w32"]
    # A full architecture without a preset may leave out the optional fields.
    spelled = {"width": 8, "enc_blocks": [0, 1], "middle_blocks": 1, "dec_blocks": [0, 1]}
    assert resolve_config(spelled) == NAFNetConfig(8, (0, 1), 1, (0, 1), img_channel=3, pixel_unshuffle=1)
    with pytest.raises(R2CError, match="unknown NAFNet preset"):
        resolve_config("nope")
    with pytest.raises(R2CError, match="unknown NAFNet option"):
        resolve_config({"preset": "r2c-lite", "depth": 3})
    with pytest.raises(R2CError, match="as many decoder levels"):
        NAFNet(width=8, enc_blocks=(1, 1), dec_blocks=(1,))


@pytest.mark.parametrize("net", ["r2c-tiny", TINY_UNSHUFFLED])
def test_onnx_export_uses_layer_normalization(net: object) -> None:
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    model = build_nafnet(net).eval()
    for block in model.modules():
        if hasattr(block, "beta"):
            torch.nn.init.constant_(block.beta, 0.5)
            torch.nn.init.constant_(block.gamma, 0.5)
    buf = io.BytesIO()
    torch.onnx.export(
        model, (torch.rand(1, 3, 32, 32),), buf, opset_version=17, dynamo=False,
        input_names=["image"], output_names=["restored"],
        dynamic_axes={"image": {0: "n", 2: "h", 3: "w"}, "restored": {0: "n", 2: "h", 3: "w"}},
    )
    graph = onnx.load_from_string(buf.getvalue()).graph
    ops = [node.op_type for node in graph.node]
    assert ops.count("LayerNormalization") == 2 * sum(1 for m in model.modules() if hasattr(m, "beta"))
    session = ort.InferenceSession(buf.getvalue(), providers=["CPUExecutionProvider"])
    x = torch.rand(1, 3, 21, 34)  # not a multiple of 4: exercises the internal padding in the graph
    (out,) = session.run(None, {"image": x.numpy()})
    with torch.no_grad():
        torch.testing.assert_close(torch.from_numpy(out), model(x), atol=1e-5, rtol=1e-4)
