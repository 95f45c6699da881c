"""`studio probe`: the teacher-forced counterfactual that says whether a policy's step follows
the images or the joints it reads."""

from __future__ import annotations

import json

import pytest
import torch

from policy.data import load_dataset
from policy.model import SARNN, ModelConfig
from policy.exceptions import ProbeError
from policy.probe import input_reliance
from studio.commands.main import main as studio_main
from studio.episodes import EpisodeLibrary
from policy_support import one_torch_thread, two_demonstrations  # noqa: F401  (autouse fixture)

EDGES = (0, 40, 120)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """Two scripted demonstrations at 59 and 71 cm, recorded as `studio demo` records them."""
    return two_demonstrations(tmp_path_factory.mktemp("policy-probe-data"), seed=5)


@pytest.fixture(scope="module")
def dataset(data_dir):
    with EpisodeLibrary(data_dir) as library:
        summaries = library.list()
        return load_dataset(library, summaries), [s.bed_height_cm for s in summaries]


def _model() -> SARNN:
    torch.manual_seed(0)
    return SARNN(ModelConfig())


def test_a_model_blind_to_the_images_gets_no_image_share(dataset):
    """Cut the LSTM's visual inputs: swapping in the other bed's images cannot move the step."""
    data, heights = dataset
    model = _model()
    visual = 4 * model.config.attention_points
    with torch.no_grad():
        model.lstm.weight_ih_l0[:, :visual] = 0.0
    report = input_reliance(model, data, heights, EDGES)
    assert report.pairs == 2  # each demonstration against the other
    for window in report.windows:
        assert window.images == pytest.approx(0.0, abs=1e-6)
        assert abs(window.joints - window.joints_if_ignored) > 1e-3  # the joints still move it
        assert window.demonstrated_rms > 0


def test_a_model_blind_to_the_joints_follows_the_images_and_its_joint_share_is_the_reading_alone(dataset):
    """Cut the proprioceptive input instead: the prediction cannot follow the joints, so their
    share is only the moved reading the step is measured from (−⟨J_b − J_a, d⟩ / ⟨d, d⟩), and
    swapping both inputs adds the two shares."""
    data, heights = dataset
    model = _model()
    visual = 4 * model.config.attention_points
    with torch.no_grad():
        model.lstm.weight_ih_l0[:, visual:] = 0.0
    report = input_reliance(model, data, heights, EDGES)
    angles = data.joints[:, :-1, :14]
    steps = data.joints[:, 1:, :14] - angles
    for window, lo, hi in zip(report.windows, EDGES[:-1], EDGES[1:]):
        reading_only = []
        for a, b in ((0, 1), (1, 0)):
            d = (steps[b] - steps[a])[lo:hi]
            reading_only.append(float(-((angles[b] - angles[a])[lo:hi] * d).sum() / (d * d).sum()))
        assert window.joints_if_ignored == pytest.approx(sum(reading_only) / 2, rel=1e-3)
        assert window.joints == pytest.approx(window.joints_if_ignored, abs=1e-4)
        assert window.images is not None and abs(window.images) > 1e-4
        assert window.both == pytest.approx(window.images + window.joints, abs=1e-3)


@pytest.mark.parametrize("head", ["change", "velocity"])
def test_for_a_head_that_adds_to_a_prior_ignoring_the_joints_is_measured_from_that_prior(dataset, head):
    """A change/velocity head starts at zero (its network adds nothing): then the joints' share
    is all the prior's, which is what "if ignored" must say."""
    data, heights = dataset
    torch.manual_seed(0)
    model = SARNN(ModelConfig(joint_prediction=head))
    report = input_reliance(model, data, heights, EDGES)
    for window in report.windows:
        assert window.images == pytest.approx(0.0, abs=1e-6)
        assert window.joints == pytest.approx(window.joints_if_ignored, abs=1e-4)
    assert model.training  # the caller's mode is left as it was


def test_one_bed_height_or_bad_windows_are_clear_errors(dataset):
    data, heights = dataset
    with pytest.raises(ProbeError, match="two or more bed heights"):
        input_reliance(_model(), data, [65.0, 65.0], EDGES)
    for edges in ((0, 400), (-300, -100), (40, 10), (5,)):
        with pytest.raises(ProbeError, match="window edges"):
            input_reliance(_model(), data, heights, edges)


def test_the_probe_command_reads_the_checkpoints_own_demonstrations(data_dir, tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert studio_main(["train", "--epochs", "1", "--data", str(data_dir), "--out", str(run_dir),
                        "--threads", "1", "--set", "snapshot_every=0"]) == 0
    capsys.readouterr()
    assert studio_main(["probe", "--checkpoint", str(run_dir / "best.pt"), "--data", str(data_dir),
                        "--windows", "0,40,120", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["pairs"] == 2
    assert [(w["start_step"], w["stop_step"]) for w in report["windows"]] == [(0, 40), (40, 120)]
    assert all(isinstance(w["images"], float) and isinstance(w["joints"], float) for w in report["windows"])
    assert studio_main(["probe", "--checkpoint", str(run_dir / "best.pt"), "--json"]) == 0  # the run's own data
    assert json.loads(capsys.readouterr().out)["pairs"] == 2
    for args, says in (([str(tmp_path / "missing.pt"), "--data", str(data_dir)], "no checkpoint"),
                       ([str(run_dir / "best.pt"), "--data", str(tmp_path / "nowhere")], "no episode data folder"),
                       ([str(run_dir / "best.pt"), "--data", str(data_dir), "--windows=-5,10"], "window edges"),
                       ([str(run_dir / "best.pt"), "--data", str(tmp_path / "empty")], "no episode")):
        (tmp_path / "empty").mkdir(exist_ok=True)
        assert studio_main(["probe", "--checkpoint", *args]) == 2
        assert says in capsys.readouterr().err
    assert not (tmp_path / "nowhere").exists()  # a read-only command creates no library
