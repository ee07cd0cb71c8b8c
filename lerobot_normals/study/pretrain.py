"""Pretraining step (``--train.pretrain=byol``): self-supervised encoders for a cell, before its BC training.

Each cell's encoders are pretrained on that cell's own training demos with ``lerobot-normals
pretrain``, one per encoder the fusion has (rgb: RGB; normal: normals; early: the 6-channel one;
late: an RGB and a normal one), with the cell's seed, so seeds vary the pretraining too. One method
pretrains them all, or each modality its own (``--train.pretrain_by_modality='{rgb: dynamo}'``: the
paper's DynaMo for RGB beside BYOL for normals), or, in the kitchen study, each row its own
(``grid.KITCHEN_ROWS``: ``cell.methods``). Normals are
recomputed with the study's estimator (from the wrist depth for ``depth``, from the wrist RGB for a
learned one), as the policy computes its own, and the
augmented rows replace the green background in every view, as their policy training does. Encoders
are shared by the cells that need the same one (rgb and late fusion share the RGB encoder), kept in
``<work_dir>/pretrain/`` and reused when their settings and their method's recipe
(:attr:`~lerobot_normals.ssl.methods.SSLMethod.recipe`, recorded in the marker and in every cell's
``pretrain`` settings) match; a killed pretraining resumes. An encoder of an older recipe (e.g. DynaMo's
covariance term before recipe 2) is refused, not reused.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from lerobot_normals.study.grid import Cell
from lerobot_normals.study.markers import is_done, read_marker, write_marker
from lerobot_normals.study.subproc import python_module_cmd, run_logged

__all__ = [
    "FUSION_ENCODERS",
    "pretrain_settings",
    "modality_method",
    "cell_method",
    "method_options",
    "pretrain_dir",
    "cell_encoders",
    "pretrain_argv",
    "ensure_pretrained",
    "encoder_flags",
]

logger = logging.getLogger(__name__)

#: fusion -> (policy path field, pretraining modality) of each encoder it has
FUSION_ENCODERS: dict[str, tuple[tuple[str, str], ...]] = {
    "rgb": (("rgb_encoder_path", "rgb"),),
    "normal": (("normal_encoder_path", "normal"),),
    "early": (("rgb_encoder_path", "early"),),
    "late": (("rgb_encoder_path", "rgb"), ("normal_encoder_path", "normal")),
    "none": (),
    # LeRobot's ACT rows: their backbone is ACT's own, never pretrained by the study
    "act": (),
    "act_normal": (),
}


def pretrain_settings(train: Any, row_methods: Iterable[str] = ()) -> dict[str, Any] | None:
    """The recorded pretraining of a study's ``TrainOptions``; None for the paper's random init.

    ``row_methods``: the methods the study's kitchen rows fix (``grid.KITCHEN_ROWS``), whose recipes are
    recorded too."""
    if train.pretrain == "none":
        return None
    recorded = {
        "method": train.pretrain,
        "steps": train.pretrain_steps,
        "batch_size": train.pretrain_batch_size,
        "lr": train.pretrain_lr,
        "method_options": dict(train.pretrain_options),
    }
    if train.pretrain_by_modality:  # recorded only when given: studies from before it keep their settings
        recorded["modality_methods"] = dict(train.pretrain_by_modality)
    # the recipe of each method used (SSLMethod.recipe): cells trained on encoders of an older recipe
    # recorded none, so they no longer match and are never reused as this recipe
    recorded["recipes"] = {
        m: method_recipe(m)
        for m in sorted({train.pretrain, *recorded.get("modality_methods", {}).values(), *row_methods})
    }
    return recorded


def method_recipe(method: str) -> int:
    """The current recipe of ``method`` (:attr:`lerobot_normals.ssl.methods.SSLMethod.recipe`)."""
    from lerobot_normals.ssl.methods import method_recipe as recipe

    return recipe(method)


def modality_method(pretrain: dict[str, Any], modality: str) -> str:
    """The method that pretrains ``modality``'s encoders: its entry in ``modality_methods``, else ``method``."""
    return (pretrain.get("modality_methods") or {}).get(modality, pretrain["method"])


def method_options(pretrain: dict[str, Any], method: str) -> dict[str, Any]:
    """``method``'s options: the recorded ones given to every method, with those under its own name on top."""
    from lerobot_normals.ssl.methods import SSL_METHODS

    options = json.loads(json.dumps(pretrain.get("method_options") or {}))
    shared = {k: v for k, v in options.items() if k not in SSL_METHODS}
    return {**shared, **(options.get(method) or {})}


def pretrain_dir(
    work_dir: str | Path, cell: Cell, modality: str, dataset_root: str | Path, method: str
) -> Path:
    """``<work_dir>/pretrain/<dataset>/<method>-<modality>/seed<seed>``: one encoder per data, kind and seed."""
    data = Path(dataset_root).resolve().parent.name  # the dataset's directory under <work_dir>/data
    return Path(work_dir) / "pretrain" / data / f"{method}-{modality}" / f"seed{cell.seed}"


def cell_encoders(
    cell: Cell, work_dir: str | Path, dataset_root: str | Path, pretrain: dict[str, Any]
) -> list[tuple[str, str, Path]]:
    """(policy path field, modality, pretraining directory) of each of ``cell``'s encoders; a kitchen row's
    methods (``cell.methods``) come before the study's."""
    return [
        (
            field_name,
            modality,
            pretrain_dir(work_dir, cell, modality, dataset_root, cell_method(cell, pretrain, modality)),
        )
        for field_name, modality in FUSION_ENCODERS[cell.fusion]
    ]


def cell_method(cell: Cell, pretrain: dict[str, Any], modality: str) -> str:
    """The method pretraining ``cell``'s ``modality`` encoder: its row's (kitchen), else the study's."""
    return cell.methods.get(modality) or modality_method(pretrain, modality)


def pretrain_argv(
    cell: Cell, modality: str, dataset_root: str | Path, out_dir: str | Path, settings: Any
) -> list[str]:
    """The ``lerobot-normals pretrain`` flags of one of ``cell``'s encoders."""
    p = settings.pretrain
    method = cell_method(cell, p, modality)
    options = method_options(p, method)
    if cell.aug and modality != "normal":
        options["greenscreen_p"] = settings.greenscreen_p
    # the policy's input normalisation (--train.policy_options='{input_normalization: paper}') is the
    # pretraining's too: an encoder must see its inputs as the policy will. Added only when set, so the
    # flags (and the cache) of studies without it are unchanged.
    norm = (getattr(settings, "policy_options", None) or {}).get("input_normalization", "none")
    if norm != "none":
        if options.get("input_normalization", norm) != norm:
            raise ValueError(
                f"train.pretrain_options: input_normalization={options['input_normalization']!r} for {method}, "
                f"but train.policy_options has input_normalization={norm!r}; the encoders must be pretrained "
                "with the policy's: drop the one in pretrain_options"
            )
        options["input_normalization"] = norm
    argv = [
        f"--dataset.root={Path(dataset_root).resolve()}",
        "--dataset.repo_id=local/study",
        "--dataset.video_backend=pyav",
        f"--method={method}",
        f"--modality={modality}",
        f"--steps={p['steps']}",
        f"--batch_size={p['batch_size']}",
        f"--lr={p['lr']}",
        f"--seed={1000 + cell.seed}",
        f"--method_options={json.dumps(options)}",
        f"--output_dir={Path(out_dir).resolve()}",
        "--log_freq=50",
    ]
    if modality != "rgb":
        # no intrinsics: the frame reader takes the camera recorded with the data, as the policy does
        argv += [f"--normal_estimator={settings.estimator}", "--recompute_normals=true"]
        if settings.estimator_options:
            argv.append(f"--normal_estimator_options={json.dumps(settings.estimator_options)}")
    return argv


def ensure_pretrained(
    cell: Cell, work_dir: str | Path, dataset_root: str | Path, settings: Any, device: str = "cpu"
) -> dict[str, Path]:
    """{policy path field: encoder file} for ``cell``, pretraining each encoder on ``device`` unless it is
    done. The device goes to ``pretrain`` beside the recorded flags, not among them: an encoder made on
    one device is reused on another (the study's ``--device``)."""
    from lerobot_normals.ssl.pretrain import ENCODER_FILE

    out: dict[str, Path] = {}
    for field_name, modality, directory in cell_encoders(cell, work_dir, dataset_root, settings.pretrain):
        argv = pretrain_argv(cell, modality, dataset_root, directory / "run", settings)
        method = cell_method(cell, settings.pretrain, modality)
        recipe = method_recipe(method)
        if is_done(directory):
            recorded = read_marker(directory)
            if recorded.get("argv") != argv:
                raise ValueError(
                    f"pretrain {directory}: finished with other settings ({recorded.get('argv')}) than now ({argv}); "
                    "use a new --name (or --work_dir) for a study with other settings"
                )
            made = recorded.get("recipe", 1)  # encoders made before recipes were recorded are recipe 1
            if made != recipe:
                raise ValueError(
                    f"pretrain {directory}: its encoder is {method} recipe {made}, this code pretrains recipe "
                    f"{recipe} (see SSLMethod.recipe), so it is not reused as this one; use a new --name (or "
                    f"--work_dir) for a study of this recipe, or delete {directory} to pretrain it again"
                )
            logger.info("pretrain %s: done, reused", directory)
        else:
            resume = (directory / "run").exists()
            wall = run_logged(
                python_module_cmd(
                    "lerobot_normals.scripts.cli",
                    "pretrain",
                    *argv,
                    f"--resume={'true' if resume else 'false'}",
                    f"--device={device}",
                ),
                directory / "pretrain.log",
                what=f"pretrain {cell.id} {modality}",
            )
            write_marker(
                directory,
                {
                    "argv": argv,
                    "modality": modality,
                    "recipe": recipe,
                    "wall_s": wall,
                    "resumed": resume,
                    "encoder": str((directory / "run" / ENCODER_FILE).resolve()),
                },
            )
            logger.info(
                "pretrain %s %s: %d steps in %.0f s", cell.id, modality, settings.pretrain["steps"], wall
            )
        out[field_name] = Path(read_marker(directory)["encoder"])
    return out


def encoder_flags(paths: dict[str, Path]) -> list[str]:
    """The ``lerobot-train`` flags that load pretrained encoders."""
    return [
        "--policy.encoder_init=path",
        *(f"--policy.{k}={Path(v).resolve()}" for k, v in sorted(paths.items())),
    ]
