"""A NAFNet one level shallower initialises a deeper one and keeps its function (r2c.model.deepen_state); one with
more blocks or a larger intro kernel initialises a slimmer one (r2c.model.slim_state)."""

from __future__ import annotations

import pytest
import torch

from r2c.errors import R2CError
from r2c.model import NAFNet, NAFNetConfig, deepen_state, load_image_weights, slim_state

REF = ("image", "valid", "reference")


def _random(net: NAFNet, seed: int) -> NAFNet:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.2)
    return net.eval()


def _inputs(h: int = 64, w: int = 64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(1)
    valid = (torch.rand(2, 1, h, w, generator=gen) > 0.3).float()
    return torch.rand(2, 3, h, w, generator=gen) * valid, valid, torch.rand(2, 3, h, w, generator=gen)


def test_deepened_network_computes_what_the_shallow_one_did_and_then_learns() -> None:
    shallow = _random(NAFNet(width=8, enc_blocks=(1, 2), middle_blocks=2, dec_blocks=(1, 1), inputs=REF), seed=0)
    deep = NAFNet(width=8, enc_blocks=(1, 2, 2), middle_blocks=1, dec_blocks=(1, 1, 1), inputs=REF)
    state = deepen_state(deep, shallow.state_dict())
    load_image_weights(deep, state)
    deep.eval()
    image, valid, reference = _inputs()
    with torch.no_grad():
        torch.testing.assert_close(deep(image, valid, reference), shallow(image, valid, reference))
    # The middle blocks moved to the deepest encoder level; the new up-projection starts at zero.
    torch.testing.assert_close(state["encoders.2.1.conv1.weight"], shallow.state_dict()["middle_blks.1.conv1.weight"])
    assert not state["ups.0.0.weight"].any()
    # Nothing is frozen at zero: one step moves the new up-projection.
    deep.train()
    deep(image, valid, reference).square().mean().backward()
    assert deep.ups[0][0].weight.grad.abs().sum() > 0


def test_other_state_dicts_are_returned_as_they_are() -> None:
    same = NAFNet(width=8, enc_blocks=(1, 2), middle_blocks=2, dec_blocks=(1, 1))
    state = same.state_dict()
    assert deepen_state(same, state).keys() == state.keys()
    # The deeper network's deepest level must hold as many blocks as the shallow one's middle.
    deep = NAFNet(width=8, enc_blocks=(1, 2, 1), middle_blocks=1, dec_blocks=(1, 1, 1))
    assert deepen_state(deep, state).keys() == state.keys()


def test_slimmed_network_keeps_the_shared_blocks_and_the_intro_centre() -> None:
    wide = _random(NAFNet(width=8, enc_blocks=(1, 2), middle_blocks=2, dec_blocks=(2, 1), inputs=REF), seed=0)
    slim = NAFNet(width=8, enc_blocks=(1, 1), middle_blocks=1, dec_blocks=(1, 1), inputs=REF, intro_kernel=1)
    state = slim_state(slim, wide.state_dict())
    load_image_weights(slim, state)
    source = wide.state_dict()
    assert not any(name.startswith(("encoders.1.1.", "middle_blks.1.", "decoders.0.1.")) for name in state)
    for name, value in slim.state_dict().items():
        if name != "intro.weight":
            torch.testing.assert_close(value, source[name])
    torch.testing.assert_close(slim.intro.weight, source["intro.weight"][:, :, 1:2, 1:2])
    # With the dropped blocks' residual branches at zero, the slim network computes what the wide one did
    # up to intro's outer taps: zero those too and the two agree.
    with torch.no_grad():
        for name in ("encoders.1.1", "middle_blks.1", "decoders.0.1"):
            block = wide.get_submodule(name)
            block.beta.zero_()
            block.gamma.zero_()
        centre = wide.intro.weight[:, :, 1, 1].clone()
        wide.intro.weight.zero_()
        wide.intro.weight[:, :, 1, 1] = centre
    image, valid, reference = _inputs()
    with torch.no_grad():
        torch.testing.assert_close(slim.eval()(image, valid, reference), wide(image, valid, reference))


def test_slim_state_leaves_a_foreign_layout_to_the_loader() -> None:
    slim = NAFNet(width=8, enc_blocks=(1, 1), middle_blocks=1, dec_blocks=(1, 1), intro_kernel=1)
    other_width = NAFNet(width=16, enc_blocks=(1, 2), middle_blocks=1, dec_blocks=(1, 1)).state_dict()
    with pytest.raises(R2CError, match="shape"):
        load_image_weights(slim, slim_state(slim, other_width))
    fewer = NAFNet(width=8, enc_blocks=(1,), middle_blocks=1, dec_blocks=(1,)).state_dict()
    assert slim_state(slim, fewer).keys() == fewer.keys()  # nothing to keep from: unchanged, refused by the loader
    with pytest.raises(R2CError, match="missing"):
        load_image_weights(slim, slim_state(slim, fewer))


@pytest.mark.parametrize("kernel", [0, 2, -1])
def test_intro_kernel_must_be_odd_and_positive(kernel: int) -> None:
    with pytest.raises(R2CError, match="intro_kernel"):
        NAFNetConfig(intro_kernel=kernel)
