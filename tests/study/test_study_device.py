"""``lerobot-normals study --device``: what the flag resolves to on this machine, and what is refused.

This machine has no GPU, so a GPU is faked by patching torch's availability checks; the training,
pretraining and evaluation flags each device reaches are checked in test_study_resume.py.
"""

from __future__ import annotations

import pytest
import torch

from lerobot_normals.devices import resolve_device
from lerobot_normals.scripts import cli
from lerobot_normals.study import worker
from lerobot_normals.study.config import StudyConfig


def _no_accelerator(monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    monkeypatch.setattr(torch.xpu, "is_available", lambda: False)


def test_cpu_is_the_default_and_auto_takes_a_gpu_only_where_there_is_one(monkeypatch) -> None:
    assert StudyConfig(preset="quick").device == "cpu"
    _no_accelerator(monkeypatch)
    assert resolve_device("auto") == "cpu"
    assert StudyConfig(preset="quick", device="auto").device == "cpu"  # recorded as the device used
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda"
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda") == "cuda" and resolve_device("cuda:1") == "cuda:1"


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("cuda", r"--device='cuda': Requested device 'cuda' but CUDA is not available\. Use --device=cpu"),
        ("cuda:0", r"--device='cuda:0': .*CUDA is not available"),
        ("mps", r"--device='mps': .*MPS is not available"),
        ("gpu", r"--device='gpu': .*device type.*Use --device=cpu, or --device=auto"),
    ],
)
def test_a_device_that_is_not_here_or_not_a_device_is_refused_by_name(monkeypatch, name, message) -> None:
    _no_accelerator(monkeypatch)
    with pytest.raises(ValueError, match=message):
        StudyConfig(preset="quick", device=name)


def test_a_cuda_index_past_the_visible_gpus_is_refused(monkeypatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(ValueError, match=r"--device='cuda:1': torch sees 1 CUDA device\(s\)"):
        resolve_device("cuda:1")


def test_the_cli_says_so_in_one_line_and_exits_2(monkeypatch, capsys) -> None:
    _no_accelerator(monkeypatch)
    assert cli.main(["study", "--preset=quick", "--device=cuda"]) == 2
    err = capsys.readouterr().err
    assert "lerobot-normals study: error:" in err and "--device='cuda'" in err
    assert "Traceback" not in err


def test_the_eval_worker_puts_the_policy_on_the_spec_s_device(monkeypatch) -> None:
    seen = []
    monkeypatch.setattr(worker, "_eval_one", lambda policy_dir, job, device="cpu": seen.append(device))
    monkeypatch.setattr("lerobot_normals.register_all", lambda: None)
    worker.run_eval({"policy_dir": "p", "device": "cuda:1", "jobs": [{}, {}]})
    worker.run_eval({"policy_dir": "p", "jobs": [{}]})  # a spec written before --device: the CPU
    assert seen == ["cuda:1", "cuda:1", "cpu"]


def test_the_learned_estimators_and_pretrain_resolve_devices_the_same_way(
    monkeypatch, tmp_path, capsys
) -> None:
    from lerobot_normals.normals.estimators.base import resolve_device as estimator_device

    _no_accelerator(monkeypatch)
    assert estimator_device(None) == torch.device("cpu") and estimator_device("auto") == torch.device("cpu")
    assert estimator_device(torch.device("cpu")) == torch.device("cpu")
    with pytest.raises(ValueError, match=r"^device='cuda': .*CUDA is not available\. Use device=cpu"):
        estimator_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert estimator_device(None) == torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    # pretrain checks its --device before it reads a frame: no dataset is needed to be refused
    argv = [
        "pretrain",
        f"--dataset.root={tmp_path / 'missing'}",
        f"--output_dir={tmp_path / 'o'}",
        "--device=cuda",
    ]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "lerobot-normals pretrain: error: --device='cuda'" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
