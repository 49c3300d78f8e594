"""Reference-guided and mask-aware R2C: the conditioned NAFNet, its export, the Restorer and the pipeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from r2c.errors import R2CError
from r2c.export.onnx_export import export_network
from r2c.model import PRESETS, NAFNet, build_nafnet
from r2c.model.nafnet import NAFNetConfig, load_image_weights, push_pull_fill
from r2c.runtime import Calibration, RestorePipeline, Restorer
from r2c.runtime.keep_valid import KEEP_VALID_BELOW
from r2c.runtime.shading import correct_shading


def _randomise(net: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.2)
    return net.eval()


def _inputs(n: int = 2, h: int = 37, w: int = 53, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    valid = (torch.rand(n, 1, h, w, generator=gen) > 0.35).float()
    image = torch.rand(n, 3, h, w, generator=gen) * valid
    reference = torch.rand(n, 3, h, w, generator=gen) * 0.9 + 0.05
    return image, valid, reference


def test_presets_declare_their_inputs() -> None:
    assert PRESETS["r2c-fast"].inputs == ("image",)
    assert PRESETS["r2c-fast-mask"].inputs == ("image", "valid")
    assert PRESETS["r2c-fast-ref"].inputs == ("image", "valid", "reference")
    assert PRESETS["r2c-fast4-ref"].inputs == ("image", "valid", "reference")
    assert PRESETS["r2c-fast4-ref"].pixel_unshuffle == 4
    with pytest.raises(R2CError, match="inputs must be one of"):
        NAFNetConfig(inputs=("image", "reference"))  # a reference fills the holes the mask marks: needs the mask


def test_fresh_reference_model_is_the_reference_fill() -> None:
    # Zero-initialised ending: valid pixels come back as they are, holes as the reference; with an all-black
    # reference ("none") the holes take the push-pull fill instead.
    net = build_nafnet("r2c-fast-ref").eval()
    image, valid, reference = _inputs()
    reference[1] = 0
    with torch.no_grad():
        out = net(image, valid, reference)
    hole = (valid == 0).expand(-1, 3, -1, -1)
    torch.testing.assert_close(out[~hole], image[~hole])
    torch.testing.assert_close(out[0][hole[0]], reference[0][hole[0]])
    filled = push_pull_fill(net._pad(image[1:]), net._pad(valid[1:]), net.fill_levels)[..., :37, :53]
    torch.testing.assert_close(out[1][hole[1]], filled[0][hole[1]])


def test_conditioning_changes_the_output_and_is_required() -> None:
    net = _randomise(build_nafnet("r2c-fast-ref"))
    image, valid, reference = _inputs()
    with torch.no_grad():
        a = net(image, valid, reference)
        b = net(image, valid, reference.flip(-1))
        c = net(image, valid, None)
    assert (a - b).abs().max() > 1e-3 and (a - c).abs().max() > 1e-3
    with pytest.raises(R2CError, match="valid mask was not given"):
        net(image)


def test_push_pull_fills_from_the_nearest_valid_support() -> None:
    image = torch.zeros(1, 3, 32, 32)
    image[..., :, :16] = 0.2
    image[..., :, 16:] = 0.8
    valid = torch.zeros(1, 1, 32, 32)
    valid[..., :, 2:4] = 1  # a strip on the dark side
    valid[..., :, 28:30] = 1  # and one on the bright side
    fill = push_pull_fill(image * valid, valid, 5)
    assert torch.all(fill >= 0.2 - 1e-6) and torch.all(fill <= 0.8 + 1e-6)
    assert float(fill[0, 0, 10, 0]) == pytest.approx(0.2, abs=1e-6)
    assert float(fill[0, 0, 10, 31]) == pytest.approx(0.8, abs=1e-6)
    torch.testing.assert_close(fill * valid, image * valid)


def test_image_weights_initialise_the_image_path() -> None:
    # With the conditioning channels' intro weights at zero, a reference model given an all-valid mask computes
    # exactly what the image-only model it came from computes.
    source = _randomise(build_nafnet("r2c-fast"))
    target = build_nafnet("r2c-fast-ref")
    load_image_weights(target, source.state_dict())
    image = torch.rand(1, 3, 32, 48)
    ones = torch.ones(1, 1, 32, 48)
    with torch.no_grad():
        torch.testing.assert_close(target.eval()(image, ones, torch.zeros_like(image)), source(image))
    with pytest.raises(R2CError, match="does not fit"):
        load_image_weights(target, build_nafnet("r2c-lite").state_dict() | {"extra": torch.zeros(1)})


@pytest.fixture(scope="module")
def ref_onnx(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, NAFNet]:
    net = _randomise(NAFNet(width=8, enc_blocks=(1, 1), middle_blocks=1, dec_blocks=(1, 1), pixel_unshuffle=2,
                            inputs=("image", "valid", "reference")))  # fmt: skip
    out = tmp_path_factory.mktemp("onnx") / "ref.onnx"
    report = export_network(net, out)
    assert max(report.errors.values()) < 1e-4
    assert report.metadata["inputs"] == ["image", "valid", "reference"]
    return out, net


def test_restorer_feeds_the_inputs_the_model_takes(ref_onnx: tuple[Path, NAFNet]) -> None:
    path, net = ref_onnx
    restorer = Restorer(path)
    assert restorer.inputs == ("image", "valid", "reference")
    rng = np.random.default_rng(0)
    valid = rng.random((45, 61)) > 0.3
    image = (rng.random((45, 61, 3)) * 255).astype(np.uint8) * valid[..., None]
    reference = (rng.random((45, 61, 3)) * 200 + 20).astype(np.uint8)
    out = restorer.restore(image, valid=valid, reference=reference)
    with torch.no_grad():
        expected = net(
            torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255,
            torch.from_numpy(valid)[None, None].float(),
            torch.from_numpy(reference).permute(2, 0, 1)[None].float() / 255,
        )
    expected_u8 = (expected.clamp(0, 1)[0].permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)
    assert np.abs(out.astype(int) - expected_u8.astype(int)).max() <= 1
    assert restorer.restore(image, valid=valid).shape == image.shape  # reference optional: "none"
    with pytest.raises(R2CError, match="valid mask"):
        restorer.restore(image)
    with pytest.raises(R2CError, match="reference is 10x10"):
        restorer.restore(image, valid=valid, reference=reference[:10, :10])
    with pytest.raises(R2CError, match="restore\\(\\) per image"):
        restorer.restore_batch([image])


def _textured_wall(seed: int) -> tuple[tuple[int, int], np.ndarray, np.ndarray, Calibration]:
    """A random-texture wall 1 m away seen by a camera moved 5 cm sideways: size, RGB, depth, calibration."""
    h, w = 40, 48
    k = np.array([[50.0, 0, (w - 1) / 2], [0, 50.0, (h - 1) / 2], [0, 0, 1]])
    move = np.eye(4)
    move[0, 3] = 0.05
    rgb = (np.random.default_rng(seed).random((h, w, 3)) * 255).astype(np.uint8)
    return (h, w), rgb, np.full((h, w), 1.0, np.float32), Calibration(k, k, move, (h, w))


def test_pipeline_passes_mask_and_reference(ref_onnx: tuple[Path, NAFNet]) -> None:
    path, _ = ref_onnx
    (h, w), rgb, depth, cal = _textured_wall(seed=1)
    without = RestorePipeline(path, cal)
    # The training camera's own view of the wall (holes aside) fits; something in it moved.
    rendered = without.rerender(rgb, depth)
    reference = np.where(rendered.valid[..., None], rendered.image, np.uint8(128))
    reference[5:12, 5:12] = 0
    with_ref = RestorePipeline(path, cal, reference=reference)
    a, b = with_ref.step(rgb, depth, return_intermediate=True), without.step(rgb, depth)
    assert (~a.valid).any() and not np.array_equal(a.image, b.image)
    assert a.reference_used and a.reference_agreement is not None and a.reference_agreement > 0.5
    assert not b.reference_used and b.reference_agreement is None
    # A reference of another scene does not fit the view: the gate keeps it out of the holes.
    with_ref.set_reference(np.full((h, w, 3), 90, np.uint8))
    c = with_ref.step(rgb, depth)
    assert not c.reference_used and c.reference_agreement < 0.5
    np.testing.assert_array_equal(c.image, b.image)
    with pytest.raises(R2CError, match="uint8 \\(40, 48, 3\\)"):
        with_ref.set_reference(reference[:, :10])


def test_pipeline_runs_the_same_step_with_and_without_a_second_thread(ref_onnx: tuple[Path, NAFNet]) -> None:
    path, _ = ref_onnx
    (h, w), rgb, depth, cal = _textured_wall(seed=4)
    serial = RestorePipeline(path, cal, parallel=False)
    rendered = serial.rerender(rgb, depth)
    # The training camera saw the wall 10 % brighter: the gate keeps it and the shading correction has work.
    brighter = np.clip(rendered.image.astype(np.float32) * 1.1, 0, 255).astype(np.uint8)
    fitting = np.where(rendered.valid[..., None], brighter, np.uint8(128))
    parallel = RestorePipeline(path, cal)
    used = []
    for reference in (fitting, np.full((h, w, 3), 90, np.uint8), None):  # kept, refused by the gate, none
        serial.set_reference(reference)
        parallel.set_reference(reference)
        a, b = serial.step(rgb, depth), parallel.step(rgb, depth)
        np.testing.assert_array_equal(b.image, a.image)
        assert (b.reference_used, b.reference_agreement) == (a.reference_used, a.reference_agreement)
        used.append(a.reference_used)
    assert used == [True, False, False]
    assert not np.array_equal(correct_shading(rendered.image, rendered.valid, fitting), rendered.image)
    assert parallel.parallel and not serial.parallel


def test_pipeline_gives_the_model_the_references_shading(ref_onnx: tuple[Path, NAFNet]) -> None:
    path, _ = ref_onnx
    _, rgb, depth, cal = _textured_wall(seed=3)
    rgb = rgb // 2 + 60  # mid-grey, so the brighter reference does not clip
    plain = RestorePipeline(path, cal, shading=None)
    rendered = plain.rerender(rgb, depth)
    # The training camera saw the wall 15 % brighter (another light direction); its holes hold something else.
    brighter = np.clip(rendered.image.astype(np.float32) * 1.15, 0, 255).astype(np.uint8)
    reference = np.where(rendered.valid[..., None], brighter, np.uint8(128))
    plain.set_reference(reference)
    shaded = RestorePipeline(path, cal, reference=reference)
    a, b = shaded.step(rgb, depth), plain.step(rgb, depth)
    assert a.reference_used and b.reference_used and not np.array_equal(a.image, b.image)
    expected = correct_shading(rendered.image, rendered.valid, reference)
    assert np.abs(expected.astype(int) - rendered.image)[rendered.valid].mean() > 10
    np.testing.assert_array_equal(a.image, shaded.restorer.restore(expected, valid=rendered.valid, reference=reference))
    with pytest.raises(R2CError, match="ShadingConfig"):
        RestorePipeline(path, cal, shading={"grid": 8})


def test_pipeline_falls_back_to_the_image_only_model_without_a_usable_reference(
    ref_onnx: tuple[Path, NAFNet],
) -> None:
    path, _ = ref_onnx
    shipped_mask = Path(__file__).resolve().parents[1] / "export" / "r2c-fast-mask-libero.onnx"
    (h, w), rgb, depth, cal = _textured_wall(seed=2)
    fallback = Restorer(shipped_mask)
    pipe = RestorePipeline(path, cal, fallback=fallback, reference=np.full((h, w, 3), 90, np.uint8))
    got = pipe.step(rgb, depth, return_intermediate=True)
    assert got.fallback_used and not got.reference_used
    # A 5 cm move leaves few holes: the image-only fallback's holes, the re-render's own valid pixels.
    assert 0 < (~got.valid).mean() < KEEP_VALID_BELOW
    model = fallback.restore(got.rerender, valid=got.valid)
    np.testing.assert_array_equal(got.image, np.where(got.valid[..., None], got.rerender, model))
    raw = RestorePipeline(path, cal, fallback=fallback, reference=pipe.reference, keep_valid_below=0.0)
    np.testing.assert_array_equal(raw.step(rgb, depth).image, model)
    with pytest.raises(R2CError, match="keep_valid_below"):
        RestorePipeline(path, cal, keep_valid_below=1.5)
    rendered = pipe.rerender(rgb, depth)
    pipe.set_reference(np.where(rendered.valid[..., None], rendered.image, np.uint8(128)))
    fitted = pipe.step(rgb, depth)
    assert fitted.reference_used and not fitted.fallback_used
    with pytest.raises(R2CError, match="image-only"):
        RestorePipeline(path, cal, fallback=path)


def test_training_starts_from_an_exported_model_or_any_weight_file(ref_onnx: tuple[Path, NAFNet],
                                                                  tmp_path: Path) -> None:
    from r2c.train import R2CModule
    from r2c.train.init_weights import read_weights

    path, net = ref_onnx
    own = net.state_dict()
    # The exported model's initialisers are the network's parameters, bit for bit.
    from_onnx = read_weights(path)
    assert sorted(from_onnx) == sorted(own)
    for name, value in own.items():
        torch.testing.assert_close(from_onnx[name], value, rtol=0, atol=0)
    module = R2CModule(net={"preset": None, **net.config.to_dict()}, init_weights=str(path))
    assert not torch.equal(module.net.intro.weight, net.intro.weight)  # read when training starts, not before
    module.setup("fit")
    for name, value in module.net.state_dict().items():
        torch.testing.assert_close(value, own[name], rtol=0, atol=0)
    # Lightning checkpoints (keys under "net.") and official NAFNet releases ("params") give the same dict.
    torch.save({"state_dict": {f"net.{k}": v for k, v in own.items()} | {"other.x": torch.zeros(1)}},
               tmp_path / "run.ckpt")
    torch.save({"params": own}, tmp_path / "official.pth")
    for name in ("run.ckpt", "official.pth"):
        assert sorted(read_weights(tmp_path / name)) == sorted(own), name
    (tmp_path / "broken.onnx").write_bytes(b"not a model")
    with pytest.raises(R2CError, match="cannot read initial weights"):
        read_weights(tmp_path / "broken.onnx")
    with pytest.raises(R2CError, match="does not exist"):
        read_weights(tmp_path / "missing.pth")
    # A network one level deeper starts from it and computes what it did (the new level enters as zero).
    deeper = {"preset": None, **net.config.to_dict(), "enc_blocks": [1, 1, 1], "dec_blocks": [1, 1, 1]}
    grown = R2CModule(net=deeper, init_weights=str(path))
    grown.check_ready()
    grown.setup("fit")
    image, valid, reference = _inputs(h=32, w=48)
    with torch.no_grad():
        torch.testing.assert_close(grown.net.eval()(image, valid, reference), net(image, valid, reference))
    # A file for another architecture is refused before any training.
    other = R2CModule(net="r2c-tiny", init_weights=str(path))
    with pytest.raises(R2CError, match=r"does not fit|has shape"):
        other.check_ready()
