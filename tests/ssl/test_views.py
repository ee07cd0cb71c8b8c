"""Pretraining views: the flip is a real mirror of the geometry, crops keep RGB and normals aligned,
normals get spatial changes only (and the paper's blur, torchvision's per channel, renormalised) and
stay unit vectors, invalid pixels stay invalid."""

from __future__ import annotations

import pytest
import torch

from lerobot_normals.normals.geometry import depth_to_normals
from lerobot_normals.ssl.views import NormalBlur, ViewAugmentation, flip_horizontal

SIZE = 32


def _intrinsics(size: int) -> torch.Tensor:
    c = (size - 1) / 2  # centred principal point: mirroring the image mirrors the camera's x axis
    return torch.tensor([[40.0, 0.0, c], [0.0, 40.0, c], [0.0, 0.0, 1.0]])


def _depth_of_tilted_bump(size: int) -> torch.Tensor:
    """z-depth (1, 1, H, W) of a surface that is not left-right symmetric: a tilted plane with a bump."""
    v, u = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    z = 0.5 + 0.08 * u + 0.03 * v + 0.02 * torch.exp(-((u - 0.3) ** 2 + (v + 0.2) ** 2) / 0.1)
    return z[None, None].double()


def test_flip_negates_nx_as_mirrored_geometry_does():
    """Normals of the mirrored depth map equal the flipped normal map (n_x negated), not the mirrored image."""
    depth = _depth_of_tilted_bump(SIZE)
    K = _intrinsics(SIZE).double()
    normals, valid = depth_to_normals(depth, K, backend="torch")
    mirrored, mvalid = depth_to_normals(depth.flip(-1), K, backend="torch")
    assert torch.equal(valid.flip(-1), mvalid)
    inside = mvalid.expand_as(mirrored)
    flipped = flip_horizontal(normals, "normal")
    assert torch.allclose(flipped[inside], mirrored[inside], atol=1e-9)
    # the copy the paper's code made (mirror without negating n_x) describes another surface
    assert (normals.flip(-1)[:, 0][mvalid[:, 0]] - mirrored[:, 0][mvalid[:, 0]]).abs().max() > 0.05
    assert torch.equal(flip_horizontal(flipped, "normal"), normals)


def test_flip_of_early_input_negates_only_the_normal_x_channel():
    x = torch.rand(2, 6, 4, 5)
    out = flip_horizontal(x, "early")
    assert torch.equal(out[:, :3], x[:, :3].flip(-1))
    assert torch.equal(out[:, 3], -x[:, 3].flip(-1))
    assert torch.equal(out[:, 4:], x[:, 4:].flip(-1))


def _aligned_early_batch(b: int, size: int) -> torch.Tensor:
    """RGB carries the pixel coordinates (u, v); the normals are a function of the same (u, v)."""
    v, u = torch.meshgrid(torch.linspace(0, 1, size), torch.linspace(0, 1, size), indexing="ij")
    rgb = torch.stack([u, v, torch.full_like(u, 0.5)])
    n = torch.stack([u - 0.5, v - 0.5, -torch.ones_like(u)])
    n = n / n.norm(dim=0, keepdim=True)
    return torch.cat([rgb, n])[None].expand(b, -1, -1, -1).clone()


def test_early_views_share_one_crop_and_flip():
    torch.manual_seed(0)
    aug = ViewAugmentation(
        "early",
        crop_scale=(0.3, 0.7),
        flip_p=0.5,
        color_jitter_p=0.0,
        grayscale_p=0.0,
        blur_p=0.0,
        normal_blur_p=0.0,  # blurs of either would move values off the pixel coordinates
    )
    out = aug(_aligned_early_batch(16, SIZE))
    u, v = out[:, 0], out[:, 1]
    flipped = (u[:, :, -1] < u[:, :, 0]).all(dim=1)
    assert 0 < int(flipped.sum()) < 16, "expected both flipped and unflipped views in 16 draws"
    sign = torch.where(flipped, -1.0, 1.0)[:, None, None]
    expected = torch.stack([sign * (u - 0.5), v - 0.5, -torch.ones_like(u)], dim=1)
    expected = expected / expected.norm(dim=1, keepdim=True)
    # the crop is not the identity, yet every normal still matches the RGB pixel it lands on
    assert (out[:, 0].amax(dim=(1, 2)) - out[:, 0].amin(dim=(1, 2)) < 0.9).all()
    assert torch.allclose(out[:, 3:], expected, atol=2e-3)


def test_normal_views_stay_unit_and_keep_invalid_pixels_invalid():
    torch.manual_seed(1)
    x = _aligned_early_batch(8, SIZE)[:, 3:]
    x[:, :, :10, :10] = 0.0  # an invalid corner
    out = ViewAugmentation("normal", crop_scale=(0.5, 1.0))(x)
    length = out.norm(dim=1)
    valid = length > 0
    assert torch.allclose(length[valid], torch.ones_like(length[valid]), atol=1e-5)
    assert (~valid).any(dim=(1, 2)).sum() >= 1, "the invalid corner vanished from every view"
    assert (out[~valid.unsqueeze(1).expand_as(out)] == 0).all()


def test_photometric_changes_touch_rgb_only():
    torch.manual_seed(2)
    x = _aligned_early_batch(6, SIZE)
    # a full-frame square crop and no flip: the spatial part is the identity
    aug = ViewAugmentation(
        "early",
        crop_scale=(1.0, 1.0),
        crop_ratio=(1.0, 1.0),
        flip_p=0.0,
        color_jitter_p=1.0,
        grayscale_p=0.0,
        blur_p=1.0,
        normal_blur_p=0.0,  # the normals' own blur: tests below
    )
    out = aug(x)
    assert torch.allclose(out[:, 3:], x[:, 3:], atol=1e-5)
    assert (out[:, :3] - x[:, :3]).abs().amax() > 0.05
    assert out[:, :3].min() >= 0 and out[:, :3].max() <= 1


def test_crop_p_zero_keeps_the_whole_frame_where_it_was():
    """Views without spatial invariance (``crop_p=0, flip_p=0``): the normals, which share every spatial
    change with the RGB, come out unchanged; the RGB gets its photometric change only."""
    torch.manual_seed(4)
    x = _aligned_early_batch(6, SIZE)
    out = ViewAugmentation(
        "early", crop_p=0.0, flip_p=0.0, color_jitter_p=1.0, grayscale_p=0.0, blur_p=0.0, normal_blur_p=0.0
    )(x)
    assert torch.allclose(out[:, 3:], x[:, 3:], atol=1e-6, rtol=0)
    assert (out[:, :3] - x[:, :3]).abs().amax() > 0.05
    with pytest.raises(ValueError, match="crop_p"):
        ViewAugmentation("rgb", crop_p=-0.1)


def test_bad_input_is_refused_with_the_expected_shape():
    with pytest.raises(ValueError, match=r"expected \(B, 3, H, W\), got \(2, 6, 8, 8\)"):
        ViewAugmentation("normal")(torch.zeros(2, 6, 8, 8))
    with pytest.raises(ValueError, match="unknown modality 'depth'"):
        ViewAugmentation("depth")
    with pytest.raises(ValueError, match="crop_scale"):
        ViewAugmentation("rgb", crop_scale=(0.0, 1.0))
    with pytest.raises(ValueError, match="flip_p"):
        ViewAugmentation("rgb", flip_p=1.5)


def test_greenscreen_replaces_the_rgb_background_only():
    torch.manual_seed(3)
    x = _aligned_early_batch(4, SIZE)
    x[:, :3] = torch.tensor([0.1, 0.8, 0.1])[:, None, None]  # a key-green backdrop...
    x[:, :3, 8:24, 8:24] = torch.tensor([0.8, 0.3, 0.2])[:, None, None]  # ...behind a red-brown object
    aug = ViewAugmentation(
        "early",
        crop_scale=(1.0, 1.0),
        crop_ratio=(1.0, 1.0),
        flip_p=0.0,
        color_jitter_p=0.0,
        grayscale_p=0.0,
        blur_p=0.0,
        normal_blur_p=0.0,
        greenscreen_p=1.0,
    )
    out = aug(x)
    assert torch.allclose(out[:, 3:], x[:, 3:], atol=1e-5)
    assert torch.allclose(out[:, :3, 12:20, 12:20], x[:, :3, 12:20, 12:20], atol=1e-4)
    backdrop = out[:, :3, :4, :]
    assert (backdrop - x[:, :3, :4, :]).abs().amax() > 0.1
    assert not torch.allclose(out[0, :3, :4], out[1, :3, :4], atol=1e-3), (
        "each view should get its own background"
    )
    with pytest.raises(ValueError, match="has no RGB channels"):
        ViewAugmentation("normal", greenscreen_p=0.5)


def _crease_normals(b: int, size: int) -> torch.Tensor:
    """Two planes meeting at a vertical crease (normals 90 degrees apart), plus an invalid corner, and a
    smooth component so every channel varies: unit normals (B, 3, H, W), invalid = 0."""
    v, u = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    left = torch.stack([-torch.ones_like(u), 0.3 * v, -torch.ones_like(u)])
    right = torch.stack([torch.ones_like(u), 0.3 * v, -torch.ones_like(u)])
    n = torch.where(u < 0, left, right)
    n = n / n.norm(dim=0, keepdim=True)
    n[:, :5, :5] = 0.0
    return n[None].expand(b, -1, -1, -1).clone()


def _torchvision_blur(normals: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """torchvision's gaussian_blur of each sample, 3x3, at its own sigma (the reference, not renormalised)."""
    from torchvision.transforms.v2.functional import gaussian_blur

    return torch.stack(
        [gaussian_blur(n, [3, 3], [float(s), float(s)]) for n, s in zip(normals, sigma, strict=True)]
    )


def test_normal_blur_at_p1_is_torchvision_s_blur_per_channel_renormalised_invalid_kept():
    x = _crease_normals(6, SIZE)
    view = ViewAugmentation("normal", crop_p=0.0, flip_p=0.0, normal_blur_p=1.0)
    assert view.normal_blur == NormalBlur(p=1.0, sigma=(1.0, 2.0))  # the paper's 3x3, sigma in [1, 2]
    torch.manual_seed(5)
    blurred, sigma = view.normal_blur.draw(6)  # the view's first random draws (no crop, no flip)
    torch.manual_seed(5)
    out = view(x)
    assert blurred.all() and ((sigma >= 1.0) & (sigma <= 2.0)).all() and sigma.unique().numel() == 6
    reference = _torchvision_blur(x, sigma)
    # the paper blurs the (n + 1) / 2 encoding as an image; decoded, that is the same blur of the vectors
    paper = 2.0 * _torchvision_blur((x + 1.0) / 2.0, sigma) - 1.0
    # |n| <= 1 and 9 weights summing to 1: float32 sums differ by a few ulp (6e-8 each), < 1e-6 in all
    assert torch.allclose(paper, reference, atol=1e-6, rtol=0)
    valid = x.abs().sum(1, keepdim=True) > 0
    expected = torch.where(valid, reference / reference.norm(dim=1, keepdim=True), torch.zeros_like(x))
    # kornia's and torchvision's kernels (1e-7) then the division by a length >= 0.7: 2e-6
    assert torch.allclose(out, expected, atol=2e-6, rtol=0)
    # renormalised: unit on valid pixels, which the crease had shortened (by ~20% at sigma 1, per the
    # 1-D weights 0.27 / 0.45 / 0.27: |(0.73, 0.27) / |.|| mixing 90 degrees apart -> 0.78 of unit)
    length = out.norm(dim=1)
    assert torch.allclose(length[valid[:, 0]], torch.ones_like(length[valid[:, 0]]), atol=1e-6)
    assert reference.norm(dim=1)[valid[:, 0]].min() < 0.85
    assert (out[~valid.expand_as(out)] == 0).all()  # invalid pixels stay invalid
    assert not torch.allclose(out, x, atol=1e-3)  # and the blur did something


def test_normal_blur_at_p0_leaves_the_view_unblurred():
    x = _crease_normals(4, SIZE)
    out = ViewAugmentation("normal", crop_p=0.0, flip_p=0.0, normal_blur_p=0.0)(x)
    # the view still renormalises unit float32 vectors, which moves them by a few ulp (< 1e-6); a blur
    # moves the crease pixels by > 0.1 (the test above)
    assert torch.allclose(out, x, atol=1e-6, rtol=0)
    assert ViewAugmentation("normal", normal_blur_p=0.0).normal_blur is None
    assert ViewAugmentation("rgb").normal_blur is None  # no normal channels
    # p in between: the draw decides per sample; unblurred samples pass through bit for bit
    blur = NormalBlur(p=0.5)
    torch.manual_seed(0)
    picked, _ = blur.draw(8)
    torch.manual_seed(0)
    mixed = blur(_crease_normals(8, SIZE))
    assert 0 < int(picked.sum()) < 8
    assert torch.equal(mixed[~picked], _crease_normals(8, SIZE)[~picked])
    with pytest.raises(ValueError, match=r"normal_blur_p: expected a probability"):
        ViewAugmentation("normal", normal_blur_p=2.0)


def test_early_views_blur_the_normal_channels_with_the_normal_blur_only():
    x = torch.cat([torch.rand(3, 3, SIZE, SIZE), _crease_normals(3, SIZE)], dim=1)
    view = ViewAugmentation(
        "early", crop_p=0.0, flip_p=0.0, color_jitter_p=0.0, grayscale_p=0.0, blur_p=0.0, normal_blur_p=1.0
    )
    torch.manual_seed(7)
    _, sigma = view.normal_blur.draw(3)
    torch.manual_seed(7)
    out = view(x)
    assert torch.equal(out[:, :3], x[:, :3])
    reference = _torchvision_blur(x[:, 3:], sigma)
    valid = x[:, 3:].abs().sum(1, keepdim=True) > 0
    expected = torch.where(
        valid, reference / reference.norm(dim=1, keepdim=True), torch.zeros_like(reference)
    )
    assert torch.allclose(out[:, 3:], expected, atol=2e-6, rtol=0)  # tolerance: the test above
