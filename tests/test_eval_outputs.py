"""`r2c eval` answers bad output paths and empty filters with one sentence, and a failed run leaves old results."""

from __future__ import annotations

from pathlib import Path

import pytest

from r2c.cli import main

SHIFTS = Path(__file__).resolve().parents[1] / "datasets" / "examples" / "shifts-mini"
QUICK = ["--family", "shift", "--displacements", "0.1"]


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip() and "view/s" not in line and "%|" not in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("r2c: error: ")
    return lines[0]


def folder_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_out_below_a_file_is_refused_before_any_view(tmp_path: Path, capsys, monkeypatch) -> None:
    def no_work(*args, **kwargs):
        raise AssertionError("evaluate() ran before --out was checked")

    monkeypatch.setattr("r2c.evaluation.evaluate.evaluate", no_work)
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    assert main(["eval", str(SHIFTS), *QUICK, "--out", str(plain / "eval")]) == 2
    assert "is a file, not a folder" in one_line(capsys.readouterr().err)
    assert main(["eval", str(SHIFTS), *QUICK, "--out", str(plain)]) == 2
    assert "exists and is not a folder" in one_line(capsys.readouterr().err)


def test_out_with_other_files_is_refused(tmp_path: Path, capsys) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    assert main(["eval", str(SHIFTS), *QUICK, "--out", str(out)]) == 2
    assert "notes.txt" in one_line(capsys.readouterr().err)
    assert (out / "notes.txt").read_text() == "keep me"


def test_failed_eval_leaves_the_previous_results_whole(tmp_path: Path, capsys, monkeypatch) -> None:
    out = tmp_path / "eval"
    assert main(["eval", str(SHIFTS), *QUICK, "--out", str(out)]) == 0
    before = folder_bytes(out)
    assert "summary.csv" in before and any(name.startswith("grids/") for name in before)

    import r2c.evaluation.evaluate as evaluate_module

    def fail_after_the_grids(rows, folder):  # grids are written, then the reports fail
        raise RuntimeError("disk full")

    monkeypatch.setattr(evaluate_module, "write_reports", fail_after_the_grids)
    with pytest.raises(RuntimeError, match="disk full"):
        main(["eval", str(SHIFTS), "--family", "shift", "--displacements", "0.0", "0.3", "--out", str(out)])
    assert folder_bytes(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval"]  # the staging folder is gone


def test_unknown_family_names_what_the_set_holds(capsys) -> None:
    assert main(["eval", str(SHIFTS), "--family", "nosuch"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "no family 'nosuch'" in line
    assert "shift at 0, 0.1, 0.3, 0.5, 0.9 m" in line and "orbit at" in line and "yawpitch at" in line


def test_missing_displacement_names_the_family_displacements(capsys) -> None:
    assert main(["eval", str(SHIFTS), "--family", "shift", "--displacements", "0.2"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "no shift views at 0.2 m" in line and "shift at 0, 0.1, 0.3, 0.5, 0.9 m" in line
    assert "orbit" not in line
    assert main(["eval", str(SHIFTS), "--displacements", "0.2"]) == 2
    line = one_line(capsys.readouterr().err)
    assert "no views at 0.2 m" in line and "distance at" in line


def test_model_folder_is_named_a_folder(tmp_path: Path, capsys) -> None:
    assert main(["eval", str(SHIFTS), *QUICK, "--model", str(tmp_path), "--out", str(tmp_path / "e")]) == 2
    line = one_line(capsys.readouterr().err)
    assert "is a folder" in line and "does not exist" not in line
