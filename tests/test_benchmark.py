"""`r2c libero benchmark`: the grid of cells, paired statistics and the summary of lerobot-eval results."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import pytest

from r2c.errors import R2CError
from r2c.libero.benchmark import BenchmarkConfig, Cell, eval_command, markdown_table, run, summarise
from r2c.libero.statistics import mcnemar_exact, wilson_interval


def _config(**kw: object) -> BenchmarkConfig:
    base = dict(policy="p", suite="libero_object", task_ids=(0, 1), episodes=4, shifts=(0.0, 0.5),
                views=("nominal", "raw", "rerender", "telea", "r2c-ref"), poses=("true",), size=64, camera_seed=0,
                seed=1000)  # fmt: skip
    base.update(kw)
    return BenchmarkConfig(**base)  # type: ignore[arg-type]


def _info(successes: dict[int, list[bool]]) -> dict:
    """An eval_info.json as lerobot-eval writes it (only the fields the summary reads)."""
    return {"per_task": [{"task_group": "libero_object", "task_id": t, "metrics": {"successes": s}}
                         for t, s in successes.items()]}  # fmt: skip


def test_mcnemar_counts_discordant_pairs_and_gives_the_exact_p() -> None:
    a = [True] * 8 + [False] * 2
    b = [False] * 8 + [False] * 2
    result = mcnemar_exact(a, b)
    assert (result["a_only"], result["b_only"]) == (8, 0)
    assert result["p"] == pytest.approx(2 / 2**8)
    assert mcnemar_exact([True, False], [True, False])["p"] == 1.0
    # Symmetric in its argument order, and never above 1.
    assert mcnemar_exact(b, a)["p"] == result["p"]
    assert mcnemar_exact([True, False], [False, True])["p"] == 1.0
    with pytest.raises(ValueError):
        mcnemar_exact([True], [True, False])
    lo, hi = wilson_interval(8, 10)
    assert lo < 0.8 < hi


def test_grid_runs_nominal_once_and_skips_estimated_poses_where_they_mean_nothing() -> None:
    cfg = _config(poses=("true", "estimated"))
    names = [c.name for c in cfg.cells()]
    assert names.count("nominal@0.0") == 1
    assert "raw@0.5" in names and "raw-est@0.5" not in names
    assert "r2c-ref-est@0.5" in names and "r2c-ref-est@0.0" not in names
    assert "rerender@0.0" in names  # the re-render's own cost at 0 m
    cmd = eval_command(cfg, Cell("r2c-ref", 0.5, "estimated"), Path("/tmp/x"))
    assert "--env.type=r2c_libero" in cmd and "--env.view=r2c-ref" in cmd and "--env.pose=estimated" in cmd
    assert "--env.task_ids=[0,1]" in cmd and "--env.observation_height=64" in cmd


def test_libero_plus_camera_families_are_columns_beside_the_shifts() -> None:
    cfg = _config(shifts=(0.5,), views=("nominal", "raw", "r2c-ref"), families=("orbit", "yawpitch"))
    names = [c.name for c in cfg.cells()]
    assert names == ["nominal@0.0", "raw@0.5", "r2c-ref@0.5", "raw@orbit", "r2c-ref@orbit", "raw@yawpitch",
                     "r2c-ref@yawpitch"]  # fmt: skip
    orbit = eval_command(cfg, Cell("r2c-ref", 0.0, "true", "orbit"), Path("/tmp/x"))
    assert "--env.camera_family=orbit" in orbit
    shift = eval_command(cfg, Cell("r2c-ref", 0.5), Path("/tmp/x"))
    assert not any(a.startswith("--env.camera_family") for a in shift)  # shift cells keep their command line
    infos = {n: _info({0: [True, False], 1: [True, True]}) for n in names}
    infos["raw@orbit"] = _info({0: [False, False], 1: [False, True]})
    summary = summarise(infos, cfg)
    assert summary["success"]["raw"] == {"0.5": 0.75, "orbit": 0.25, "yawpitch": 0.75}
    assert summary["mcnemar"]["r2c-ref vs raw"]["orbit"]["a_only"] == 2
    header = markdown_table(summary, cfg).splitlines()[0]
    assert header == "| view | 0.0 m | 0.5 m | orbit | yawpitch |"  # the nominal camera gets its column


def test_summary_pairs_episodes_of_views_at_the_same_shift() -> None:
    cfg = _config()
    infos = {
        "nominal@0.0": _info({0: [True] * 4, 1: [True, True, True, False]}),
        "raw@0.5": _info({0: [False] * 4, 1: [False] * 4}),
        "rerender@0.5": _info({0: [True, False, False, False], 1: [False] * 4}),
        "telea@0.5": _info({0: [True, True, False, False], 1: [False] * 4}),
        "r2c-ref@0.5": _info({0: [True] * 4, 1: [True, True, True, False]}),
    }
    summary = summarise(infos, cfg)
    assert summary["success"]["nominal"]["0.0"] == 0.875
    assert summary["success"]["raw"]["0.5"] == 0.0
    assert summary["per_task"]["r2c-ref"]["0.5"] == {"0": 1.0, "1": 0.75}
    test = summary["mcnemar"]["r2c-ref vs telea"]["0.5"]
    assert (test["a_only"], test["b_only"], test["n"]) == (5, 0, 8)
    assert test["p"] == pytest.approx(2 / 2**5)
    table = markdown_table(summary, cfg)
    assert "| r2c-ref |" in table and "r2c-ref vs rerender" in table


def test_failure_types_follow_what_the_simulator_saw(tmp_path: Path) -> None:
    pytest.importorskip("lerobot")
    from r2c.lerobot.libero_env import failure_kind
    from r2c.libero.benchmark import read_failures

    base = {"success": False, "target": "milk_1", "lifted": [], "placed": [], "pushed": []}
    assert failure_kind({**base, "success": True}) is None
    assert failure_kind({**base, "lifted": ["ketchup_1"]}) == "inconsistent"
    assert failure_kind({**base, "placed": ["ketchup_1"], "lifted": ["milk_1"]}) == "inconsistent"
    assert failure_kind({**base, "lifted": ["milk_1"]}) == "manipulation"
    assert failure_kind({**base, "pushed": ["milk_1"]}) == "manipulation"
    assert failure_kind(base) == "no-attempt"
    log = tmp_path / "episodes.jsonl"
    log.write_text('{"failure": "manipulation"}\n{"failure": null}\n{"failure": "no-attempt"}\n{"fail')
    assert read_failures(log) == {"manipulation": 1, "inconsistent": 0, "no-attempt": 1}


def test_finished_cells_are_not_run_again_and_other_settings_are_refused(tmp_path: Path) -> None:
    cfg = _config(views=("raw",), shifts=(0.5,))
    cell = tmp_path / "cells" / "raw@0.5"
    cell.mkdir(parents=True)
    (cell / "eval_info.json").write_text(json.dumps(_info({0: [True, False], 1: [False, False]})))
    summary = run(cfg, tmp_path, workers=1, quiet=True)  # would fail if it called lerobot-eval with policy "p"
    assert summary["success"]["raw"]["0.5"] == 0.25
    assert (tmp_path / "table.md").is_file() and (tmp_path / "benchmark.json").is_file()
    with pytest.raises(R2CError, match=r"other settings \(episodes\)"):
        run(_config(views=("raw",), shifts=(0.5,), episodes=9), tmp_path, workers=1, quiet=True)
    # The grid itself may grow: a new cell beside the finished one (here also finished, so nothing runs).
    more = tmp_path / "cells" / "telea@0.5"
    more.mkdir(parents=True)
    (more / "eval_info.json").write_text(json.dumps(_info({0: [True, True], 1: [True, False]})))
    grown = run(_config(views=("raw", "telea"), shifts=(0.5,)), tmp_path, workers=1, quiet=True)
    assert grown["success"]["raw"]["0.5"] == 0.25 and grown["success"]["telea"]["0.5"] == 0.75


def test_new_episodes_extend_a_grid_from_a_later_initial_state(tmp_path: Path) -> None:
    cell = Cell("r2c-ref", 0.5)
    assert not any(a.startswith("--env.first_state") for a in eval_command(_config(), cell, Path("/tmp/x")))
    assert "--env.first_state=10" in eval_command(_config(first_state=10), cell, Path("/tmp/x"))
    # A folder written before the setting existed reads as starting from state 0: it resumes, a later start does not.
    cfg = _config(views=("raw",), shifts=(0.5,))
    done = tmp_path / "cells" / "raw@0.5"
    done.mkdir(parents=True)
    (done / "eval_info.json").write_text(json.dumps(_info({0: [True, False], 1: [False, False]})))
    stamp = {k: v for k, v in json.loads(json.dumps(asdict(cfg))).items() if k != "first_state"}
    (tmp_path / "config.json").write_text(json.dumps(stamp))
    assert run(cfg, tmp_path, workers=1, quiet=True)["success"]["raw"]["0.5"] == 0.25
    with pytest.raises(R2CError, match=r"other settings \(first_state\)"):
        run(_config(views=("raw",), shifts=(0.5,), first_state=10), tmp_path, workers=1, quiet=True)


def test_the_env_config_refuses_a_negative_first_state() -> None:
    from r2c.lerobot.libero_config import R2CLiberoEnvConfig

    assert R2CLiberoEnvConfig(task="libero_object", first_state=10).gym_kwargs["first_state"] == 10
    with pytest.raises(R2CError, match="first_state must be 0 or more"):
        R2CLiberoEnvConfig(task="libero_object", first_state=-1)


def test_a_larger_camera_reaches_lerobot_eval_and_is_checked(tmp_path: Path) -> None:
    from r2c.lerobot.libero_config import R2CLiberoEnvConfig
    from r2c.libero.benchmark import main

    cell = Cell("r2c-ref", 0.5)
    assert not any("camera_height" in a for a in eval_command(_config(), cell, Path("/tmp/x")))
    cmd = eval_command(_config(camera_size=224), cell, Path("/tmp/x"))
    assert "--env.camera_height=224" in cmd and "--env.camera_width=224" in cmd
    cfg = R2CLiberoEnvConfig(task="libero_object", camera_height=224, camera_width=224)
    assert cfg.gym_kwargs["camera_height"] == 224 and cfg.gym_kwargs["camera_width"] == 224
    assert R2CLiberoEnvConfig(task="libero_object").gym_kwargs["camera_height"] is None
    for bad in (4, 0, True):
        with pytest.raises(R2CError, match=r"--env\.camera_width must be a whole number of pixels"):
            R2CLiberoEnvConfig(task="libero_object", camera_width=bad)  # type: ignore[arg-type]
    with pytest.raises(R2CError, match="--camera-size must be at least 8"):
        main(["--policy", "p", "--out", str(tmp_path / "b"), "--camera-size", "4"])
    # Another camera size is another benchmark: a finished folder refuses it.
    done = tmp_path / "cells" / "raw@0.5"
    done.mkdir(parents=True)
    (done / "eval_info.json").write_text(json.dumps(_info({0: [True, False], 1: [False, False]})))
    assert run(_config(views=("raw",), shifts=(0.5,)), tmp_path, workers=1, quiet=True)["success"]["raw"]["0.5"] == 0.25
    with pytest.raises(R2CError, match=r"other settings \(camera_size\)"):
        run(_config(views=("raw",), shifts=(0.5,), camera_size=224), tmp_path, workers=1, quiet=True)
