"""The ``lerobot-normals`` command: one entry point, one module per subcommand.

Each subcommand module exposes ``main(argv: list[str] | None) -> int | None`` and parses its own
draccus config, so flags look like LeRobot's (``--dataset.root=...``). Modules are imported lazily
so ``lerobot-normals --help`` stays fast.

Bad input ends here, for every subcommand alike: a ``ValueError``, a missing or existing path, a
learned estimator's weights that cannot be downloaded, or a draccus parsing error (whose cause, our
own message naming the flag and the valid values, is printed instead of draccus' generic line) exits
with status 2 and one ``lerobot-normals <command>: error: ...`` paragraph, no traceback.
``LEROBOT_NORMALS_TRACEBACK=1`` re-raises instead, for debugging.
"""

from __future__ import annotations

import importlib
import os
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "annotate": (
        "lerobot_normals.scripts.annotate",
        "add observation.normal to a LeRobotDataset (writes a new one)",
    ),
    "generate": (
        "lerobot_normals.scripts.generate",
        "record scripted-expert demos of the sim insertion suite or Franka Kitchen",
    ),
    "augment": ("lerobot_normals.scripts.augment", "write a green-screen-augmented copy of a dataset"),
    "downsample": (
        "lerobot_normals.scripts.downsample",
        "downsample a recorded dataset (e.g. 30 Hz -> 6 Hz), composing deltas",
    ),
    "pretrain": (
        "lerobot_normals.scripts.pretrain",
        "self-supervised (BYOL) pretraining of a visuo_normal encoder",
    ),
    "study": ("lerobot_normals.scripts.study", "run the paper's comparison grid in simulation"),
    "demo": ("lerobot_normals.scripts.demo", "the main job on the embedded default (what `make demo` runs)"),
}


def _usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    rows = "\n".join(f"  {name:<{width}}  {help_}" for name, (_, help_) in SUBCOMMANDS.items())
    return f"usage: lerobot-normals <command> [--flags]\n\ncommands:\n{rows}\n\n`lerobot-normals <command> --help` lists a command's flags."


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"lerobot-normals: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(SUBCOMMANDS[name][0])
    try:
        result = module.main(rest)
    except Exception as err:  # noqa: BLE001  (classified below; anything else is re-raised)
        if report_user_error(name, err) is None:
            raise
        return 2
    return int(result or 0)


def report_user_error(command: str, err: BaseException) -> int | None:
    """For an error caused by the user's input (:func:`user_error`): print its one-paragraph message as
    ``lerobot-normals <command>: error: ...`` and return 2. None for a bug, or with
    ``LEROBOT_NORMALS_TRACEBACK=1``: the caller re-raises it."""
    message = user_error(err)
    if message is None or os.environ.get("LEROBOT_NORMALS_TRACEBACK", "") not in ("", "0"):
        return None
    print(f"lerobot-normals {command}: error: {message}", file=sys.stderr)
    return 2


def user_error(err: BaseException) -> str | None:
    """The one-paragraph message of an error caused by the user's input, or None for a bug."""
    import draccus

    from lerobot_normals.normals.estimators import WeightsDownloadError

    if isinstance(err, draccus.utils.ParsingError):
        cause = err.__cause__
        while isinstance(cause, draccus.utils.ParsingError) and cause.__cause__ is not None:
            cause = cause.__cause__
        return str(cause) if isinstance(cause, ValueError | TypeError) and str(cause) else str(err)
    if isinstance(
        err, ValueError | FileExistsError | FileNotFoundError | NotADirectoryError | WeightsDownloadError
    ):
        return str(err)
    return None


if __name__ == "__main__":
    sys.exit(main())
