"""Report generation on fake results: tables in the paper's layout, JSON numbers, the bar plot."""

from __future__ import annotations

import json

import pytest
from PIL import Image

from lerobot_normals.study.report import PAPER, EvalRecord, StudyResults, pool, write_report
from lerobot_normals.study.stats import wilson_interval


def _records() -> list[EvalRecord]:
    out = []
    # rgb/no aug on heldout: 1/4 + 0/4 over two seeds; early/no aug on heldout: 3/4 + 2/4
    for seed, (rgb, early) in enumerate([((1, 0, 0, 0), (1, 1, 1, 0)), ((0, 0, 0, 0), (1, 0, 1, 0))]):
        out.append(EvalRecord("plug_in_socket", "rgb", False, seed, "heldout", tuple(map(bool, rgb))))
        out.append(EvalRecord("plug_in_socket", "early", False, seed, "heldout", tuple(map(bool, early))))
        out.append(EvalRecord("plug_in_socket", "rgb", False, seed, "train", (True, True, False, True)))
    out.append(EvalRecord("card_swipe", "late", True, 0, "geometry_shift", (False, True)))
    return out


def test_pool_sums_over_seeds() -> None:
    pooled = pool(_records())
    assert (
        pooled[("plug_in_socket", "rgb", False, "heldout")].successes,
        pooled[("plug_in_socket", "rgb", False, "heldout")].n,
    ) == (1, 8)
    assert pooled[("plug_in_socket", "early", False, "heldout")].successes == 5
    assert pooled[("plug_in_socket", "rgb", False, "train")].successes == 6


def test_markdown_has_paper_tables_with_ours_beside(tmp_path) -> None:
    res = StudyResults(
        "fake", _records(), {"preset": "quick", "estimator": "depth", "estimator_note": "from depth"}
    )
    out = write_report(res, tmp_path)
    md = out["markdown"].read_text()
    assert "## Table 1" in md and "## Table 2" in md
    assert "reduced run, not the full-size study" in md
    assert "estimator `depth`" in md
    lo, hi = wilson_interval(5, 8)
    table1 = md.split("## Table 1")[1].split("## Table 2")[0]
    visuo_row = next(line for line in table1.splitlines() if line.startswith("| Visuo-Normal BC |"))
    assert f"62% [{100 * lo:.0f}, {100 * hi:.0f}] (5/8)" in visuo_row
    assert f"{PAPER['table1'][('early', False)]['plug_in_socket']}/10" in visuo_row
    aug_row = next(line for line in table1.splitlines() if line.startswith("| Visual BC + Aug |"))
    assert "not run" in aug_row  # no augmented rgb cell in the fake results
    table2 = md.split("## Table 2")[1].split("## Every cell")[0]
    assert "75%" in table2 and "(6/8)" in table2 and "4/10" in table2
    assert "Card swiping | late | yes" in md


def test_paper_tables_without_their_rows_say_so_instead_of_a_table_of_not_run(tmp_path) -> None:
    # an ACT-only grid (issue 18's peers) measures none of the paper's rows (rgb and early, +- aug)
    act = [
        EvalRecord("plug_in_socket", f, False, 0, c, (True, False))
        for f in ("act", "act_normal")
        for c in ("train", "heldout")
    ]
    md = write_report(StudyResults("fake", act, {"preset": "paper", "greenscreen_p": 0.5}), tmp_path)
    md = md["markdown"].read_text()
    table1 = md.split("## Table 1")[1].split("## Table 2")[0]
    assert "not run" not in table1 and "| Method |" not in table1
    assert "Not in this grid: the paper's rows are `rgb`, `early`, `rgb` + aug, `early` + aug" in table1
    table2 = md.split("## Table 2")[1].split("## Every cell")[0]
    assert "| Method |" not in table2 and "`rgb`, `early` (the" in table2
    assert "Augmented rows train" not in md  # no augmented cell in the grid
    # one measured paper row brings the table back, its other rows "not run"; an augmented cell, the line
    with_rgb = [*act, EvalRecord("plug_in_socket", "rgb", True, 0, "heldout", (True, True))]
    md = write_report(StudyResults("fake", with_rgb, {"preset": "paper", "greenscreen_p": 0.5}), tmp_path)
    md = md["markdown"].read_text()
    table1 = md.split("## Table 1")[1].split("## Table 2")[0]
    assert "| Visual BC + Aug | 100%" in table1 and "| Visual BC | not run |" in table1
    assert "Not in this grid" in md.split("## Table 2")[1].split("## Every cell")[0]  # no train-scene cell
    assert "Augmented rows train on demos rendered with a green screen" in md and "probability 0.5" in md


def test_json_holds_every_number(tmp_path) -> None:
    out = write_report(StudyResults("fake", _records(), {"preset": "full"}), tmp_path)
    data = json.loads(out["json"].read_text())
    assert len(data["records"]) == len(_records())
    entry = next(p for p in data["pooled"] if p["fusion"] == "late")
    assert (entry["successes"], entry["n"], entry["condition"]) == (1, 2, "geometry_shift")
    assert entry["ci95"] == pytest.approx(list(wilson_interval(1, 2)))
    assert {row["fusion"] for row in data["paper"]["table1"]} == {"rgb", "early"}


def test_a_report_write_that_fails_leaves_no_torn_file(tmp_path) -> None:
    """The files are replaced whole (what --reuse_report reads back): a plot that dies mid-write leaves the
    earlier study.png, no temporary file, and a study.json that parses."""
    from lerobot_normals.study.report import write_report_files

    write_report(StudyResults("fake", _records(), {"preset": "full"}), tmp_path)
    before = (tmp_path / "study.png").read_bytes()

    def dying_plot(path):
        path.write_bytes(before[:10])  # half a file, then the process is "killed"
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_report_files(tmp_path, "# new", {"records": []}, dying_plot)
    assert (tmp_path / "study.png").read_bytes() == before
    assert json.loads((tmp_path / "study.json").read_text()) == {"records": []}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.json", "study.md", "study.png"]


def test_plot_draws_one_bar_per_series(tmp_path) -> None:
    out = write_report(StudyResults("fake", _records(), {"preset": "quick"}), tmp_path)
    img = Image.open(out["plot"]).convert("RGB")
    colours = {c for _n, c in img.getcolors(maxcolors=1 << 20)}
    assert (86, 180, 233) in colours  # early, no aug
    assert (120, 120, 120) in colours  # rgb, no aug
    assert (213, 94, 0) in colours  # late + aug
    assert (0, 114, 178) not in colours  # early + aug was not run: no bar, no legend entry


@pytest.mark.parametrize(
    "settings, reduced",
    [
        ({"preset": "paper", "episodes": 50, "n_episodes": 50, "seeds": [0, 1, 2]}, False),
        ({"preset": "full", "episodes": 50, "n_episodes": 50, "seeds": [0]}, True),  # one seed is not enough
        ({"preset": "paper", "episodes": 20, "n_episodes": 50, "seeds": [0, 1]}, True),
    ],
)
def test_reduced_banner_follows_the_size_not_the_preset_name(tmp_path, settings, reduced) -> None:
    md = write_report(StudyResults("fake", _records(), settings), tmp_path)["markdown"].read_text()
    assert ("reduced run, not the full-size study" in md) is reduced


def test_failed_cells_are_listed(tmp_path) -> None:
    settings = {"preset": "quick", "failed_cells": ["usb_insertion/late-aug/seed1"]}
    md = write_report(StudyResults("fake", _records(), settings), tmp_path)["markdown"].read_text()
    assert "**Failed cells**" in md and "`usb_insertion/late-aug/seed1`" in md


def test_per_seed_counts_are_listed_when_there_are_several_seeds(tmp_path) -> None:
    md = write_report(StudyResults("fake", _records(), {"preset": "full"}), tmp_path)["markdown"].read_text()
    seeds = md.split("## Per training seed")[1].split("![success rates]")[0]
    row = next(line for line in seeds.splitlines() if line.startswith("| Plug in socket | early | no |"))
    assert "| not run | 3/4, 2/4 |" in row  # no train-scene early cell; held-out: seed 0 3/4, seed 1 2/4
    card = next(line for line in seeds.splitlines() if line.startswith("| Card swiping | late | yes |"))
    assert card.endswith("| not run | not run | 1/2, — |")  # seed 1 never evaluated this cell
    one_seed = [r for r in _records() if r.seed == 0]
    md = write_report(StudyResults("fake", one_seed, {"preset": "full"}), tmp_path)["markdown"].read_text()
    assert "## Per training seed" not in md


def test_differences_to_rgb_are_paired_by_seed(tmp_path) -> None:
    md = write_report(StudyResults("fake", _records(), {"preset": "full"}), tmp_path)["markdown"].read_text()
    section = md.split("## Normals against RGB, seed by seed")[1].split("![success rates]")[0]
    row = next(line for line in section.splitlines() if line.startswith("| Plug in socket | early | no |"))
    # held-out: seed 0 3/4 - 1/4 = +50 points, seed 1 2/4 - 0/4 = +50; no early cell in the training scene
    assert "| not run | +50, +50 (mean +50) |" in row
    assert "Card swiping" not in section  # late on card_swipe has no rgb cell to compare with
    rgb_only = [r for r in _records() if r.fusion == "rgb"]
    md = write_report(StudyResults("fake", rgb_only, {"preset": "full"}), tmp_path)["markdown"].read_text()
    assert "## Normals against RGB" not in md


def test_plot_marks_each_seed_when_there_are_several(tmp_path) -> None:
    from lerobot_normals.study.report import SEED_DOT, plot_png

    def white_inside_bars(records) -> int:
        img = Image.open(plot_png(StudyResults("fake", records, {}), tmp_path / "p.png")).convert("RGB")
        early = (86, 180, 233)
        px = img.load()
        # white pixels with bar colour 3 px left and right of them: a dot drawn on a bar
        return sum(
            1
            for x in range(3, img.width - 3)
            for y in range(img.height)
            if px[x, y] == SEED_DOT and px[x - 3, y] == early and px[x + 3, y] == early
        )

    assert white_inside_bars(_records()) > 0  # two seeds: dots on the early bar
    assert white_inside_bars([r for r in _records() if r.seed == 0]) == 0  # one seed: bars only


def test_policy_line_names_the_pretraining_method() -> None:
    from lerobot_normals.study.report import _encoder_text

    dynamo = {"method": "dynamo", "steps": 500, "batch_size": 16}
    assert _encoder_text({"pretrain": dynamo}) == (
        "frozen ResNet-18 pretrained with DynaMo on each cell's own demos (500 steps at batch 16, seeded by the "
        "cell; windows of consecutive frames, no augmentation)"
    )
    assert _encoder_text({"pretrain": dynamo, "freeze_encoder": False}).endswith(
        "no augmentation), then trained end to end (not frozen, unlike the paper)"
    )
    assert _encoder_text({}) == "frozen randomly initialised ResNet-18"


def test_every_fusion_of_the_grid_is_drawn_and_tabled(tmp_path) -> None:
    """A blind (fusion none) cell beside rgb: a colour in the plot, a row, and its difference to rgb."""
    from lerobot_normals.study.grid import FUSIONS
    from lerobot_normals.study.report import _COLOURS, FUSION_TITLES

    assert {(f, a) for f in FUSIONS for a in (False, True)} <= set(_COLOURS)
    assert set(FUSIONS) <= set(FUSION_TITLES)
    records = [
        EvalRecord("plug_in_socket", "rgb", False, 0, "train", (True, True, False, False)),
        EvalRecord("plug_in_socket", "none", False, 0, "train", (True, False, False, False)),
    ]
    out = write_report(StudyResults("fake", records, {"preset": "vision"}), tmp_path)
    md = out["markdown"].read_text()
    assert "| Plug in socket | none | no | 25% " in md
    # none − rgb on the same episodes: 1/4 − 2/4 = −25 points
    section = md.split("## Normals against RGB, seed by seed")[1]
    assert "| Plug in socket | none | no | -25 (mean -25) |" in section
    img = Image.open(out["plot"]).convert("RGB")
    assert _COLOURS[("none", False)] in {c for _, c in img.getcolors(1 << 16)}
