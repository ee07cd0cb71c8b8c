"""Report: ``study.md`` (the paper's tables with our numbers beside theirs), ``study.json``, ``study.png``.

The paper's tables are real-robot results, 10 trials per cell. Ours pool every evaluation episode of a
cell over its training seeds and give a 95% Wilson interval, so a row's uncertainty is visible.
Paper table 1 (background changed at test time) maps to our ``heldout`` condition and table 2 (the
standard scene) to ``train``; "Visuo-Normal" rows are early fusion, as in the paper.

LeRobot's ACT rows (``act``, ``act_normal``) are no row of the paper's tables; they appear in the full
tables and plot, and in their own paired table, ACT with normals minus ACT without, seed by seed.
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lerobot_normals.fileio import atomic_write
from lerobot_normals.study.grid import ACT_FUSIONS, CONDITIONS, FUSIONS, TASKS
from lerobot_normals.study.stats import Rate, rate

__all__ = ["PAPER", "EvalRecord", "StudyResults", "pool", "write_report", "render_markdown", "plot_png"]

TASK_TITLES = {
    "plug_in_socket": "Plug in socket",
    "usb_insertion": "USB insertion",
    "card_swipe": "Card swiping",
}
#: how the report names each training scene (grid.SCENES); a study that did not record one was randomised
SCENE_TEXT = {
    "randomized": "`randomized`: the demos and the training-scene evaluation draw textures, colours and lights "
    "of the `train` set anew each episode (domain randomisation), so held-out backgrounds are not the "
    "first change of scene a policy sees.",
    "fixed": "`fixed`: one draw of the `train` set's textures, colours and lights in every demo and "
    "training-scene episode, as a real lab scene; held-out backgrounds are the first change the policy sees.",
}
#: how the report names each fixture placement (grid.PLACEMENTS); a study that did not record one was nominal
PLACEMENT_TEXT = {
    "nominal": "`nominal`: the fixture stands at the task's nominal pose in every demo and condition but "
    "the geometry shift, so the robot state alone can tell where it is.",
    "varied": "`varied`: every demo and every condition draws the fixture's pose from the geometry-shift "
    "range (offset, yaw, tilt), so the robot state no longer tells where it is and the wrist image must; "
    "the geometry-shift condition is then the training distribution on other episodes.",
    "varied_beyond": "`varied_beyond`: every demo and every condition but the geometry shift draws the "
    "fixture's pose from the geometry-shift range (offset, yaw, tilt) and the start pose from the task's "
    "start box around the fixture's *nominal* pose, so neither the robot state nor the start pose tells "
    "where the fixture is and the wrist image must; the geometry-shift condition draws every component "
    "beyond that range (1-1.5x its edge, either sign), a pose no demo showed.",
    "wide": "`wide`: as `varied_beyond` (the fixture's pose drawn anew in every demo and condition, the "
    "start pose around its nominal pose, so only the wrist image can tell where it is; the geometry "
    "shift beyond the range), with the fixture's offset range doubled to +-30 mm (the shift then 30-45 mm, "
    "yaw 15-22 degrees, tilt 8-12 degrees).",
}
CONDITION_TITLES = {
    "train": "training scene",
    "heldout": "held-out appearance",
    "geometry_shift": "geometry shift",
    "greenscreen": "green background",
}
FUSION_TITLES = {
    "rgb": "Visual BC (rgb)",
    "early": "Visuo-Normal BC (early)",
    "late": "Visuo-Normal BC (late)",
    "normal": "Normal-only BC (normal)",
    "none": "Blind BC, state only (none)",
    "act": "LeRobot ACT, RGB (act)",
    "act_normal": "LeRobot ACT, RGB + normal image (act_normal)",
}

#: The paper's real-robot successes out of 10: table -> row -> task -> k.
PAPER: dict[str, dict[tuple[str, bool], dict[str, int]]] = {
    "table1": {
        ("rgb", False): {"plug_in_socket": 0, "usb_insertion": 0, "card_swipe": 0},
        ("early", False): {"plug_in_socket": 3, "usb_insertion": 1, "card_swipe": 2},
        ("rgb", True): {"plug_in_socket": 5, "usb_insertion": 2, "card_swipe": 1},
        ("early", True): {"plug_in_socket": 5, "usb_insertion": 2, "card_swipe": 4},
    },
    "table2": {
        ("rgb", False): {"plug_in_socket": 4, "usb_insertion": 4, "card_swipe": 1},
        ("early", False): {"plug_in_socket": 5, "usb_insertion": 4, "card_swipe": 3},
    },
}
PAPER_TRIALS = 10
TABLE_CONDITION = {"table1": "heldout", "table2": "train"}
ROW_TITLES = {
    ("rgb", False): "Visual BC",
    ("early", False): "Visuo-Normal BC",
    ("rgb", True): "Visual BC + Aug",
    ("early", True): "Visuo-Normal BC + Aug",
}


@dataclass(frozen=True)
class EvalRecord:
    """Episode outcomes of one trained policy (cell and seed) on one condition."""

    task: str
    fusion: str
    aug: bool
    seed: int
    condition: str
    successes: tuple[bool, ...]
    #: a kitchen cell's row (grid.KITCHEN_ROWS) and its rollouts' tasks completed; None and () for xArm cells
    row: str | None = None
    tasks_completed: tuple[int, ...] = ()


@dataclass
class StudyResults:
    name: str
    records: list[EvalRecord]
    settings: dict[str, Any] = field(default_factory=dict)


def pool(records: list[EvalRecord]) -> dict[tuple[str, str, bool, str], Rate]:
    """(task, fusion, aug, condition) -> outcomes pooled over seeds."""
    acc: dict[tuple[str, str, bool, str], list[bool]] = defaultdict(list)
    for r in records:
        acc[(r.task, r.fusion, r.aug, r.condition)].extend(r.successes)
    return {k: rate(v) for k, v in acc.items()}


def _tasks(records: list[EvalRecord]) -> list[str]:
    have = {r.task for r in records}
    return [t for t in TASKS if t in have]


def _paper_table(table: str, pooled: dict, tasks: list[str]) -> list[str]:
    """The paper's table beside ours, or one line naming the rows it needs when none of them ran.

    A grid of other rows only (ACT, late fusion, normal-only, blind) would otherwise print a table of
    nothing but "not run".
    """
    cond = TABLE_CONDITION[table]
    if not any((t, *row, cond) in pooled for row in PAPER[table] for t in tasks):
        needs = ", ".join(f"`{f}`{' + aug' if a else ''}" for f, a in PAPER[table])
        fusions = " and ".join(f"`{f}`" for f in dict.fromkeys(f for f, _ in PAPER[table]))
        return [f"Not in this grid: the paper's rows are {needs} (the {fusions} fusions)."]
    head = "| Method | " + " | ".join(f"{TASK_TITLES[t]}: ours | paper" for t in tasks) + " |"
    sep = "|---|" + "---|---|" * len(tasks)
    lines = [head, sep]
    for row, paper_row in PAPER[table].items():
        cells = []
        for t in tasks:
            ours = pooled.get((t, row[0], row[1], cond))
            cells.append(ours.fmt() if ours else "not run")
            cells.append(f"{paper_row[t]}/{PAPER_TRIALS}")
        lines.append(f"| {ROW_TITLES[row]} | " + " | ".join(cells) + " |")
    return lines


def _augmentation_lines(records: list[EvalRecord], greenscreen_p: float | None) -> list[str]:
    """How the augmented rows trained, when the report has any."""
    if not any(r.aug for r in records):
        return []
    return [
        "- Augmented rows train on demos rendered with a green screen, whose background is keyed out and "
        f"replaced by procedural textures with probability {greenscreen_p} per frame."
    ]


def _rows(keys) -> list[tuple[str, str, bool]]:
    """(task, fusion, aug) rows in table order: by task, then without aug before with, then by fusion."""
    return sorted(set(keys), key=lambda k: (TASKS.index(k[0]), k[2], FUSIONS.index(k[1])))


def _row(task: str, fusion: str, aug: bool, vals: list[str]) -> str:
    return f"| {TASK_TITLES[task]} | {fusion} | {'yes' if aug else 'no'} | " + " | ".join(vals) + " |"


def _full_table(pooled: dict, tasks: list[str], conditions: list[str]) -> list[str]:
    lines = [
        "| Task | Fusion | Aug | " + " | ".join(CONDITION_TITLES[c] for c in conditions) + " |",
        "|---|---|---|" + "---|" * len(conditions),
    ]
    for t, f, a in _rows((t, f, a) for (t, f, a, _c) in pooled):
        vals = [pooled[(t, f, a, c)].fmt() if (t, f, a, c) in pooled else "not run" for c in conditions]
        lines.append(_row(t, f, a, vals))
    return lines


def _seed_table(records: list[EvalRecord], conditions: list[str]) -> list[str]:
    """Successes per training seed: the Wilson intervals count episodes, not training-to-training spread."""
    by_key: dict[tuple[str, str, bool, str], dict[int, tuple[bool, ...]]] = defaultdict(dict)
    for r in records:
        by_key[(r.task, r.fusion, r.aug, r.condition)][r.seed] = r.successes
    seeds = sorted({r.seed for r in records})
    lines = [
        "| Task | Fusion | Aug | " + " | ".join(CONDITION_TITLES[c] for c in conditions) + " |",
        "|---|---|---|" + "---|" * len(conditions),
    ]
    for t, f, a in _rows((t, f, a) for (t, f, a, _c) in by_key):
        vals = []
        for c in conditions:
            per_seed = by_key.get((t, f, a, c), {})
            vals.append(
                ", ".join(
                    f"{sum(per_seed[sd])}/{len(per_seed[sd])}" if sd in per_seed else "—" for sd in seeds
                )
                if per_seed
                else "not run"
            )
        lines.append(_row(t, f, a, vals))
    return lines


def _vs_table(
    records: list[EvalRecord], conditions: list[str], base: str, fusions: tuple[str, ...]
) -> list[str]:
    """Each of ``fusions`` minus ``base`` (same task, aug, seed and condition), in points, seed by seed.

    Within a seed and condition every row is scored on the same initial states, so these differences are
    paired; their spread over seeds is the honest measure of whether a fusion helps.
    """
    rates = {
        (r.task, r.fusion, r.aug, r.condition, r.seed): 100.0 * sum(r.successes) / max(len(r.successes), 1)
        for r in records
    }
    seeds = sorted({r.seed for r in records})
    lines = [
        f"| Task | Fusion − {base} | Aug | " + " | ".join(CONDITION_TITLES[c] for c in conditions) + " |",
        "|---|---|---|" + "---|" * len(conditions),
    ]
    for t, f, a in _rows((t, f, a) for (t, f, a, _c, _s) in rates if f in fusions):
        vals = []
        for c in conditions:
            diffs = [
                rates[(t, f, a, c, sd)] - rates[(t, base, a, c, sd)]
                for sd in seeds
                if (t, f, a, c, sd) in rates and (t, base, a, c, sd) in rates
            ]
            vals.append(
                f"{', '.join(f'{d:+.0f}' for d in diffs)} (mean {sum(diffs) / len(diffs):+.0f})"
                if diffs
                else "not run"
            )
        if any(v != "not run" for v in vals):
            lines.append(_row(t, f, a, vals))
    return lines if len(lines) > 2 else []


def _vs_rgb_table(records: list[EvalRecord], conditions: list[str]) -> list[str]:
    """The visuo_normal fusions minus its rgb row (:func:`_vs_table`); the ACT rows have their own table."""
    others = tuple(f for f in FUSIONS if f != "rgb" and f not in ACT_FUSIONS)
    return _vs_table(records, conditions, "rgb", others)


def _policy_lines(fusions: set[str], s: dict[str, Any]) -> list[str]:
    """The setting line of the visuo_normal rows (none when the study has ACT rows only)."""
    if fusions and fusions <= set(ACT_FUSIONS):
        return []
    which = " (the visuo_normal rows)" if fusions & set(ACT_FUSIONS) else ""
    return [
        f"- Policy{which}: `visuo_normal`, {_encoder_text(s)}, transformer action-chunking head "
        f"({_head_text(s.get('head'))}chunk {s.get('chunk_size')}), MSE; {s.get('steps')} training steps, "
        f"batch {s.get('batch_size')}, trained with LeRobot's `lerobot-train`"
        + (f"; policy options {s['policy_options']}." if s.get("policy_options") else "."),
    ]


def _act_lines(fusions: set[str], s: dict[str, Any]) -> list[str]:
    """The setting line of LeRobot's ACT rows (none when the study has none)."""
    if not fusions & set(ACT_FUSIONS):
        return []
    n_act = s.get("n_action_steps") or s.get("chunk_size")
    return [
        "- ACT rows: LeRobot's own `act` policy (its default transformer and CVAE), a randomly initialised "
        f"ResNet-18 trained end to end, chunk {s.get('chunk_size')} ({n_act} actions run per chunk), learning "
        f"rate {s.get('lr')} for the head and the backbone alike, the same steps, batch and seeds; `act` "
        "sees the wrist RGB and the state, `act_normal` also the wrist normals as a camera image "
        "(`observation.images.wrist_normal`, annotated once from the recorded depth by the study's "
        "estimator, and made live by the same `normal_estimation` step at evaluation); no augmented "
        "row (ACT has no green-screen replacement step).",
    ]


def _head_text(head: dict | None) -> str:
    """The head's size for the setting line ("" for reports of cells that did not record it)."""
    if not head:
        return ""
    return (
        f"{head['n_layers']} layers of width {head['dim_model']}, {head['n_heads']} heads, feed-forward "
        f"{head['dim_feedforward']}; "
    )


#: how the report names each pretraining method of ``--train.pretrain``, and what it learns from
PRETRAIN_TEXT = {
    "byol": ("BYOL", "two augmented views of a frame, spatial only for normals"),
    "dynamo": ("DynaMo", "windows of consecutive frames, no augmentation"),
}


#: how the report names the encoder of each pretraining modality
MODALITY_TEXT = {
    "rgb": "the RGB encoder",
    "normal": "the normal encoder",
    "early": "the 6-channel early-fusion one",
}


def _pretrain_text(p: dict[str, Any], fusions: list[str] | None) -> str:
    """ "ResNet-18 pretrained with BYOL ... (... ; what it learns from)", naming the method of each encoder
    the study's fusions have when they differ, and any method options."""
    from lerobot_normals.study.pretrain import FUSION_ENCODERS, modality_method

    modalities = dict.fromkeys(m for f in (fusions or FUSION_ENCODERS) for _, m in FUSION_ENCODERS[f])
    methods = {m: modality_method(p, m) for m in modalities}
    if len(set(methods.values())) == 1:
        method = next(iter(methods.values()))
        what, how = PRETRAIN_TEXT.get(method, (method, ""))
        trunks = "ResNet-18"
    else:
        parts = []
        for modality, method in methods.items():
            name, learns = PRETRAIN_TEXT.get(method, (method, ""))
            parts.append(f"{name} ({MODALITY_TEXT[modality]}{'; ' + learns if learns else ''})")
        what, how, trunks = ", ".join(parts[:-1]) + " and " + parts[-1], "", "ResNet-18s"
    details = [f"{p['steps']} steps at batch {p['batch_size']}, seeded by the cell"]
    if how:
        details.append(how)
    if p.get("method_options"):
        details.append(f"options {json.dumps(p['method_options'], sort_keys=True)}")
    return f"{trunks} pretrained with {what} on each cell's own demos ({'; '.join(details)})"


def _encoder_text(s: dict[str, Any]) -> str:
    """Frozen unless the study recorded ``freeze_encoder: false`` (older studies were all frozen); randomly
    initialised unless it recorded a ``pretrain`` method."""
    p = s.get("pretrain")
    init = _pretrain_text(p, s.get("fusions")) if p else "randomly initialised ResNet-18"
    if s.get("freeze_encoder", True):
        return f"frozen {init}"
    return f"{init}{', then' if p else ''} trained end to end (not frozen, unlike the paper)"


def _geometry_lines(s: dict[str, Any]) -> list[str]:
    """The task-geometry and control-loop settings a study changed (nothing for the tasks as designed)."""
    out = []
    if s.get("clearance_mm") is not None:
        out.append(
            f"- Task opening: {s['clearance_mm']:g} mm of clearance per side between the held object and its "
            "opening (the tasks as designed: 0.9 plug, 0.5 USB, 1.12 card), success tolerance widened alike."
        )
    if s.get("n_action_steps") is not None:
        out.append(
            f"- Control: {s['n_action_steps']} of each predicted chunk's {s.get('chunk_size')} actions run "
            "before the policy looks again."
        )
    return out


def render_markdown(results: StudyResults) -> str:
    pooled = pool(results.records)
    tasks = _tasks(results.records)
    conditions = [c for c in CONDITIONS if any(r.condition == c for r in results.records)]
    s = results.settings
    fusions = {r.fusion for r in results.records}
    out = [f"# Robustness study `{results.name}` (simulation)", ""]
    # The paper's size: 50 demos per task, and (pooled over several seeds) at least 50 episodes per cell.
    full_size = (
        (s.get("episodes") or 0) >= 50 and (s.get("n_episodes") or 0) >= 50 and len(s.get("seeds") or []) >= 2
    )
    if not full_size:
        out += [
            f"**Preset `{s.get('preset')}`: a reduced run, not the full-size study.** "
            "Its numbers check the pipeline and show a trend at best; do not compare them with the "
            "paper's as if they were a reproduction.",
            "",
        ]
    out += status_lines(s)
    out += [
        "## Setting",
        "",
        f"- Sim: MuJoCo xArm 7, wrist fisheye camera, {s.get('image_size')} px, 6 Hz, scripted-expert demos "
        f"({s.get('episodes')} per task and appearance).",
        f"- Training scene: {SCENE_TEXT.get(s.get('scene', 'randomized'), s.get('scene'))}",
        f"- Fixture placement: {PLACEMENT_TEXT.get(s.get('placement', 'nominal'), s.get('placement'))}",
        *_geometry_lines(s),
        *_policy_lines(fusions, s),
        *_act_lines(fusions, s),
        f"- Normals: estimator `{s.get('estimator')}` — {s.get('estimator_note', '').rstrip('.')}.",
        *_augmentation_lines(results.records, s.get("greenscreen_p")),
        f"- Evaluation: LeRobot's eval loop, {s.get('n_episodes')} episodes per condition and seed, seeds "
        f"{s.get('seeds')}; rates pool the seeds; brackets are 95% Wilson intervals; (k/n) are raw counts.",
        "- Paper: real robot, 10 trials per cell.",
        "",
        "## Table 1: background changed at test time (ours: held-out appearance)",
        "",
        *_paper_table("table1", pooled, tasks),
        "",
        "## Table 2: standard scene (ours: training scene)",
        "",
        *_paper_table("table2", pooled, tasks),
        "",
        "## Every cell and condition",
        "",
        *_full_table(pooled, tasks, conditions),
        "",
    ]
    if len({r.seed for r in results.records}) > 1:
        out += [
            f"## Per training seed (successes of seeds {sorted({r.seed for r in results.records})})",
            "",
            "The intervals above treat every episode as independent; these counts show how much policies "
            "trained with different seeds differ, which the intervals do not cover.",
            "",
            *_seed_table(results.records, conditions),
            "",
        ]
    vs_rgb = _vs_rgb_table(results.records, conditions)
    if vs_rgb:
        out += [
            "## Normals against RGB, seed by seed (percentage points)",
            "",
            "Each fusion's success rate minus rgb's with the same augmentation, training seed and condition "
            "(the same initial states), one number per seed.",
            "",
            *vs_rgb,
            "",
        ]
    vs_act = _vs_table(results.records, conditions, "act", ("act_normal",))
    if vs_act:
        out += [
            "## LeRobot's ACT with normals against ACT, seed by seed (percentage points)",
            "",
            "act_normal's success rate minus act's with the same training seed and condition (the same "
            "initial states), one number per seed.",
            "",
            *vs_act,
            "",
        ]
    out += [
        "![success rates](study.png)",
        "",
    ]
    out += cost_lines(s)
    return "\n".join(out)


def record_json(r: EvalRecord) -> dict[str, Any]:
    """One record as study.json holds it; the kitchen's fields only on kitchen records (xArm's are unchanged)."""
    out = {**r.__dict__, "successes": list(r.successes), "tasks_completed": list(r.tasks_completed)}
    if r.row is None:
        del out["row"], out["tasks_completed"]
    return out


def status_lines(s: dict[str, Any]) -> list[str]:
    """The partial-run and failed-cell notes of a report (none when every cell finished)."""
    out: list[str] = []
    if s.get("not_run_cells"):
        n_cells = s.get("n_cells") or 0
        out += [
            f"**Partial run: {n_cells - len(s['not_run_cells'])} of {n_cells} cells finished** (the run "
            f"stopped at `--max_hours={s.get('max_hours')}`); not run yet: "
            + ", ".join(f"`{c}`" for c in s["not_run_cells"])
            + ". Rerunning the same command goes on.",
            "",
        ]
    if s.get("carried_cells"):
        n = len(s["carried_cells"])
        out += [
            f"{n} of the cells {'is' if n == 1 else 'are'} carried over from this report's earlier version "
            "(made with the same settings; `carried_cells` in study.json lists them): their work directory "
            "is not on the machine that wrote this version.",
            "",
        ]
    if s.get("failed_cells"):
        out += [
            "**Failed cells** (see their logs under the work directory): "
            + ", ".join(f"`{c}`" for c in s["failed_cells"])
            + ".",
            "",
        ]
    return out


def cost_lines(s: dict[str, Any]) -> list[str]:
    """The time the cells took, this run's wall time and machine, and the code they were trained with."""
    out: list[str] = []
    if s.get("compute_s"):
        c = s["compute_s"]
        out += [
            f"Time the finished cells took, summed over every run that made them: {c['total'] / 60:.1f} min "
            f"(data generation and annotation {c['data'] / 60:.1f}, "
            + (f"encoder pretraining {c['pretrain'] / 60:.1f}, " if c.get("pretrain") else "")
            + f"training {c['train'] / 60:.1f}, evaluation rollouts "
            f"{c['eval'] / 60:.1f}).",
            "",
        ]
    if s.get("wall_s") is not None:
        out += [f"Wall time of this run: {s['wall_s'] / 60:.1f} min ({s.get('machine', '')}).", ""]
    commits = s.get("train_commits") or {}
    if commits:
        out += [
            "Code the cells were trained with: "
            + "; ".join(
                f"`{c}` ({_count(len(ids), 'cell')})"
                if c != "unknown"
                else f"not recorded ({_count(len(ids), 'cell')}, trained before commits were recorded)"
                for c, ids in commits.items()
            )
            + f". Report written at `{s.get('git_commit')}`.",
            "",
        ]
    devices = s.get("train_devices") or {}
    if set(devices) - {"cpu"}:  # a CPU-only report (every one so far) says it in its machine line
        out += [
            "Devices the cells were trained on: "
            + "; ".join(f"`{d}` ({_count(len(ids), 'cell')})" for d, ids in sorted(devices.items()))
            + ".",
            "",
        ]
    out += dataset_lines(s)
    return out


def _count(n: int, noun: str) -> str:
    """``"1 cell"``, ``"3 cells"``: ``n`` and ``noun``, plural unless ``n`` is 1."""
    return f"{n} {noun}{'s' if n != 1 else ''}"


def dataset_lines(s: dict[str, Any]) -> list[str]:
    """The demos the cells were trained on, by content digest (its first 12 hex digits); a dataset whose
    cells saw two contents (demos regenerated elsewhere that differ) is flagged."""
    datasets = s.get("datasets") or {}
    if not datasets:
        return []
    listed = sum(len(e["cells"]) for entries in datasets.values() for e in entries)
    n_cells = (s.get("n_cells") or 0) - len(s.get("not_run_cells") or ()) - len(s.get("failed_cells") or ())
    parts = []
    for name, entries in sorted(datasets.items()):
        digests = ", ".join(f"`{e['digest'][:12]}` ({_count(len(e['cells']), 'cell')})" for e in entries)
        flag = (
            " **(two contents: these cells were not trained on the same demos)**" if len(entries) > 1 else ""
        )
        parts.append(f"`{name}` {digests}{flag}")
    unlisted = n_cells - listed
    tail = (
        f" {_count(unlisted, 'carried cell')} came from a report written before digests were recorded."
        if unlisted > 0
        else ""
    )
    return [
        "Demos the cells were trained on, by content digest (the decoded frames; `datasets` in study.json "
        "has the whole digests and the cells): " + "; ".join(parts) + "." + tail,
        "",
    ]


def results_json(results: StudyResults) -> dict[str, Any]:
    pooled = pool(results.records)
    return {
        "name": results.name,
        "settings": results.settings,
        "records": [record_json(r) for r in results.records],
        "pooled": [
            {"task": t, "fusion": f, "aug": a, "condition": c, **v.to_dict()}
            for (t, f, a, c), v in sorted(pooled.items())
        ],
        "paper": {
            table: [
                {
                    "fusion": f,
                    "aug": a,
                    "condition": TABLE_CONDITION[table],
                    "trials": PAPER_TRIALS,
                    "successes": row,
                }
                for (f, a), row in rows.items()
            ]
            for table, rows in PAPER.items()
        },
    }


_COLOURS = {
    ("rgb", False): (120, 120, 120),
    ("rgb", True): (60, 60, 60),
    ("early", False): (86, 180, 233),
    ("early", True): (0, 114, 178),
    ("late", False): (230, 159, 0),
    ("late", True): (213, 94, 0),
    ("normal", False): (0, 158, 115),
    ("normal", True): (0, 100, 70),
    ("none", False): (204, 121, 167),
    ("none", True): (150, 70, 120),
    # ACT has no augmented row; its aug colours keep the plot drawable whatever the records hold
    ("act", False): (240, 228, 66),
    ("act", True): (170, 160, 30),
    ("act_normal", False): (117, 112, 179),
    ("act_normal", True): (70, 60, 140),
}


SEED_DOT = (255, 255, 255)


def plot_png(results: StudyResults, path: str | Path) -> Path:
    """Grouped bars (one group per task and condition) with 95% Wilson whiskers, drawn with PIL.

    With several training seeds, a dot per seed marks its own rate on the bar (the spread the pooled
    interval does not show).

    PIL rather than matplotlib because matplotlib is not a dependency of this project yet.
    """
    from PIL import Image, ImageDraw

    pooled = pool(results.records)
    per_seed: dict[tuple[str, str, bool, str], list[float]] = defaultdict(list)
    for rec in results.records:
        if rec.successes:
            per_seed[(rec.task, rec.fusion, rec.aug, rec.condition)].append(
                sum(rec.successes) / len(rec.successes)
            )
    several_seeds = len({rec.seed for rec in results.records}) > 1
    tasks = _tasks(results.records)
    conditions = [c for c in CONDITIONS if any(r.condition == c for r in results.records)]
    series = sorted({(f, a) for (_t, f, a, _c) in pooled}, key=lambda k: (k[1], FUSIONS.index(k[0])))
    groups = [(t, c) for t in tasks for c in conditions]
    bar_w, gap, left, top, bottom, plot_h = 14, 18, 50, 30, 70, 260
    width = left + 20 + len(groups) * (len(series) * bar_w + gap) + 170
    height = top + plot_h + bottom
    img = Image.new("RGB", (max(width, 420), height), "white")
    d = ImageDraw.Draw(img)
    y0 = top + plot_h
    for pct in range(0, 101, 25):
        y = y0 - plot_h * pct / 100
        d.line([(left, y), (width - 170, y)], fill=(225, 225, 225))
        d.text((left - 32, y - 6), f"{pct}%", fill="black")
    dots = "; dots: single training seeds" if several_seeds else ""
    d.text((left, 8), f"success rate, 95% Wilson CI{dots} ({results.name})", fill="black")
    x = left + 10
    for t, c in groups:
        gx = x
        for f, a in series:
            r = pooled.get((t, f, a, c))
            if r is not None and r.n:
                y = y0 - plot_h * r.rate
                d.rectangle([x, min(y, y0 - 1), x + bar_w - 2, y0], fill=_COLOURS[(f, a)])
                lo, hi = r.ci
                cx = x + bar_w / 2 - 1
                d.line([(cx, y0 - plot_h * lo), (cx, y0 - plot_h * hi)], fill="black", width=1)
                for v in (lo, hi):
                    d.line([(cx - 3, y0 - plot_h * v), (cx + 3, y0 - plot_h * v)], fill="black")
                for v in per_seed[(t, f, a, c)] if several_seeds else []:
                    yv = y0 - plot_h * v
                    d.ellipse([cx - 2, yv - 2, cx + 2, yv + 2], fill=SEED_DOT, outline="black")
            x += bar_w
        d.text((gx, y0 + 6), TASK_TITLES[t].split()[0][:8], fill="black")
        d.text((gx, y0 + 20), c[:8], fill="black")
        x += gap
    lx = width - 160
    for i, (f, a) in enumerate(series):
        d.rectangle([lx, top + 16 * i, lx + 10, top + 16 * i + 10], fill=_COLOURS[(f, a)])
        d.text((lx + 15, top + 16 * i - 1), f"{f}{' + aug' if a else ''}", fill="black")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path


def write_report_files(
    out_dir: str | Path, markdown: str, payload: dict[str, Any], plot: Callable[[Path], Path]
) -> dict[str, Path]:
    """Write a report's three files into ``out_dir``: study.md, study.json (sorted keys) and study.png
    (``plot`` draws it at the path it is given); the xArm and the kitchen reports both write these.

    Each is replaced atomically (``fileio.atomic_write``): a run killed while writing leaves the
    earlier report whole, which ``--reuse_report`` reads the cells of (``carry.py``).
    """
    out_dir = Path(out_dir)
    md = atomic_write(out_dir / "study.md", markdown)
    js = atomic_write(out_dir / "study.json", json.dumps(payload, indent=2, sort_keys=True))
    png = atomic_write(out_dir / "study.png", plot)
    return {"markdown": md, "json": js, "plot": png}


def write_report(results: StudyResults, out_dir: str | Path) -> dict[str, Path]:
    """Write study.md, study.json and study.png into ``out_dir``."""
    return write_report_files(
        out_dir, render_markdown(results), results_json(results), lambda path: plot_png(results, path)
    )
