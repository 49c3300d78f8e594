"""Losses: the paper's formulas, gradients, and VGG weights that are loaded (never downloaded)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from r2c.errors import R2CError
from r2c.losses import CharbonnierLoss, ColorStatLoss, R2CLoss, VGGPerceptualLoss, default_vgg16_path, vgg16_layer_names


@pytest.fixture(scope="module")
def vgg_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A VGG16 state dict with random weights, torchvision's layout, cut after conv2_2 (enough for these tests)."""
    from torchvision.models.vgg import cfgs, make_layers

    torch.manual_seed(0)
    features = make_layers(cfgs["D"])[:9]
    path = tmp_path_factory.mktemp("vgg") / "vgg16-random.pth"
    torch.save({f"features.{k}": v for k, v in features.state_dict().items()}, path)
    return path


def test_charbonnier_formula() -> None:
    pred, target = torch.rand(2, 3, 5, 4), torch.rand(2, 3, 5, 4)
    expected = torch.sqrt((pred - target) ** 2 + 1e-6).mean()
    torch.testing.assert_close(CharbonnierLoss(eps=1e-3)(pred, target), expected)
    assert float(CharbonnierLoss(eps=1e-3)(target, target)) == pytest.approx(1e-3)


def test_color_stat_formula_by_hand() -> None:
    torch.manual_seed(1)
    pred, target = torch.rand(2, 3, 6, 7), torch.rand(2, 3, 6, 7)
    rho = 0.7
    per_image = []
    for b in range(2):
        mu = (pred[b].mean((1, 2)) - target[b].mean((1, 2))).abs().sum()
        sd = (pred[b].std((1, 2), correction=0) - target[b].std((1, 2), correction=0)).abs().sum()
        per_image.append((mu + sd) / 3 + rho * (pred[b] - target[b]).abs().sum() / pred[b].numel())
    expected = torch.stack(per_image).mean()
    torch.testing.assert_close(ColorStatLoss(rho)(pred, target), expected, atol=1e-5, rtol=1e-5)


def test_color_stat_sees_global_cast_and_survives_flat_images() -> None:
    target = torch.rand(1, 3, 8, 8)
    cast = target.clone()
    cast[:, 0] += 0.1
    assert float(ColorStatLoss(rho=0.0)(cast, target)) == pytest.approx(0.1 / 3, rel=1e-4)
    flat = torch.full((1, 3, 8, 8), 0.5, requires_grad=True)
    ColorStatLoss(1.0)(flat, torch.full((1, 3, 8, 8), 0.2)).backward()
    assert torch.isfinite(flat.grad).all()


def test_vgg_layer_names_match_torchvision() -> None:
    from torchvision.models.vgg import cfgs, make_layers

    names = vgg16_layer_names()
    layers = make_layers(cfgs["D"])
    assert len(names) == len(layers)
    for name, layer in zip(names, layers, strict=True):
        kind = {"conv": torch.nn.Conv2d, "relu": torch.nn.ReLU, "pool": torch.nn.MaxPool2d}[name.rstrip("0123456789_")]
        assert isinstance(layer, kind)
    assert names.index("conv3_3") == 14 and names.index("conv4_3") == 21


def test_perceptual_loss_against_manual_features(vgg_file: Path) -> None:
    loss = VGGPerceptualLoss(layers=("conv1_2", "relu2_1"), weights=(0.5, 2.0), weights_path=vgg_file)
    assert not list(loss.parameters()) and not loss.state_dict()  # frozen VGG kept out of checkpoints
    from torchvision.models.vgg import cfgs, make_layers

    features = make_layers(cfgs["D"])[:9]
    state = torch.load(vgg_file, weights_only=True)
    features.load_state_dict({k.removeprefix("features."): v for k, v in state.items()})
    for module in features:  # torchvision's in-place ReLUs would overwrite the kept conv1_2 map
        if isinstance(module, torch.nn.ReLU):
            module.inplace = False
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    pred, target = torch.rand(2, 3, 16, 16, requires_grad=True), torch.rand(2, 3, 16, 16)

    def feats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = (x - mean) / std
        a = features[:3](x)  # conv1_2 output, before its ReLU
        return a, features[3:7](a)  # relu1_2, pool1, conv2_1, relu2_1

    (pa, pb), (ta, tb) = feats(pred), feats(target)
    assert (pa < 0).any()  # conv1_2 is taken before its ReLU
    expected = 0.5 * (pa - ta).abs().mean() + 2.0 * (pb - tb).abs().mean()
    value = loss(pred, target)
    torch.testing.assert_close(value, expected, atol=1e-5, rtol=1e-5)
    value.backward()
    assert pred.grad is not None and pred.grad.abs().sum() > 0
    assert float(loss(target, target)) == 0.0


def test_missing_vgg_weights_name_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    assert default_vgg16_path() == tmp_path / "hub" / "checkpoints" / "vgg16-397923af.pth"
    with pytest.raises(R2CError, match=r"vgg16-397923af\.pth"):
        VGGPerceptualLoss()
    with pytest.raises(R2CError, match=r"not at .*nope\.pth"):
        VGGPerceptualLoss(weights_path=tmp_path / "nope.pth")
    # The torchvision cache location is used when no path is given.
    from torchvision.models.vgg import cfgs, make_layers

    default_vgg16_path().parent.mkdir(parents=True)
    torch.save(make_layers(cfgs["D"])[:5].state_dict(), default_vgg16_path())
    assert VGGPerceptualLoss(layers=("conv1_2",)).weights_path == default_vgg16_path()
    with pytest.raises(R2CError, match="not a VGG16 state dict"):
        VGGPerceptualLoss(layers=("conv3_3",))
    with pytest.raises(R2CError, match="unknown VGG16 layer"):
        VGGPerceptualLoss(layers=("conv9_9",))


def test_r2c_loss_combines_terms(vgg_file: Path) -> None:
    pred, target = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    full = R2CLoss(lambda_per=0.3, lambda_col=0.5, lambda_pix=2.0, rho=0.25, vgg_layers=("conv2_2",),
                   vgg_layer_weights=(1.0,), vgg_weights_path=str(vgg_file))
    parts = full.parts(pred, target)
    expected = 0.3 * parts["per"] + 0.5 * parts["col"] + 2.0 * parts["pix"]
    torch.testing.assert_close(parts["loss"], expected)
    torch.testing.assert_close(full(pred, target), expected)
    torch.testing.assert_close(parts["col"], ColorStatLoss(0.25)(pred, target))
    no_vgg = R2CLoss(lambda_per=0.0)  # needs no VGG weights at all
    assert no_vgg.per is None and "per" not in no_vgg.parts(pred, target)


def test_perceptual_weights_follow_their_layer_in_any_order(vgg_file: Path) -> None:
    pred, target = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    network_order = VGGPerceptualLoss(layers=("conv1_2", "conv2_2"), weights=(1.0, 0.0), weights_path=vgg_file)
    user_order = VGGPerceptualLoss(layers=("conv2_2", "conv1_2"), weights=(0.0, 1.0), weights_path=vgg_file)
    conv1_2_only = VGGPerceptualLoss(layers=("conv1_2",), weights=(1.0,), weights_path=vgg_file)
    expected = conv1_2_only(pred, target)
    assert float(expected) > 0
    torch.testing.assert_close(network_order(pred, target), expected)
    torch.testing.assert_close(user_order(pred, target), expected)
    mixed = VGGPerceptualLoss(layers=("conv2_2", "relu1_1", "conv1_2"), weights=(0.3, 2.0, 0.7), weights_path=vgg_file)
    by_layer = sum(w * VGGPerceptualLoss(layers=(name,), weights_path=vgg_file)(pred, target)
                   for name, w in (("conv2_2", 0.3), ("relu1_1", 2.0), ("conv1_2", 0.7)))
    torch.testing.assert_close(mixed(pred, target), by_layer)


def test_perceptual_refuses_a_layer_listed_twice(vgg_file: Path) -> None:
    with pytest.raises(R2CError, match="conv1_2 listed more than once") as err:
        VGGPerceptualLoss(layers=("conv1_2", "conv2_2", "conv1_2"), weights=(1.0, 1.0, 0.5), weights_path=vgg_file)
    assert "\n" not in str(err.value)
