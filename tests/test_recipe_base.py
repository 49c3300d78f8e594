"""Recipes that continue another recipe (``base: OTHER.yaml``): the keys merge, bad chains are one sentence."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
import yaml

from r2c.cli import main as r2c_main
from r2c.errors import R2CError
from r2c.train.recipe import config_chain

REPO = Path(__file__).resolve().parents[1]


def test_a_continuation_changes_only_the_keys_it_lists(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from r2c.train.cli import R2CLightningCLI
    from r2c.train.recipe import config_args

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    shutil.copy(REPO / "recipes" / "smoke.yaml", tmp_path / "smoke.yaml")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "more.yaml").write_text(
        "base: ../smoke.yaml\nname: more\ntrainer:\n  max_steps: 7\nmodel:\n  lr: 15e-5\n"
    )
    (tmp_path / "last.yaml").write_text("base: sub/more.yaml\ndata:\n  root: [a, b]\n")  # a base of a base
    base = R2CLightningCLI([*config_args(tmp_path / "smoke.yaml"), "--log=none"]).config
    cfg = R2CLightningCLI([*config_args(tmp_path / "last.yaml"), "--log=none"]).config
    assert cfg.name == "more" and cfg.trainer.max_steps == 7
    assert cfg.model.lr == pytest.approx(1.5e-4)  # YAML 1.1 reads 15e-5 as text; the recipe parser as a float
    cfg = R2CLightningCLI([*config_args(tmp_path / "last.yaml"), "--log=none", "--model.lr=2e-4"]).config
    assert cfg.model.lr == 2e-4  # the command line still has the last word
    assert cfg.data.root == ["a", "b"]  # a list replaces the base's whole
    # Everything the continuations did not name is the base's.
    assert cfg.model.net == base.model.net and cfg.data.crop_size == base.data.crop_size
    assert cfg.trainer.gradient_clip_val == base.trainer.gradient_clip_val
    assert cfg.seed_everything == base.seed_everything


def test_bundled_continuations_resolve_to_their_base() -> None:
    continuations = [p for p in sorted((REPO / "recipes").glob("*.yaml")) if "base" in yaml.safe_load(p.read_text())]
    assert len(continuations) >= 5
    for recipe in continuations:
        chain = config_chain(recipe)
        assert len(chain) >= 2 and Path(chain[0]).is_file(), recipe
        assert "base" not in yaml.safe_load(Path(chain[0]).read_text())
        assert all("base" not in (yaml.safe_load(c) or {}) for c in chain[1:])


@pytest.mark.parametrize(
    ("files", "message"),
    [
        ({"a.yaml": "base: gone.yaml\n"}, "names the base gone.yaml"),
        ({"b.yaml": "name: x\n"}, "a.yaml does not exist"),
        ({"a.yaml": "base: b.yaml\n", "b.yaml": "base: a.yaml\n"}, "cycle of bases"),
        ({"a.yaml": "base: [b.yaml, c.yaml]\n"}, "must name one recipe file"),
        ({"a.yaml": "- trainer\n- model\n"}, "must be a mapping of sections"),
        ({"a.yaml": "trainer: [unclosed\n"}, "is not valid YAML"),
    ],
)
def test_a_broken_chain_is_one_sentence(tmp_path: Path, files: dict[str, str], message: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(R2CError, match=message):
        config_chain(tmp_path / "a.yaml")
    capsys.readouterr()
    assert r2c_main(["train", str(tmp_path / "a.yaml")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("r2c: error:")]
    assert len(lines) == 1 and message in lines[0]


def test_an_unknown_key_in_a_continuation_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copy(REPO / "recipes" / "smoke.yaml", tmp_path / "smoke.yaml")
    (tmp_path / "more.yaml").write_text("base: smoke.yaml\ndata:\n  rooot: x\n")
    capsys.readouterr()
    assert r2c_main(["train", str(tmp_path / "more.yaml")]) == 2
    assert "unknown recipe key data.rooot" in capsys.readouterr().err
