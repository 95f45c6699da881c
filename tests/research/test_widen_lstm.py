"""research.widen_lstm: a wider LSTM state that, until trained, drives exactly as the original."""

from pathlib import Path

import numpy as np
import pytest
import torch

from policy.checkpoint import load_checkpoint, save_checkpoint
from policy.infer import PolicyRunner
from policy.model.sarnn import SARNN
from research import widen_lstm
from studio.sim import World, WorldConfig
from studio.sim.types import Command, ImpedanceMode
from studio.sim.world import MannequinPlacement

ROOT = Path(__file__).resolve().parents[2]

SHIPPED = ROOT / "policy" / "pretrained" / "sknet_dagger.pt"


@pytest.mark.parametrize("options, hidden", [(["--hidden", "96"], 96), (["--hidden", "96", "--point-skip"], 96),
                                             (["--point-skip"], 64)])
def test_the_widened_policy_commands_what_the_original_does(tmp_path, options, hidden):
    out = tmp_path / "wide.pt"
    assert widen_lstm.main([str(SHIPPED), str(out), *options]) == 0
    wide = load_checkpoint(out)
    assert wide.metadata.model.hidden_size == wide.metadata.train_config.model.hidden_size == hidden
    assert wide.state_dict["lstm.weight_hh_l0"].shape == (4 * hidden, hidden)
    skip = "--point-skip" in options
    assert wide.metadata.model.point_skip == wide.metadata.train_config.model.point_skip == skip
    assert ("point_skip.weight" in wide.state_dict) == skip
    original, widened = PolicyRunner.load(SHIPPED), PolicyRunner.load(out)
    world = World(WorldConfig())
    try:
        obs = world.reset(bed_height_cm=62.0, placement=MannequinPlacement.sample(7))
        original.reset(obs)
        widened.reset(obs)
        for _ in range(25):  # the recurrence carries the new units along: any leak would grow
            a, b = original.step(obs), widened.step(obs)
            np.testing.assert_allclose(b.joint_targets_rad, a.joint_targets_rad, atol=1e-5)
            np.testing.assert_allclose(b.points_predicted_px, a.points_predicted_px, atol=1e-4)
            obs = world.step(Command.from_array(a.joint_targets_rad, ImpedanceMode.HARD, "sknet"))
        if hidden > 64:
            assert widened.recurrent_state[0][..., 64:].abs().max() > 0  # the new units are live, not dead
    finally:
        world.close()


def test_a_narrower_or_out_of_range_state_and_a_missing_checkpoint_are_refused(tmp_path, capsys):
    assert widen_lstm.main([str(SHIPPED), str(tmp_path / "a.pt"), "--hidden", "64"]) == 2
    assert "does not widen" in capsys.readouterr().err
    assert widen_lstm.main([str(SHIPPED), str(tmp_path / "b.pt"), "--hidden", "5000"]) == 2
    assert "--hidden 5000" in capsys.readouterr().err
    assert widen_lstm.main([str(tmp_path / "none.pt"), str(tmp_path / "c.pt"), "--hidden", "96"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert widen_lstm.main([str(SHIPPED), str(tmp_path / "d.pt"), "--point-skip"]) == 0
    assert widen_lstm.main([str(tmp_path / "d.pt"), str(tmp_path / "e.pt"), "--point-skip"]) == 2
    assert "has a point skip already: drop --point-skip" in capsys.readouterr().err
    (tmp_path / "d.pt").unlink()
    with pytest.raises(SystemExit) as nothing_asked:
        widen_lstm.main([str(SHIPPED), str(tmp_path / "f.pt")])
    assert nothing_asked.value.code == 2 and "give --hidden, --point-skip or both" in capsys.readouterr().err
    assert not any(tmp_path.glob("*.pt"))  # nothing written


def test_a_policy_with_a_trained_point_skip_keeps_it_when_widened(tmp_path, capsys):
    skipped = tmp_path / "skip.pt"
    assert widen_lstm.main([str(SHIPPED), str(skipped), "--point-skip"]) == 0
    source = load_checkpoint(skipped)
    model = SARNN(source.metadata.model)
    model.load_state_dict(source.state_dict)
    with torch.no_grad():
        model.point_skip.weight.normal_(0.0, 0.1)  # as if trained
    save_checkpoint(skipped, model, source.metadata)
    capsys.readouterr()
    assert widen_lstm.main([str(skipped), str(tmp_path / "wide.pt"), "--hidden", "96"]) == 0
    assert "point skip" in capsys.readouterr().out
    wide = load_checkpoint(tmp_path / "wide.pt")
    assert wide.metadata.model.point_skip and wide.metadata.model.hidden_size == 96
    assert torch.equal(wide.state_dict["point_skip.weight"], model.point_skip.weight)
