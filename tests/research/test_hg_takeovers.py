"""research.hg_takeovers: a checkpoint's rollouts with the demonstrator's takeovers, recorded with their references."""

import json
from pathlib import Path

from research import hg_takeovers
from studio.episodes import EpisodeLibrary
from studio.workflows.takeover import OPERATOR_SOURCE

SHIPPED = Path(__file__).resolve().parents[2] / "policy" / "pretrained" / "sknet_dagger.pt"


def test_each_scene_gives_a_reference_and_a_rollout_whose_drivers_add_up(tmp_path, capsys):
    data = tmp_path / "data"
    assert hg_takeovers.main(["--checkpoint", str(SHIPPED), "--data", str(data), "--bed-heights", "65",
                              "--rollouts", "1", "--steps", "40", "--corridor-cm", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["rollouts"] == 1 and out["steps"] == 40
    scene = out["scenes"][0]
    with EpisodeLibrary(data) as library:
        rollout, reference = library.get(scene["rollout_id"]), library.get(scene["reference_id"])
        drivers = library.read(rollout.id).drivers
    assert rollout.source == "policy" and "rollout" in rollout.labels.tags
    assert reference.source == "scripted" and "relabel-only" in reference.labels.tags
    # a 0.5 cm corridor: the shipped policy leaves it, so the operator drives some steps
    assert out["operator_steps"] == drivers.count(OPERATOR_SOURCE) == scene["operator_steps"] > 0
    assert set(drivers) <= {"sknet", OPERATOR_SOURCE}
