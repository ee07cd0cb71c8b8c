"""The fused depth -> normals kernel: same results as the torch implementation, build cache, fallbacks."""

from __future__ import annotations

import math
import multiprocessing as mp

import pytest
import torch

from lerobot_normals.envs.reference_scene import ReferenceScene
from lerobot_normals.normals import _native, depth_to_normals, intrinsics_from_fovy

pytestmark = pytest.mark.skipif(
    _native._compiler() is None, reason="no C compiler: the kernel cannot be built"
)


def _both(depth, K, **kwargs):
    native = depth_to_normals(depth, K, backend="native", **kwargs)
    reference = depth_to_normals(depth, K, backend="torch", **kwargs)
    return native, reference


def _assert_same(native, reference):
    (n_native, v_native), (n_ref, v_ref) = native, reference
    assert n_native.shape == n_ref.shape and v_native.dtype == torch.bool
    assert torch.equal(v_native, v_ref)
    assert (n_native - n_ref).abs().max() <= 1e-5  # last-bit differences only (fused multiply-adds)
    assert (n_native[~v_native.expand_as(n_native)] == 0).all()


@pytest.fixture(scope="module")
def scene_views():
    scene = ReferenceScene(96, 80)
    views = [scene.render(camera) for camera in scene.cameras]
    scene.close()
    return views


def test_matches_torch_on_rendered_scene_every_camera(scene_views):
    depth = torch.stack([torch.from_numpy(v.depth)[None] for v in scene_views])
    K = torch.stack([torch.from_numpy(v.intrinsics).float() for v in scene_views])  # per-item intrinsics
    native, reference = _both(depth, K)
    _assert_same(native, reference)
    assert native[1].float().mean() > 0.5  # the comparison covers real surfaces, not an empty image


def test_matches_torch_on_hostile_depth():
    """Noise, holes of every kind, a far plane, range depth, non-square pixels, float64 input."""
    gen = torch.Generator().manual_seed(0)
    depth = (1.0 + 0.5 * torch.rand(5, 1, 37, 53, generator=gen)).double()
    depth[0, 0, 3:9, 4:20] = 0.0
    depth[1, 0, ::7] = math.nan
    depth[2, 0, :, ::5] = math.inf
    depth[3] = -1.0
    K = torch.tensor([[40.0, 0, 26.0], [0, 55.0, 18.0], [0, 0, 1]])
    _assert_same(*_both(depth, K, max_depth=1.4))
    _assert_same(*_both(depth, K, depth_is_range=True, max_grazing_angle_deg=60.0))
    square = intrinsics_from_fovy(37, 53, 70.0)
    _assert_same(*_both(depth.float(), square, min_depth=1.1))


def test_tiny_images_and_single_item():
    depth = torch.tensor([[[[1.0, 1.1], [1.2, 1.3]]]])
    _assert_same(*_both(depth, intrinsics_from_fovy(2, 2, 60.0)))


def test_auto_uses_the_kernel_on_cpu(monkeypatch):
    calls = []
    real = _native.depth_to_normals_native
    monkeypatch.setattr(_native, "depth_to_normals_native", lambda *a: calls.append(1) or real(*a))
    depth = torch.full((1, 1, 8, 8), 2.0)
    K = intrinsics_from_fovy(8, 8, 60.0)
    depth_to_normals(depth, K)
    assert calls == [1]
    depth_to_normals(depth, K, backend="torch")
    assert calls == [1]
    normals, _ = depth_to_normals(depth.clone().requires_grad_(True), K)  # not differentiable: detached
    assert calls == [1, 1] and not normals.requires_grad
    with pytest.raises(ValueError, match="backend='native'.*CPU tensor, got device=meta"):
        depth_to_normals(depth.to("meta"), K, backend="native")
    with pytest.raises(ValueError, match="backend must be"):
        depth_to_normals(depth, K, backend="cuda")


def test_no_compiler_falls_back_and_says_why(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv(_native.CACHE_ENV, str(tmp_path / "cache"))
    _native._load.cache_clear()
    try:
        assert not _native.available()
        assert "no C compiler" in _native.unavailable_reason()
        depth = torch.full((1, 1, 8, 8), 2.0)
        normals, valid = depth_to_normals(depth, intrinsics_from_fovy(8, 8, 60.0))  # auto: torch path
        assert valid.all() and torch.allclose(normals[0, :, 4, 4], torch.tensor([0.0, 0.0, -1.0]))
        with pytest.raises(_native.NativeKernelUnavailable, match="no C compiler"):
            depth_to_normals(depth, intrinsics_from_fovy(8, 8, 60.0), backend="native")
    finally:
        _native._load.cache_clear()


def test_build_is_cached_per_source_on_disk(monkeypatch, tmp_path):
    monkeypatch.setenv(_native.CACHE_ENV, str(tmp_path))
    _native._load.cache_clear()
    try:
        assert _native.available()
        built = sorted(tmp_path.glob("depth_to_normals-*.so"))
        assert len(built) == 1 and not list(tmp_path.glob("tmp*"))  # no temporary left behind
        stamp = built[0].stat().st_mtime_ns
        _native._load.cache_clear()
        assert _native.available() and built[0].stat().st_mtime_ns == stamp  # loaded, not rebuilt
    finally:
        _native._load.cache_clear()


def test_compile_error_is_reported(monkeypatch, tmp_path):
    bad_cc = tmp_path / "cc"
    bad_cc.write_text("#!/bin/sh\necho 'cc: fatal error: broken toolchain' >&2\nexit 1\n")
    bad_cc.chmod(0o755)
    monkeypatch.setenv("CC", str(bad_cc))
    monkeypatch.setenv(_native.CACHE_ENV, str(tmp_path / "cache"))
    _native._load.cache_clear()
    try:
        assert "broken toolchain" in _native.unavailable_reason()
    finally:
        _native._load.cache_clear()


def _child(queue):
    depth = torch.full((4, 1, 8, 8), 2.0)
    normals, valid = depth_to_normals(depth, intrinsics_from_fovy(8, 8, 60.0), backend="native")
    queue.put(bool(valid.all()) and float(normals[:, 2].mean()))


def test_thread_pool_survives_fork():
    """A forked DataLoader worker must not wait on the parent's (absent) pool threads."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # a pool of two threads in the parent; restored so later tests keep theirs
    try:
        depth_to_normals(torch.full((4, 1, 8, 8), 2.0), intrinsics_from_fovy(8, 8, 60.0), backend="native")
        ctx = mp.get_context("fork")
        queue = ctx.Queue()
        proc = ctx.Process(target=_child, args=(queue,))
        proc.start()
        proc.join(timeout=60)
        assert proc.exitcode == 0
        assert queue.get(timeout=5) == pytest.approx(-1.0)
    finally:
        torch.set_num_threads(threads)
