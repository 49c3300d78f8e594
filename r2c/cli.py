"""The `r2c` command: a thin dispatcher over one module per subcommand.

Each subcommand module exposes ``main(argv: list[str]) -> int`` and builds its own argparse parser,
so importing the dispatcher stays cheap (no torch until a command needs it).
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from r2c.errors import R2CError

# name -> (module, one-line help). Modules are imported only when their command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "build-pairs": ("r2c.data.build_pairs_cli", "build degraded/target training pairs from a LeRobot dataset"),
    "train": ("r2c.train.cli", "train R2C from a YAML recipe (LightningCLI)"),
    "export": ("r2c.export.cli", "export a checkpoint for the runtime (r2c export onnx ...)"),
    "eval": ("r2c.evaluation.cli", "evaluate restoration on a camera-shift set"),
    "reference": ("r2c.data.reference_cli", "pick a reference frame for a live scene from a LeRobot dataset"),
    "pose": ("r2c.runtime.pose_cli", "the moved camera's pose: print a ChArUco board, solve it from two images"),
    "libero": ("r2c.libero.cli", "LIBERO tools: record demonstrations-like scenes, make camera-shift sets"),
    "bench": ("r2c.benchmarks.cli", "benchmarks that print figures (pairs, models, train, reproject, restore, etca)"),
    "demo": ("r2c.demo", "the main job on the bundled example data"),
}

# Top-level modules that come with an extra, not with the robot runtime (`pip install r2c`: numpy, OpenCV and
# ONNX Runtime only). A command that imports one of them without it says which extra to install.
EXTRA_MODULES: dict[str, str] = {
    **dict.fromkeys(
        ("torch", "torchvision", "lightning", "pytorch_lightning", "lightning_utilities", "torchmetrics", "lerobot",
         "jsonargparse", "wandb", "tensorboard", "onnx", "onnxscript", "av", "tqdm", "matplotlib", "yaml",
         "datasets", "pandas", "pyarrow", "huggingface_hub", "safetensors", "torchcodec", "PIL"),
        "toolkit",
    ),
    **dict.fromkeys(("libero", "robosuite", "mujoco", "bddl"), "toolkit,sim"),
}


def dispatch(prog: str, table: dict[str, tuple[str, str]], argv: Sequence[str]) -> int:
    """Run ``table[argv[0]]``'s ``main(argv[1:])``; print a command list on --help or no command."""
    argv = list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        width = max(len(name) for name in table)
        lines = [f"usage: {prog} COMMAND [ARGS...]", "", "commands:"]
        lines += [f"  {name:<{width}}  {text}" for name, (_, text) in table.items()]
        lines += ["", f"Run '{prog} COMMAND --help' for the options of a command."]
        if prog == "r2c":
            lines.append("Run 'r2c --version' for the installed version.")
        print("\n".join(lines))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in table:
        raise R2CError(f"unknown command '{name}' for {prog}; choose one of: {', '.join(table)}.")
    try:
        module = importlib.import_module(table[name][0])
        return int(module.main(rest) or 0)
    except ModuleNotFoundError as err:
        extra = EXTRA_MODULES.get((err.name or "").split(".")[0])
        if extra is None:
            raise
        needs = "the toolkit" if extra == "toolkit" else "the toolkit and the simulator"
        hint = f"pip install 'r2c[{extra}]'"
        raise R2CError(f"{prog} {name} needs {needs} (no module {err.name!r} here): {hint}") from err


def version() -> str:
    """The installed distribution's version (package metadata); the source tree's when r2c is not installed."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("r2c")
    except PackageNotFoundError:
        from r2c import __version__

        return __version__


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; user errors become one line on stderr and exit status 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["--version"], ["-V"]):
        print(f"r2c {version()}")
        return 0
    try:
        return dispatch("r2c", COMMANDS, argv)
    except R2CError as err:
        print(f"r2c: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        # The safety net for a write no command answered itself: a full or read-only disk is the user's to fix,
        # so one sentence naming the file, not a traceback. Any other OSError may be a bug: it stays loud.
        from r2c.atomic import WRITE_ERRNOS, write_error

        if err.errno not in WRITE_ERRNOS:
            raise
        print(f"r2c: error: {write_error(err.filename, err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("r2c: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
