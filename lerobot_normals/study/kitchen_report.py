"""The kitchen study's report (the paper's Table 3): ``study.md``, ``study.json`` and ``study.png``.

Contract: one row per kitchen row (``grid.KITCHEN_ROWS``) with its score, the mean tasks completed per
rollout pooled over its training seeds, a 95% percentile bootstrap interval over those rollouts
(``stats.bootstrap_mean_interval``, seeded: the same rollouts give the same bounds), the share of
rollouts that did 4 or more (Wilson interval), and the paper's number beside it. Then the score per
training seed (the bootstrap counts rollouts, not the spread between trainings), and rows against each
other: within a training seed every row is evaluated on the same initial states (episode seeds depend
on the condition and training seed only, ``evaluate.eval_seed``), so rollout i of one row and rollout i
of another are paired, and the mean of their differences gets its own bootstrap interval.

Why the report says the demos differ: the paper trained on 566 human VR demos (Relay Policy Learning),
varied and imperfect; the study's are the scripted expert's, one primitive per task, the clean expert
action as the label, 4-task orders drawn from the expert's tasks (``demo_tasks`` in the settings: all 7
since the expert's sixth pass, 6 without the hinge cabinet before). Cleaner demos make behaviour cloning easier,
so the paper's numbers are beside ours for orientation, not as a reproduction; the comparison between
rows, on the same demos and initial states, is what the table measures.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from lerobot_normals.envs.franka_kitchen import TASK_NAMES
from lerobot_normals.study.grid import KITCHEN_ROWS
from lerobot_normals.study.report import (
    EvalRecord,
    StudyResults,
    cost_lines,
    record_json,
    status_lines,
    write_report_files,
)
from lerobot_normals.study.stats import MeanScore, mean_score, rate

__all__ = ["COMPARISONS", "PAPER_ROLLOUTS", "render_kitchen_markdown", "kitchen_json", "write_kitchen_report"]

#: rollouts behind each of the paper's numbers (DynaMo's protocol: 100 final rollouts)
PAPER_ROLLOUTS = 100
#: (row, baseline row, what the difference asks): the paired comparisons of the report, when both ran
COMPARISONS: tuple[tuple[str, str, str], ...] = (
    ("late_dynamo_byol", "rgb_dynamo", "do BYOL normals added to DynaMo RGB help?"),
    ("late_dynamo_dynamo", "rgb_dynamo", "do DynaMo normals added to DynaMo RGB help?"),
    ("early_dynamo", "rgb_dynamo", "does a 6-channel DynaMo encoder beat RGB alone?"),
    ("late_dynamo_byol", "late_dynamo_dynamo", "BYOL or DynaMo for the normal encoder of late fusion?"),
    ("late_dynamo_byol", "early_dynamo", "late or early fusion?"),
    ("normal_byol", "normal_dynamo", "BYOL or DynaMo for normals alone?"),
    ("normal_dynamo", "rgb_dynamo", "normals alone against RGB alone (DynaMo both)"),
)
METHOD_TEXT = {"byol": "BYOL", "dynamo": "DynaMo"}
MODALITY_TEXT = {"rgb": "RGB", "normal": "normals", "early": "RGB + normals (6 channels)"}


def _by_row(records: list[EvalRecord]) -> dict[str, dict[int, tuple[int, ...]]]:
    """row -> training seed -> its rollouts' tasks completed."""
    out: dict[str, dict[int, tuple[int, ...]]] = defaultdict(dict)
    for r in records:
        if r.row is not None:
            out[r.row][r.seed] = tuple(r.tasks_completed)
    return out


def _rows(by_row: dict) -> list[str]:
    return [row for row in KITCHEN_ROWS if row in by_row]


def _pooled(per_seed: dict[int, tuple[int, ...]]) -> MeanScore:
    return mean_score([v for seed in sorted(per_seed) for v in per_seed[seed]])


def _methods_text(row: str) -> str:
    return ", ".join(f"{MODALITY_TEXT[m]}: {METHOD_TEXT.get(x, x)}" for m, x in KITCHEN_ROWS[row].methods)


def _paired(by_row: dict, row: str, base: str) -> MeanScore | None:
    """Rollout-by-rollout differences ``row`` minus ``base`` over the training seeds both have."""
    diffs: list[float] = []
    for seed in sorted(set(by_row.get(row, {})) & set(by_row.get(base, {}))):
        a, b = by_row[row][seed], by_row[base][seed]
        diffs += [
            x - y for x, y in zip(a, b, strict=True)
        ]  # the same episode seeds, in order (module docstring)
    return mean_score(diffs) if diffs else None


def _main_table(by_row: dict) -> list[str]:
    lines = [
        "| Row | Encoders pretrained with | Tasks completed (ours) | Paper | Rollouts with >= 4 (ours) |",
        "|---|---|---|---|---|",
    ]
    for row in _rows(by_row):
        spec = KITCHEN_ROWS[row]
        pooled = _pooled(by_row[row])
        success = rate([v >= 4 for v in pooled.scores])
        paper = f"{spec.paper:.2f}" if spec.paper is not None else "—"
        lines.append(
            f"| {spec.title} (`{row}`) | {_methods_text(row)} | {pooled.fmt()} | {paper} | {success.fmt()} |"
        )
    return lines


def _seed_table(by_row: dict) -> list[str]:
    seeds = sorted({seed for per_seed in by_row.values() for seed in per_seed})
    lines = ["| Row | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---|" + "---|" * len(seeds)]
    for row in _rows(by_row):
        cells = [
            f"{sum(by_row[row][s]) / len(by_row[row][s]):.2f}" if by_row[row].get(s) else "—" for s in seeds
        ]
        lines.append(f"| `{row}` | " + " | ".join(cells) + " |")
    return lines


def _comparison_table(by_row: dict) -> list[str]:
    lines = [
        "| Comparison | Question | Mean difference in tasks completed [95% bootstrap] | Paper's difference |",
        "|---|---|---|---|",
    ]
    for row, base, question in COMPARISONS:
        diff = _paired(by_row, row, base)
        if diff is None:
            continue
        a, b = KITCHEN_ROWS[row].paper, KITCHEN_ROWS[base].paper
        paper = f"{a - b:+.2f}" if a is not None and b is not None else "—"
        lo, hi = diff.ci
        lines.append(
            f"| `{row}` − `{base}` | {question} | {diff.mean:+.2f} [{lo:+.2f}, {hi:+.2f}] "
            f"({diff.n} paired rollouts) | {paper} |"
        )
    return lines if len(lines) > 2 else []


def _demo_tasks_phrase(tasks: list[str] | None) -> str:
    """Which tasks the demos' orders were drawn from, as the report says it."""
    if not tasks:
        return "the scripted expert's tasks (not recorded)"
    missing = [t for t in TASK_NAMES if t not in tasks]
    if not missing:
        return f"all {len(tasks)} tasks"
    return f"the {len(tasks)} the expert does (not the {', '.join(missing)})"


def _setting_lines(s: dict[str, Any]) -> list[str]:
    p = s.get("pretrain") or {}
    opts = s.get("policy_options") or {}
    mesh = s.get("robot_mesh_cell_mm")
    length = s.get("episode_length") or 280
    return [
        "## Setting",
        "",
        f"- Sim: gymnasium-robotics' Franka Kitchen (`--env.type=franka_kitchen`), all 7 tasks in any order, "
        f"DynaMo's fixed camera at {s.get('image_size')} px (the paper: 224 px)"
        + (f", the robot drawn from meshes clustered at {mesh:g} mm" if mesh else "")
        + ", 12 Hz; the score of a rollout is the tasks it completed (the env's return).",
        f"- Demos: {s.get('episodes')} from the scripted kitchen expert (`lerobot-normals generate "
        "--env=franka_kitchen`), each doing 4 tasks drawn from "
        + _demo_tasks_phrase(s.get("demo_tasks"))
        + ", with noise on the executed arm actions and the clean expert action as the label. **Scripted demos "
        "are cleaner than the paper's 566 human VR demos** (Relay Policy Learning): the same motion for a "
        "task every time, no hesitation or mistakes, so cloning them is easier and our scores are not a "
        "reproduction of the paper's; compare the rows with each other.",
        f"- Encoders: frozen ResNet-18s, each pretrained on the study's demos with its row's method "
        f"({p.get('steps')} steps at batch {p.get('batch_size')}, lr {p.get('lr')}, seeded by the training "
        "seed; DynaMo: windows of consecutive frames, no augmentation; BYOL on normals: spatial "
        "augmentations only); their features are cached per dataset frame.",
        f"- Head: VQ-BeT (`--policy.head=vqbet`, DynaMo's kitchen settings: observation window "
        f"{opts.get('n_obs_steps', 10)}, one action per step, GPT 6 layers / 6 heads / width 120, 16 x 2 "
        f"residual codes), fed the visual features {'and the robot state' if opts.get('use_state', True) else 'only (no robot state), as DynaMo'}; "
        f"the VQ-VAE fitted for {opts.get('vqbet_n_vqvae_training_steps')} steps, then the policy, "
        f"{s.get('steps')} steps in all at batch {s.get('batch_size')}, lr {s.get('lr')}, LeRobot's "
        "`lerobot-train`.",
        f"- Normals: estimator `{s.get('estimator')}` — {s.get('estimator_note', '').rstrip('.')}.",
        f"- Evaluation: LeRobot's eval loop, {s.get('n_episodes')} rollouts of at most {length} steps per row "
        f"and training seed (seeds {s.get('seeds')}); scores pool the seeds; brackets are 95% percentile "
        "bootstrap intervals of the mean over the rollouts (10 000 resamples, seeded); the >= 4 column has "
        "95% Wilson intervals.",
        f"- Paper: {PAPER_ROLLOUTS} rollouts per row, human demos, normals estimated from RGB by DSINE.",
        "",
    ]


def render_kitchen_markdown(results: StudyResults) -> str:
    s = results.settings
    by_row = _by_row(results.records)
    out = [f"# Franka Kitchen study `{results.name}` (simulation; the paper's Table 3)", ""]
    full_size = (
        (s.get("episodes") or 0) >= 50
        and (s.get("n_episodes") or 0) >= 50
        and len(s.get("seeds") or []) >= 3
        and (s.get("episode_length") or 280) >= 280
    )
    if not full_size:
        out += [
            f"**Preset `{s.get('preset')}`: a reduced run, not the full-size study.** Its numbers check the "
            "pipeline; do not read them as results.",
            "",
        ]
    out += status_lines(s)
    out += _setting_lines(s)
    out += [
        "## Mean tasks completed per rollout (out of 4; pooled over training seeds)",
        "",
        *_main_table(by_row),
        "",
    ]
    if len({seed for per_seed in by_row.values() for seed in per_seed}) > 1:
        out += [
            "## Per training seed (mean tasks completed)",
            "",
            "The intervals above treat every rollout as independent; these show how much trainings differ.",
            "",
            *_seed_table(by_row),
            "",
        ]
    comparisons = _comparison_table(by_row)
    if comparisons:
        out += [
            "## Rows against each other (paired rollouts)",
            "",
            "Within a training seed both rows start from the same initial states, rollout by rollout; the "
            "difference is the mean of the paired differences, its interval a bootstrap over those pairs.",
            "",
            *comparisons,
            "",
        ]
    out += ["![mean tasks completed](study.png)", "", *cost_lines(s)]
    return "\n".join(out)


def kitchen_json(results: StudyResults) -> dict[str, Any]:
    by_row = _by_row(results.records)
    rows = []
    for row in _rows(by_row):
        pooled = _pooled(by_row[row])
        spec = KITCHEN_ROWS[row]
        rows.append(
            {
                "row": row,
                "fusion": spec.fusion,
                "methods": dict(spec.methods),
                **pooled.to_dict(),
                "at_least_4": rate([v >= 4 for v in pooled.scores]).to_dict(),
                "per_seed": {str(seed): list(v) for seed, v in sorted(by_row[row].items())},
                "paper": spec.paper,
            }
        )
    comparisons = []
    for row, base, question in COMPARISONS:
        diff = _paired(by_row, row, base)
        if diff is not None:
            comparisons.append({"row": row, "baseline": base, "question": question, **diff.to_dict()})
    return {
        "name": results.name,
        "settings": results.settings,
        "records": [record_json(r) for r in results.records],
        "rows": rows,
        "comparisons": comparisons,
        "paper": {"rollouts": PAPER_ROLLOUTS, "scores": {r: v.paper for r, v in KITCHEN_ROWS.items()}},
    }


def plot_kitchen_png(results: StudyResults, path: str | Path) -> Path:
    """One bar per row (mean tasks completed, 0-4 scale), its bootstrap whisker, and the paper's value as a
    black tick; drawn with PIL, as the xArm report's plot."""
    from PIL import Image, ImageDraw

    by_row = _by_row(results.records)
    rows = _rows(by_row)
    left, top, plot_h, bar_w, gap = 50, 30, 240, 26, 20
    width = max(left + 20 + len(rows) * (bar_w + gap) + 20, 420)
    img = Image.new("RGB", (width, top + plot_h + 60), "white")
    d = ImageDraw.Draw(img)
    y0 = top + plot_h

    def y(v: float) -> float:
        return y0 - plot_h * min(max(v, 0.0), 4.0) / 4.0

    for tick in range(5):
        d.line([(left, y(tick)), (width - 10, y(tick))], fill=(225, 225, 225))
        d.text((left - 20, y(tick) - 6), str(tick), fill="black")
    d.text(
        (left, 8),
        f"tasks completed per rollout, 95% bootstrap CI; black tick: paper ({results.name})",
        fill="black",
    )
    x = left + 10
    for row in rows:
        pooled = _pooled(by_row[row])
        if pooled.n:
            d.rectangle([x, min(y(pooled.mean), y0 - 1), x + bar_w - 2, y0], fill=(0, 114, 178))
            lo, hi = pooled.ci
            cx = x + bar_w / 2 - 1
            d.line([(cx, y(lo)), (cx, y(hi))], fill="black")
        paper = KITCHEN_ROWS[row].paper
        if paper is not None:
            d.line([(x - 2, y(paper)), (x + bar_w, y(paper))], fill="black", width=2)
        d.text((x, y0 + 6), row.split("_")[0][:6], fill="black")
        d.text((x, y0 + 20), "_".join(row.split("_")[1:])[:6], fill="black")
        x += bar_w + gap
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path


def write_kitchen_report(results: StudyResults, out_dir: str | Path) -> dict[str, Path]:
    """Write study.md, study.json and study.png of a kitchen study into ``out_dir``."""
    return write_report_files(
        out_dir,
        render_kitchen_markdown(results),
        kitchen_json(results),
        lambda path: plot_kitchen_png(results, path),
    )
