"""`r2c export policy`: a trained LeRobot policy, small enough to ship, in LeRobot's saved-policy format.

Copies the ``pretrained_model`` folder that ``lerobot-train`` writes (config, processor pipelines and their
normalisation statistics) and stores the weights in half precision (``from_pretrained`` loads them into the
float32 model). Optionally adds ``references/``: a few training-camera frames of the demonstration dataset, which
the rollout's reference-guided restorer and pose estimator need. The copy is written next to the destination
and swapped into place (r2c.atomic.replaced_folder), so an interrupted export leaves nothing half-written; a
destination that holds anything but an earlier export is refused, since the export replaces it whole.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from r2c.atomic import check_output_folder, default_mode, replaced_folder, writing
from r2c.errors import R2CError

REQUIRED = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")
SHIPPED = ("config.json", "model.safetensors")  # what marks a folder as an earlier export, safe to replace


def find_pretrained(path: Path) -> Path:
    """The saved-policy folder under a training run (``checkpoints/last/pretrained_model``) or ``path`` itself."""
    for candidate in (path, path / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"):
        if all((candidate / name).is_file() for name in REQUIRED):
            return candidate
    raise R2CError(f"{path} holds no saved LeRobot policy (config.json, model.safetensors and processor files).")


def half_precision(src: Path, dst: Path) -> tuple[int, int]:
    """Write ``src`` safetensors to ``dst`` with floating tensors in float16; returns (parameters, bytes)."""
    from safetensors.torch import load_file, save

    tensors = load_file(str(src))
    out = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in tensors.items()}
    data = save(out, metadata={"format": "pt", "r2c": "float16 copy of the trained float32 weights"})
    dst.write_bytes(data)  # not save_file: its full-disk error is a SafetensorError, not the OSError it is
    return sum(v.numel() for v in out.values()), dst.stat().st_size


def check_destination(dst: Path) -> None:
    """Refuse a ``dst`` the export would wrongly replace: anything but a new or empty folder or an earlier export
    (config.json and model.safetensors), since the export replaces the whole folder and everything in it."""
    check_output_folder(dst, "DIR")
    if dst.is_dir() and any(dst.iterdir()) and not all((dst / name).is_file() for name in SHIPPED):
        names = sorted(p.name for p in dst.iterdir())
        raise R2CError(
            f"{dst} is not an earlier policy export (no {' and '.join(SHIPPED)}) and holds "
            f"{', '.join(names[:3])}{', ...' if len(names) > 3 else ''}; the export replaces the whole folder, so "
            "choose a new or empty folder."
        )


def export_policy(src: Path, dst: Path, references: Path | None = None, count: int = 16) -> Path:
    """Export the policy under ``src`` to the folder ``dst`` (replaced as a whole; see check_destination)."""
    pretrained = find_pretrained(src)
    check_destination(dst)
    with writing(dst), replaced_folder(dst) as tmp:
        for item in pretrained.iterdir():
            if item.name not in ("model.safetensors", "train_config.json") and item.is_file():
                shutil.copy2(item, tmp / item.name)
        params, size = half_precision(pretrained / "model.safetensors", tmp / "model.safetensors")
        if references is not None:
            import cv2

            from r2c.data.reference_frames import EXTERNAL_CAMERA, load_reference_frames

            features = json.loads((pretrained / "config.json").read_text())["input_features"]
            # The external camera's size: r2c's key, else LeRobot's LIBERO key, else the first camera.
            cameras = [k for k, v in features.items() if v.get("type") == "VISUAL"]
            key = next((k for k in (EXTERNAL_CAMERA, "observation.images.image") if k in features), cameras[0])
            shape = features[key]["shape"]
            frames = load_reference_frames(references, (int(shape[1]), int(shape[2])), count)
            (tmp / "references").mkdir()
            for i, frame in enumerate(frames):
                ok, png = cv2.imencode(".png", np.ascontiguousarray(frame[:, :, ::-1]))
                if not ok:  # pragma: no cover
                    raise R2CError(f"OpenCV could not encode reference frame {i} for {dst}.")
                # Not cv2.imwrite: it answers a full disk with False, which would ship a folder without frames.
                (tmp / "references" / f"{i:03d}.png").write_bytes(png.tobytes())
        # LeRobot and safetensors write 0600 files; the export follows the umask like every r2c output.
        for path in tmp.rglob("*"):
            os.chmod(path, default_mode(folder=path.is_dir()))
    print(f"exported {params / 1e6:.2f} M parameters ({size / 1e6:.1f} MB, float16) -> {dst}")
    return dst


def main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="r2c export policy",
        description="Copy a LeRobot policy trained by lerobot-train into a shippable folder (float16 weights), "
        "optionally with training-camera reference frames.",
    )
    parser.add_argument("src", type=Path, help="training output folder, or its pretrained_model folder")
    parser.add_argument("dst", type=Path, help="folder to write (new, empty or an earlier export, which is replaced), "
                        "e.g. export/policy-libero")
    parser.add_argument("--references", type=Path, default=None, help="LeRobot dataset to take reference frames from")
    parser.add_argument("--count", type=int, default=16, help="reference frames to keep (default %(default)s)")
    args = parser.parse_args(list(argv))
    if args.count < 1:
        raise R2CError("--count must be at least 1.")
    export_policy(args.src, args.dst, args.references, args.count)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
