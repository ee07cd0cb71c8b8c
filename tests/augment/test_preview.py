"""``lerobot-normals augment --preview=N``: a contact sheet PNG of the keying, and no dataset written."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from lerobot_normals.augment.compose import GreenScreenAugmenter
from lerobot_normals.augment.preview import contact_sheet, frame_indices, preview_frames
from lerobot_normals.augment.realscreen import physical_screen_frame
from lerobot_normals.scripts.augment import main
from tests.augment.test_augment_cli import _make_dataset, _tree_digest


class _View:
    """A physical-screen frame in the shape _make_dataset expects (rgb, background)."""

    def __init__(self, seed: int) -> None:
        f = physical_screen_frame(seed, 64, 64)
        self.rgb, self.background = f.rgb, f.background


@pytest.fixture(scope="module")
def screen_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("preview") / "gs_screen"
    _make_dataset(root, [_View(s) for s in range(6)], video=False)  # 2 episodes x 3 frames
    return root


def test_preview_writes_a_contact_sheet_and_no_dataset(screen_dataset, tmp_path):
    before = _tree_digest(screen_dataset)
    out = tmp_path / "aug"
    argv = [f"--root={screen_dataset}", f"--output_root={out}", "--camera=front,wrist", "--preview=4"]
    assert main(argv) == 0
    assert _tree_digest(screen_dataset) == before  # the source is only read
    assert not out.exists() and not (tmp_path / "aug.partial").exists()  # no copy, not even begun
    png = tmp_path / "aug.preview.png"
    sheet = cv2.imread(str(png))
    assert sheet is not None
    # layout: a header strip, then one row per (camera, frame): 2 cameras x 4 frames of 6 = 8 rows;
    # 64 px frames are enlarged 2x to 128 px tiles, three tiles wide (frame | matte | composite)
    tile, caption, gap, header = 128, 18, 4, 22
    assert sheet.shape == (header + 8 * (tile + caption + gap), 3 * tile + 4 * gap, 3)
    row0 = cv2.cvtColor(sheet[header : header + tile], cv2.COLOR_BGR2RGB)
    frame = row0[:, gap : gap + tile]
    matte = row0[:, 2 * gap + tile : 2 * gap + 2 * tile]
    comp = row0[:, 3 * gap + 2 * tile : 3 * gap + 3 * tile]
    src = cv2.resize(_View(0).rgb, (tile, tile), interpolation=cv2.INTER_NEAREST)
    assert np.array_equal(frame, src)  # dataset index 0 is the first row, shown as stored (PNG)
    assert (matte[..., 0] == matte[..., 1]).all() and (matte[..., 1] == matte[..., 2]).all()  # grey
    # the matte is the keyer's: background white where the true mask says screen (IoU as the keyer's
    # on physical frames, >= 0.85 as in test_realscreen; 64 px frames have twice the boundary share)
    truth = (
        cv2.resize(_View(0).background.astype(np.uint8), (tile, tile), interpolation=cv2.INTER_NEAREST) > 0
    )
    keyed = matte[..., 0] > 127
    assert (keyed & truth).sum() / (keyed | truth).sum() >= 0.85
    # the composite replaced the screen and kept the foreground
    assert np.abs(comp.astype(int) - frame.astype(int))[keyed].mean() > 20
    assert np.abs(comp.astype(int) - frame.astype(int))[~keyed & ~truth].mean() < 10
    # running it twice gives the same sheet (the run's seed drives the backgrounds)
    main(argv)
    assert np.array_equal(cv2.imread(str(png)), sheet)


def test_preview_bad_setting_and_no_key_rows(screen_dataset, tmp_path):
    with pytest.raises(ValueError, match=r"preview: expected a number of frames >= 1, got -2"):
        main([f"--root={screen_dataset}", f"--output_root={tmp_path / 'x'}", "--preview=-2"])
    assert frame_indices(6, 4) == [0, 2, 3, 5] and frame_indices(3, 10) == [0, 1, 2]
    # a frame without any green: the row says so and shows the frame unchanged
    import torch

    grey = torch.full((1, 3, 32, 32), 0.45)
    alpha, comp, found = preview_frames(GreenScreenAugmenter(0.0), grey)
    assert not found[0] and alpha.max() == 0.0 and (comp == 115).all()  # p=0 is forced to 1; no key
    frames = (grey.permute(0, 2, 3, 1).numpy() * 255).astype(np.uint8)
    sheet = contact_sheet(frames, alpha, comp, ["#0: NO KEY"], found=[False], swatches=[None])
    assert sheet.shape == (22 + 128 + 18 + 4, 3 * 128 + 16, 3)
    assert ((sheet[..., 0] > 150) & (sheet[..., 1] < 60)).any()  # the caption is red
    with pytest.raises(ValueError, match="do not agree"):
        contact_sheet(frames, alpha[:, :8], comp, ["x"])
