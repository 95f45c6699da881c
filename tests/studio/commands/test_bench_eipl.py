"""`studio bench policy --eipl DIR`: a folder that is not an EIPL checkout is refused in one line,
as --eipl for another bench; the timing harness drives a checkout's SARNN and tutorial trainer as
EIPL's tutorial does (checked on a small stand-in checkout with the same interfaces: EIPL itself
is not on the package registries)."""

from __future__ import annotations

import textwrap

import pytest

from studio.bench.eipl import TUTORIAL_TRAINER, load_eipl, time_eipl
from studio.commands.main import main

_SARNN = '''
import torch, torch.nn as nn
class SARNN(nn.Module):
    instances = []
    def __init__(self, rec_dim, k_dim=5, joint_dim=14, temperature=1e-4, heatmap_size=0.1, kernel_size=3, im_size=[64, 64]):
        super().__init__()
        self.joint_dim, self.rec_dim, self.k_dim = joint_dim, rec_dim, k_dim
        self.cell = nn.LSTMCell(joint_dim, rec_dim)
        self.out = nn.Linear(rec_dim, joint_dim)
        SARNN.instances.append(self)
    def forward(self, xi, xv, state=None):
        assert xi.shape[1:] == (3, 64, 64) and xv.shape[1] == self.joint_dim
        h, c = self.cell(xv, state)
        pts = torch.zeros(xv.shape[0], 2 * self.k_dim)
        return xi, self.out(h), pts, pts, (h, c)
'''

_TRAINER = '''
import torch
class fullBPTTtrainer:
    epochs = 0
    def __init__(self, model, optimizer, loss_weights=[1.0, 1.0], device="cpu"):
        self.model, self.optimizer, self.loss_weights = model, optimizer, loss_weights
    def process_epoch(self, data, training=True):
        fullBPTTtrainer.epochs += 1
        for (x_img, x_joint), (y_img, y_joint) in data:
            assert x_img.shape[1:] == (260, 3, 64, 64) and x_joint.shape[1:] == (260, 28) and x_img.shape[0] <= 5
        return 0.0
'''


def _fake_checkout(root):
    (root / "eipl" / "model").mkdir(parents=True)
    (root / "eipl" / "__init__.py").write_text("")
    (root / "eipl" / "model" / "__init__.py").write_text("from .SARNN import SARNN\n")
    (root / "eipl" / "model" / "SARNN.py").write_text(textwrap.dedent(_SARNN))
    (root / TUTORIAL_TRAINER).parent.mkdir(parents=True)
    (root / TUTORIAL_TRAINER).write_text(textwrap.dedent(_TRAINER))
    return root


def test_a_folder_that_is_not_an_eipl_checkout_is_refused_before_anything_is_timed(tmp_path, capsys, monkeypatch):
    import studio.bench.policy as bench_policy

    def must_not_run(**kwargs):
        raise AssertionError("the bench ran before the folder was checked")

    monkeypatch.setattr(bench_policy, "benchmark", must_not_run)
    assert main(["bench", "policy", "--eipl", str(tmp_path), "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1
    assert "is not a checkout of ogata-lab/eipl" in err


@pytest.mark.parametrize("which", ["sim", "ik"])
def test_eipl_is_refused_for_other_benches(which, tmp_path, capsys):
    assert main(["bench", which, "--eipl", str(tmp_path), "--json"]) == 2
    assert f"--eipl is for `studio bench policy`, not `studio bench {which}`" in capsys.readouterr().err


def test_the_harness_times_the_checkouts_trainer_on_the_bench_shape(tmp_path, monkeypatch):
    import sys

    checkout = _fake_checkout(tmp_path / "eipl_checkout")
    monkeypatch.setattr(sys, "path", list(sys.path))
    for name in [m for m in sys.modules if m == "eipl" or m.startswith("eipl.")]:
        monkeypatch.delitem(sys.modules, name)
    result = time_eipl(load_eipl(checkout), epochs=2, seed=0, threads=1)
    from eipl.model import SARNN

    assert SARNN.instances[-1].joint_dim == 28 and SARNN.instances[-1].rec_dim == 50
    assert len(result["epochs_s"]) == 2 and result["epoch_s"] >= 0.0 and result["batch"] == 5
    assert result["threads"] == 1
    assert 0.0 < result["infer_ms_p50"] <= result["infer_ms_p99"]
