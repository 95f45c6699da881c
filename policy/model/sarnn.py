"""SARNN (EIPL's spatial attention RNN) with optional SKNet proprioceptive attention.

Per step the model reads the left image I_l(t), the initial right image I_r(0) and
J(t) = [angles, torques] and predicts I_l(t+1) and J(t+1):

* Left Feature Extraction: conv stack → feature map (only needed for the image prediction).
* Left / Right Attention Point Extraction: conv stack + spatial softmax → 5 points each
  (the right one on I_r(0), once per sequence).
* Proprioceptive attention (``kind="sknet"``): SKNet over J; ``baseline`` feeds raw J.
* LSTM over [left points, right points, J features] → joint head (J(t+1)) and point head
  (f̂(t+1)).
* Inverse spatial softmax of f̂(t+1) × left feature map → transposed-conv image decoder.

With teacher forcing nothing before the LSTM depends on its state, so :meth:`SARNN.forward`
runs the conv stacks over all B×T images in one batched call, only the LSTM steps through
time, and the decoder runs batched after it. The same method with T = 1 and a carried state
is the closed-loop step.
"""

from __future__ import annotations

import math
from contextlib import nullcontext
from dataclasses import dataclass, field

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

from policy.model.config import ModelConfig
from policy.model.layers import ConvStack, ImageDecoder, InverseSpatialSoftmax, SpatialSoftmax, conv_output_size
from policy.model.sknet import BranchMaps, SelectiveKernel

LSTMState = tuple[torch.Tensor, torch.Tensor]

# Images per conv call. The stacks run over all B×T images, but in chunks of this size: a
# chunk's activations stay in cache from one layer to the next (measured ~2× faster on the
# 2-core CPU than one call over all images, and than EIPL's 9 images per step).
CONV_CHUNK_IMAGES = 96

# Right-point standardisation (ModelConfig.right_point_norm): the spread divided by never
# goes below this (~0.6 px of the attention map), so points that hardly vary between
# episodes are not blown up into noise.
RIGHT_POINT_MIN_STD = 0.01
#: what :class:`PlacementReadout` reads out: the mannequin's dx (cm), dy (cm), dyaw (°)
PLACEMENT_CHANNELS = 3
#: its unit output: about the placement's range (±3 cm, ±3°), so the weights stay of order 1
PLACEMENT_UNIT = 3.0
#: the readout starts from nothing while the model it reads is trained: it learns this many
#: times faster (measured: at the fine-tuning rate it had fitted 13 % of the placement's
#: variance after 6 epochs, too slowly to pass much gradient on)
PLACEMENT_READOUT_LR_FACTOR = 10.0
#: the point skip (``ModelConfig.point_skip``) starts from zero beside a trained model: it learns
#: this many times faster (measured: at the model's fine-tuning rate its weights stayed at
#: ~0.004, max 0.03, after 12 epochs — next to nothing, as the points move by a few
#: hundredths of the image between scenes)
POINT_SKIP_LR_FACTOR = 10.0


@dataclass
class SarnnOutput:
    """One forward pass over ``B`` sequences of ``T`` steps.

    Attributes:
        joints: ``[B, T, 2·joints]`` predicted J(t+1) (normalised).
        points_left: ``[B, T, K, 2]`` current attention points f̂(t) of the left image.
        points_predicted: ``[B, T, K, 2]`` predicted points f̂(t+1).
        points_right: ``[B, K, 2]`` attention points of I_r(0).
        images: ``[B, T, 3, H, W]`` predicted I_l(t+1), or None when not decoded.
        sk_a, sk_b: ``[B, T, channels]`` SKNet branch weights (None for the baseline).
        state: LSTM (h, c) after the last step.
        joint_scale: ``[2·joints]`` the unit each joint channel's error is measured in by
            :func:`prediction_loss` (the model's step scale for change/velocity heads, else None).
        joints_ahead: ``[B, T, H − 1, 2·joints]`` predicted J(t+2) … J(t+H) when the model's
            ``joint_horizon`` H > 1, else None.
        hidden: ``[B, T, hidden]`` the LSTM's output at every step (what the heads read; an
            auxiliary readout such as :class:`PlacementReadout` reads it too).
    """

    joints: torch.Tensor
    points_left: torch.Tensor
    points_predicted: torch.Tensor
    points_right: torch.Tensor
    images: torch.Tensor | None
    sk_a: torch.Tensor | None
    sk_b: torch.Tensor | None
    state: LSTMState
    joint_scale: torch.Tensor | None = None
    joints_ahead: torch.Tensor | None = None
    hidden: torch.Tensor | None = None


class LossWeights(BaseModel):
    """Weights of the terms of E = sum over t of (image MSE + joint MSE) + E_a, the joint MSE split
    into its angle and torque halves.

    The paper's E weighs them all 1; the joints get more weight here (angles 30, torques 3) so
    that they are fitted within a CPU budget of a few hundred epochs (why, measured:
    docs/research/train-knobs.md). With a change-predicting head (``ModelConfig.joint_prediction``)
    the joint errors are measured in units of each channel's typical step
    (``SarnnOutput.joint_scale``) instead, where "no change" costs about 1.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    image: float = Field(default=1.0, ge=0.0, description="Weight of the image term.")
    angle: float = Field(default=30.0, ge=0.0, description="Weight of the joint-angle half of the joint term.")
    torque: float = Field(default=3.0, ge=0.0, description="Weight of the torque half of the joint term.")
    attention: float = Field(default=1.0, ge=0.0, description="Weight of the attention term E_a.")
    angle_channels: tuple[float, ...] | None = Field(
        default=None,
        description="Relative weight of each angle channel inside the angle term (left arm's joints 1-7, then "
                    "the right arm's), rescaled to mean 1 so angle keeps its meaning; null: all alike. E.g. more "
                    "weight on the joints that move the palm most.")
    palm: float = Field(
        default=0.0, ge=0.0, allow_inf_nan=False,
        description="Weight of the palms' position error in cm^2 (0: off): the angle error mapped through each "
                    "target state's palm Jacobian (policy.kinematics), so a joint's error counts as much as it "
                    "moves a palm in that pose. The log gets train_palm_loss_cm2 / validation_palm_loss_cm2.")
    placement: float = Field(
        default=0.0, ge=0.0, allow_inf_nan=False,
        description="Weight of the mannequin-placement term in cm^2 (0: off): a linear readout of the LSTM state "
                    "(PlacementReadout, trained beside the model at 10x its learning rate and kept in last.pt's "
                    "resume state, not in the policy) is asked at every step where the mannequin lies (dx, dy in "
                    "cm, dyaw in degrees, from the episode's metadata), so the state has to carry it. The log gets "
                    "train_placement_loss_cm2 / validation_placement_loss_cm2.")

    @model_validator(mode="after")
    def _channel_weights_usable(self) -> "LossWeights":
        w = self.angle_channels
        if w is not None and (not all(math.isfinite(x) and x >= 0.0 for x in w) or sum(w) <= 0.0):
            raise ValueError("angle_channels must be finite, ≥ 0 and not all 0")
        return self

    def angle_channel_weights(self, channels: int) -> torch.Tensor | None:
        """The per-channel weights, mean 1, for ``channels`` angle channels (None: all alike)."""
        if self.angle_channels is None:
            return None
        if len(self.angle_channels) != channels:
            raise ValueError(f"angle_channels has {len(self.angle_channels)} weights for {channels} angle channels")
        w = torch.tensor(self.angle_channels, dtype=torch.float32)
        return w * (channels / w.sum())

    @model_validator(mode="before")
    @classmethod
    def _older_fields(cls, data: object) -> object:
        # configs written before the split had one ``joint`` weight for both halves
        if isinstance(data, dict) and "joint" in data:
            data = dict(data)
            joint = data.pop("joint")
            data.setdefault("angle", joint)
            data.setdefault("torque", joint)
        return data


@dataclass
class LossTerms:
    """The loss and its parts (each a scalar tensor; ``joint`` is the unweighted MSE over all
    28 channels; ``palm`` the mean squared palm displacement in cm², 0 when not computed)."""

    total: torch.Tensor
    image: torch.Tensor
    joint: torch.Tensor
    angle: torch.Tensor
    torque: torch.Tensor
    attention: torch.Tensor
    palm: torch.Tensor = field(default_factory=lambda: torch.zeros(()))
    placement: torch.Tensor = field(default_factory=lambda: torch.zeros(()))


class PlacementReadout(nn.Module):
    """LSTM state ``[..., hidden]`` → the mannequin's placement ``[..., 3]`` (dx cm, dy cm, dyaw °).

    Training only (``LossWeights.placement``): its error pulls the visual path and the LSTM
    toward a state that knows where the mannequin lies. The policy never runs it, and it is
    not saved in the model's checkpoint (only in ``last.pt``'s resume state)."""

    def __init__(self, hidden_size: int) -> None:
        super().__init__()
        self.linear = nn.Linear(hidden_size, PLACEMENT_CHANNELS)

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        return PLACEMENT_UNIT * self.linear(hidden)


class SARNN(nn.Module):
    """The policy network (see the module docstring).

    Args:
        config: Architecture; ``config.kind`` picks SKNet or the EIPL baseline.

    Attributes:
        bf16_convolutions: Run the conv stacks and the image decoder under bfloat16 autocast
            (the LSTM, heads, SKNet and spatial softmax stay float32). A runtime switch, not
            part of the architecture.
        conv_chunk_images: Images per conv call (a speed setting; results do not depend on it).
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c1, c2 = config.conv_channels
        k, slope = config.attention_points, config.negative_slope
        side = conv_output_size(config.image_size_px)
        self.left_features = ConvStack(3, (c1, c2, k), slope)
        self.left_attention = ConvStack(3, (c1, c2, k), slope)
        self.right_attention = ConvStack(3, (c1, c2, k), slope)
        self.spatial_softmax = SpatialSoftmax(side, side, config.temperature)
        self.inverse_spatial_softmax = InverseSpatialSoftmax(side, side, config.heatmap_size)
        if config.kind == "sknet":
            self.sknet: SelectiveKernel | None = SelectiveKernel(config.joints, config.sk_channels_per_modality,
                                                                 config.sk_hidden_dim, slope)
            proprio_features = self.sknet.out_features
        else:
            self.sknet = None
            proprio_features = config.joint_channels
        self.lstm = nn.LSTM(4 * k + proprio_features, config.hidden_size, batch_first=True)
        self.joint_head = nn.Linear(config.hidden_size, config.joint_channels * config.joint_horizon)
        if config.joint_prediction != "absolute":  # start from the prior itself
            nn.init.zeros_(self.joint_head.weight)
            nn.init.zeros_(self.joint_head.bias)
        # per-channel size of a typical step of J (normalised units), set from the training
        # data (Trainer); the change/velocity heads predict steps in these units
        self.register_buffer("joint_step_scale", torch.ones(config.joint_channels))
        self.point_head = nn.Linear(config.hidden_size, 2 * k)
        self.point_skip: nn.Linear | None = None
        if config.point_skip:  # zero at the start: the policy is the LSTM's until trained
            self.point_skip = nn.Linear(4 * k, config.joint_channels * config.joint_horizon)
            nn.init.zeros_(self.point_skip.weight)
            nn.init.zeros_(self.point_skip.bias)
        self.image_decoder = ImageDecoder(k, (c2, c1), 3, slope)
        if config.right_point_norm:
            self.register_buffer("right_point_mean", torch.full((2 * k,), 0.5))
            self.register_buffer("right_point_std", torch.full((2 * k,), RIGHT_POINT_MIN_STD))
        self.bf16_convolutions = False
        self.conv_chunk_images = CONV_CHUNK_IMAGES

    def _conv_precision(self):
        return torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16_convolutions else nullcontext()

    def predict_image(self, images: torch.Tensor, points_predicted: torch.Tensor) -> torch.Tensor:
        """Left images ``[N, 3, H, W]`` and predicted points ``[N, K, 2]`` → predicted next images ``[N, 3, H, W]``.

        Heatmaps of the predicted points weight the left feature map; the decoder maps that back to an image.
        """
        heatmaps = self.inverse_spatial_softmax(points_predicted)
        with self._conv_precision():
            features = self.left_features(images.contiguous(memory_format=torch.channels_last))
            weighted = features * heatmaps.to(features.dtype).contiguous(memory_format=torch.channels_last)
            decoded = self.image_decoder(weighted)
        return decoded.float()

    def attention_points(self, images: torch.Tensor, right: bool = False) -> torch.Tensor:
        """Images ``[N, 3, H, W]`` → attention points ``[N, K, 2]`` (left or right stack)."""
        stack = self.right_attention if right else self.left_attention
        with self._conv_precision():
            features = stack(images.contiguous(memory_format=torch.channels_last))
        return self.spatial_softmax(features)

    def right_point_input(self, points_right: torch.Tensor) -> torch.Tensor:
        """Right points ``[..., K, 2]`` → the LSTM's right-point input ``[..., 2K]``: raw, or with
        ``right_point_norm`` standardised by the statistics :meth:`fit_right_point_norm` set."""
        flat = points_right.reshape(*points_right.shape[:-2], -1)
        if not self.config.right_point_norm:
            return flat
        return (flat - self.right_point_mean) / self.right_point_std

    @torch.no_grad()
    def fit_right_point_norm(self, images_right0: torch.Tensor) -> None:
        """Set the standardisation to the mean and spread (floored) of the right points of these
        clean initial right images ``[N, 3, H, W]`` — the training sequences' own, un-augmented, as
        closed loop will see them. The trainer refits after every epoch, as the points move."""
        points = self.attention_points(images_right0, right=True).reshape(images_right0.shape[0], -1).float()
        self.right_point_mean.copy_(points.mean(dim=0))
        self.right_point_std.copy_(points.std(dim=0, unbiased=False).clamp(min=RIGHT_POINT_MIN_STD))

    def joint_prior(self, joints: torch.Tensor, previous_joints: torch.Tensor) -> torch.Tensor | None:
        """What the joint head's output is added to (see ``ModelConfig.joint_prediction``)."""
        mode = self.config.joint_prediction
        if mode == "absolute":
            return None
        if mode == "change":
            return joints
        n = self.config.joints
        velocity = joints[..., :n] - previous_joints[..., :n]
        return torch.cat([joints[..., :n] + velocity, joints[..., n:]], dim=-1)

    def forward(self, images_left: torch.Tensor, image_right0: torch.Tensor | None, joints: torch.Tensor,
                state: LSTMState | None = None, decode_images: bool = True,
                points_right: torch.Tensor | None = None, previous_joints: torch.Tensor | None = None,
                prior_joints: torch.Tensor | None = None, joint_input_mix: float = 1.0) -> SarnnOutput:
        """Predict the next step for every step of ``B`` sequences.

        Args:
            images_left: ``[B, T, 3, H, W]`` left images in [0, 1].
            image_right0: ``[B, 3, H, W]`` the initial right image; may be None when
                ``points_right`` (its attention points, computed once) is given.
            joints: ``[B, T, 2·joints]`` normalised angles then torques.
            state: LSTM state to continue from (closed loop), or None to start.
            decode_images: Run the left feature extraction and the image decoder.
            points_right: Precomputed points of I_r(0), ``[B, K, 2]``.
            previous_joints: ``[B, 2·joints]`` J one step before the first (None: the robot
                was still, J(−1) = J(0)).
            prior_joints: ``[B, T, 2·joints]`` J the change head adds its step to, when it
                differs from the network's input (training: the input has sensor noise the
                prior has not); None: ``joints``.
            joint_input_mix: α of EIPL's "input_param": from the second step on the LSTM reads
                α·J(t) + (1 − α)·ŷ_J(t) — partly its own previous prediction, as in closed
                loop, where it reads the state its own commands produced — and the
                gradient flows back through those predictions. 1 is pure teacher forcing.
                Below 1 the proprioceptive path steps through time (the conv stacks stay
                batched); only the ``absolute`` joint head supports it.
        """
        b, t = images_left.shape[:2]
        k = self.config.attention_points
        flat = images_left.reshape(b * t, *images_left.shape[2:]).contiguous(memory_format=torch.channels_last)
        chunks = flat.split(self.conv_chunk_images)
        if points_right is None:
            if image_right0 is None:
                raise ValueError("give image_right0 or points_right")
            points_right = self.attention_points(image_right0, right=True)
        points_left = torch.cat([self.attention_points(c) for c in chunks])
        right = self.right_point_input(points_right.reshape(b, k, 2))
        visual = torch.cat([points_left.reshape(b, t, 2 * k), right.reshape(b, 1, 2 * k).expand(b, t, 2 * k)], dim=-1)
        if joint_input_mix < 1.0 and self.config.joint_prediction != "absolute":
            raise ValueError("joint_input_mix < 1 needs the absolute joint head "
                             f"(this model's is {self.config.joint_prediction!r})")
        if joint_input_mix < 1.0 and t > 1:
            hidden, sk_a, sk_b, state = self._mixed_recurrence(visual, joints, state, joint_input_mix)
        else:
            proprio, sk_a, sk_b = self._proprioception(joints.reshape(b * t, -1))
            if sk_a is not None:
                sk_a, sk_b = sk_a.reshape(b, t, -1), sk_b.reshape(b, t, -1)
            hidden, state = self.lstm(torch.cat([visual, proprio.reshape(b, t, -1)], dim=-1), state)
        y_joints, joints_ahead = self._joint_outputs(hidden, visual)
        prior = None
        if self.config.joint_prediction != "absolute":  # an absolute head needs no prior: skip the shifted copy
            base = joints if prior_joints is None else prior_joints
            first = base[:, :1] if previous_joints is None else previous_joints.reshape(b, 1, -1)
            prior = self.joint_prior(base, torch.cat([first, base[:, :-1]], dim=1))
            y_joints = prior + self.joint_step_scale * y_joints
        points_predicted = self.point_head(hidden).reshape(b, t, k, 2)
        images = None
        if decode_images:
            predicted_chunks = points_predicted.reshape(b * t, k, 2).split(self.conv_chunk_images)
            decoded = torch.cat([self.predict_image(c, p) for c, p in zip(chunks, predicted_chunks)])
            images = decoded.reshape(b, t, *decoded.shape[1:])
        return SarnnOutput(joints=y_joints, points_left=points_left.reshape(b, t, k, 2),
                           points_predicted=points_predicted, points_right=points_right.reshape(b, k, 2),
                           images=images, sk_a=sk_a, sk_b=sk_b, state=state,
                           joint_scale=None if prior is None else self.joint_step_scale, joints_ahead=joints_ahead,
                           hidden=hidden)

    def _joint_outputs(self, hidden: torch.Tensor, visual: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Hidden states ``[..., hidden]`` and the same steps' LSTM point input ``[..., 4K]`` (read
        by ``point_skip``) → (J(t+1) ``[..., 2·joints]``, J(t+2…t+H) ``[..., H−1, 2·joints]`` or None)."""
        out = self.joint_head(hidden)
        if self.point_skip is not None:
            out = out + self.point_skip(visual)
        if self.config.joint_horizon == 1:
            return out, None
        steps = out.reshape(*out.shape[:-1], self.config.joint_horizon, self.config.joint_channels)
        return steps[..., 0, :], steps[..., 1:, :]

    def _proprioception(self, joints: torch.Tensor, maps: BranchMaps | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """J ``[N, 2·joints]`` → (LSTM proprioceptive input, SKNet a, b): raw J for the baseline."""
        if self.sknet is None:
            return joints, None, None
        sk = self.sknet(joints, maps)
        return sk.features, sk.a, sk.b

    def _mixed_recurrence(self, visual: torch.Tensor, joints: torch.Tensor, state: LSTMState | None,
                          mix: float) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None, LSTMState]:
        """The LSTM stepped through time reading α·J(t) + (1 − α)·ŷ_J(t) (see :meth:`forward`)."""
        b, t = joints.shape[:2]
        lstm = self.lstm
        if state is None:
            zeros = visual.new_zeros(b, lstm.hidden_size)
            h, c = zeros, zeros
        else:
            h, c = state[0][0], state[1][0]
        maps = self.sknet.branch_maps() if self.sknet is not None else None
        hiddens, a_steps, b_steps = [], [], []
        y = None
        for s in range(t):
            j = joints[:, s] if y is None else mix * joints[:, s] + (1.0 - mix) * y
            proprio, a, bw = self._proprioception(j, maps)
            h, c = torch.lstm_cell(torch.cat([visual[:, s], proprio], dim=-1), (h, c),
                                   lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)
            y = self._joint_outputs(h, visual[:, s])[0]
            hiddens.append(h)
            a_steps.append(a)
            b_steps.append(bw)
        sk_a = sk_b = None
        if self.sknet is not None:
            sk_a, sk_b = torch.stack(a_steps, dim=1), torch.stack(b_steps, dim=1)
        return torch.stack(hiddens, dim=1), sk_a, sk_b, (h[None], c[None])

    def step(self, image_left: torch.Tensor, joints: torch.Tensor, points_right: torch.Tensor,
             state: LSTMState | None = None, decode_image: bool = False,
             previous_joints: torch.Tensor | None = None) -> StepOutput:
        """One closed-loop step: :meth:`forward` with B = T = 1, without its batching overhead.

        Args:
            image_left: ``[3, H, W]`` the left image in [0, 1].
            joints: ``[2·joints]`` normalised J(t).
            points_right: ``[K, 2]`` attention points of I_r(0) (:meth:`attention_points`).
            state: The LSTM state from the previous step (None at the first).
            decode_image: Also predict the next left image.
            previous_joints: ``[2·joints]`` J(t−1) (None at the first step: J(t)).
        """
        k = self.config.attention_points
        image = image_left[None]
        points_left = self.attention_points(image)[0]  # [K, 2]
        proprio, sk_a, sk_b = self._proprioception(joints[None])
        proprio = proprio[0]
        if sk_a is not None:
            sk_a, sk_b = sk_a[0], sk_b[0]
        rnn_in = torch.cat([points_left.reshape(2 * k), self.right_point_input(points_right.reshape(k, 2)), proprio])
        visual = rnn_in[:4 * k]  # the points part, a view (read by the point skip)
        hidden, state = self.lstm(rnn_in.reshape(1, 1, -1), state)
        hidden = hidden.reshape(-1)
        points_predicted = self.point_head(hidden).reshape(k, 2)
        predicted = self.predict_image(image, points_predicted[None])[0] if decode_image else None
        y_joints, joints_ahead = self._joint_outputs(hidden, visual)
        prior = self.joint_prior(joints, joints if previous_joints is None else previous_joints)
        if prior is not None:
            y_joints = prior + self.joint_step_scale * y_joints
        return StepOutput(joints=y_joints, points_left=points_left, points_predicted=points_predicted,
                          sk_a=sk_a, sk_b=sk_b, image=predicted, state=state, joints_ahead=joints_ahead)


@dataclass
class StepOutput:
    """One closed-loop step of one sequence (see :meth:`SARNN.step`).

    Attributes:
        joints: ``[2·joints]`` predicted J(t+1) (normalised).
        points_left: ``[K, 2]`` current attention points f̂(t).
        points_predicted: ``[K, 2]`` predicted points f̂(t+1).
        sk_a, sk_b: ``[channels]`` SKNet branch weights (None for the baseline).
        image: ``[3, H, W]`` predicted next image, or None when not decoded.
        state: LSTM (h, c) to carry to the next step.
        joints_ahead: ``[H − 1, 2·joints]`` predicted J(t+2) … J(t+H) (normalised, absolute, as
            in training) when the model has a multi-step joint head, else None.
    """

    joints: torch.Tensor
    points_left: torch.Tensor
    points_predicted: torch.Tensor
    sk_a: torch.Tensor | None
    sk_b: torch.Tensor | None
    image: torch.Tensor | None
    state: LSTMState
    joints_ahead: torch.Tensor | None = None


def prediction_loss(output: SarnnOutput, next_images: torch.Tensor, next_joints: torch.Tensor,
                    weights: LossWeights | None = None, palm_sensitivity: torch.Tensor | None = None,
                    placement_predicted: torch.Tensor | None = None,
                    placement_cm: torch.Tensor | None = None,
                    step_weights: torch.Tensor | None = None) -> LossTerms:
    """E = w_i·MSE(y_I, I(t+1)) + w_angle·MSE(angles) + w_torque·MSE(torques) + w_a·E_a
    (+ w_palm·palm error).

    With ``weights.angle_channels`` the angle MSE weighs each channel's squared error (the
    weights rescaled to mean 1); ``joint`` stays the plain MSE over all channels.

    With a multi-step joint head (``joint_horizon`` H > 1) the total also holds the angle and
    torque errors of J(t+2) … J(t+H), averaged over those horizons, with the same weights;
    the ``angle``, ``torque`` and ``joint`` terms stay the one-step errors.

    With ``weights.palm`` > 0 the total also holds the palms' squared displacement (cm²,
    summed over x, y, z, averaged over the two palms and the steps) that the angle error
    makes: ``palm_sensitivity[t] @ (ŷ_angles − angles)`` at the target state of each step
    (and of each later horizon's target state).

    With ``weights.placement`` > 0 the total also holds the placement readout's squared
    error (summed over dx cm, dy cm, dyaw °, averaged over steps): ``placement_predicted[t]``
    against the episode's ``placement_cm`` at every step.

    E_a = (1/K)‖f̂(t+1) − f̂(t+1)_enc‖² with K = 2 × points: the point predicted at step t
    against the point the encoder finds at step t+1, averaged over steps. MSEs are means
    over steps too (a Σ_t up to a constant factor).

    With ``step_weights`` (HG-DAgger's mask: 1 where an operator drove the step to the target,
    0 where a policy did) every term is a weighted mean over steps instead: the step's error
    (its mean over channels, pixels or points) times its weight, over the weights' sum, so a
    step of weight 0 adds nothing and passes no gradient. The image and attention terms are
    masked like the joints (the next image and points show the motion the step's driver
    chose, so learning them at a policy's step would imitate it), the palm and placement
    terms too; a later horizon's target J(t+h) counts only if every step from t+1 to t+h has
    weight (the product of theirs). The model still runs over every step, so its recurrent
    state sees the whole episode.

    Args:
        output: The model's pass over inputs at steps 0..T-1.
        next_images: ``[B, T, 3, H, W]`` images at steps 1..T.
        next_joints: ``[B, T, 2·joints]`` J at steps 1..T.
        weights: Term weights (all 1 by default, as in the paper's E).
        palm_sensitivity: ``[B, T, 6, joints]`` per target state, the palms' displacement in
            cm per normalised unit of each angle channel (:func:`policy.kinematics.palm_sensitivity_cm`);
            needed when ``weights.palm`` > 0.
        placement_predicted: ``[B, T, 3]`` a :class:`PlacementReadout` of ``output.hidden``;
            needed (with ``placement_cm``) when ``weights.placement`` > 0.
        placement_cm: ``[B, 3]`` each sequence's placement (dx cm, dy cm, dyaw °).
        step_weights: ``[B, T]`` each target step's weight (None: all alike, the plain means).
    """
    if step_weights is not None:
        return _weighted_prediction_loss(output, next_images, next_joints, weights or LossWeights(),
                                         palm_sensitivity, placement_predicted, placement_cm, step_weights)
    weights = weights or LossWeights()
    if weights.palm > 0.0 and palm_sensitivity is None:
        raise ValueError("the palm term (LossWeights.palm > 0) needs the targets' palm sensitivity")
    if weights.placement > 0.0 and (placement_predicted is None or placement_cm is None):
        raise ValueError("the placement term (LossWeights.placement > 0) needs the readout and the placements")
    raw_error = output.joints - next_joints
    error = raw_error
    if output.joint_scale is not None:  # in units of a typical step: every joint counts alike
        error = error / output.joint_scale
    squared = error ** 2
    n = squared.shape[-1] // 2
    joint = squared.mean()
    channel = weights.angle_channel_weights(n)

    def angle_mse(sq: torch.Tensor) -> torch.Tensor:
        sq = sq[..., :n]
        return (sq * channel.to(sq.device, sq.dtype)).mean() if channel is not None else sq.mean()

    angle, torque = angle_mse(squared), squared[..., n:].mean()
    if output.images is not None:
        image = torch.mean((output.images - next_images) ** 2)
    else:
        image = torch.zeros((), dtype=joint.dtype)
    if output.points_left.shape[1] > 1:
        attention = torch.mean((output.points_predicted[:, :-1] - output.points_left[:, 1:]) ** 2)
    else:
        attention = torch.zeros((), dtype=joint.dtype)
    def palm_mse(angle_error: torch.Tensor, sensitivity: torch.Tensor) -> torch.Tensor:
        shift = torch.einsum("btpn,btn->btp", sensitivity.to(angle_error.dtype), angle_error)
        return shift.pow(2).sum(-1).mean() / (shift.shape[-1] / 3)

    palm = (palm_mse(raw_error[..., :n], palm_sensitivity) if palm_sensitivity is not None
            else torch.zeros((), dtype=joint.dtype))
    placement = (((placement_predicted - placement_cm[:, None].to(placement_predicted.dtype)) ** 2).sum(-1).mean()
                 if placement_predicted is not None and placement_cm is not None
                 else torch.zeros((), dtype=joint.dtype))
    total = (weights.image * image + weights.angle * angle + weights.torque * torque + weights.attention * attention
             + weights.palm * palm + weights.placement * placement)
    if output.joints_ahead is not None:  # J(t+h), h = 2..H, where the sequence has it
        ahead_angle = ahead_torque = ahead_palm = 0.0
        horizons = output.joints_ahead.shape[2]
        for h in range(1, min(horizons, next_joints.shape[1] - 1) + 1):
            ahead_error = output.joints_ahead[:, :-h, h - 1] - next_joints[:, h:]
            sq = ahead_error ** 2
            ahead_angle = ahead_angle + angle_mse(sq) / horizons
            ahead_torque = ahead_torque + sq[..., n:].mean() / horizons
            if palm_sensitivity is not None:
                ahead_palm = ahead_palm + palm_mse(ahead_error[..., :n], palm_sensitivity[:, h:]) / horizons
        total = total + weights.angle * ahead_angle + weights.torque * ahead_torque + weights.palm * ahead_palm
    return LossTerms(total=total, image=image, joint=joint, angle=angle, torque=torque, attention=attention,
                     palm=palm, placement=placement)


def _weighted_prediction_loss(output: SarnnOutput, next_images: torch.Tensor, next_joints: torch.Tensor,
                              weights: LossWeights, palm_sensitivity: torch.Tensor | None,
                              placement_predicted: torch.Tensor | None, placement_cm: torch.Tensor | None,
                              step_weights: torch.Tensor) -> LossTerms:
    """:func:`prediction_loss` with each step's error weighted by ``step_weights`` ``[B, T]``."""
    if weights.palm > 0.0 and palm_sensitivity is None:
        raise ValueError("the palm term (LossWeights.palm > 0) needs the targets' palm sensitivity")
    if weights.placement > 0.0 and (placement_predicted is None or placement_cm is None):
        raise ValueError("the placement term (LossWeights.placement > 0) needs the readout and the placements")
    if tuple(step_weights.shape) != tuple(next_joints.shape[:2]):
        raise ValueError(f"step_weights {tuple(step_weights.shape)} do not match the steps "
                         f"{tuple(next_joints.shape[:2])}")

    def mean(per_step: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Σ w·e / Σ w over ``[B, T']`` step errors (0 where every weight is 0)."""
        w = w.to(per_step.dtype)
        return (per_step * w).sum() / w.sum().clamp(min=1e-12)

    w = step_weights
    raw_error = output.joints - next_joints
    error = raw_error / output.joint_scale if output.joint_scale is not None else raw_error
    squared = error ** 2
    n = squared.shape[-1] // 2
    channel = weights.angle_channel_weights(n)

    def angle_per_step(sq: torch.Tensor) -> torch.Tensor:
        sq = sq[..., :n]
        return (sq * channel.to(sq.device, sq.dtype)).mean(-1) if channel is not None else sq.mean(-1)

    def palm_per_step(angle_error: torch.Tensor, sensitivity: torch.Tensor) -> torch.Tensor:
        shift = torch.einsum("btpn,btn->btp", sensitivity.to(angle_error.dtype), angle_error)
        return shift.pow(2).sum(-1) / (shift.shape[-1] / 3)

    joint = mean(squared.mean(-1), w)
    angle, torque = mean(angle_per_step(squared), w), mean(squared[..., n:].mean(-1), w)
    zero = torch.zeros((), dtype=joint.dtype)
    image = (mean(((output.images - next_images) ** 2).flatten(2).mean(-1), w)
             if output.images is not None else zero)
    attention = (mean(((output.points_predicted[:, :-1] - output.points_left[:, 1:]) ** 2).flatten(2).mean(-1),
                      w[:, :-1])
                 if output.points_left.shape[1] > 1 else zero)
    palm = mean(palm_per_step(raw_error[..., :n], palm_sensitivity), w) if palm_sensitivity is not None else zero
    placement = (mean(((placement_predicted - placement_cm[:, None].to(placement_predicted.dtype)) ** 2).sum(-1), w)
                 if placement_predicted is not None and placement_cm is not None else zero)
    total = (weights.image * image + weights.angle * angle + weights.torque * torque + weights.attention * attention
             + weights.palm * palm + weights.placement * placement)
    if output.joints_ahead is not None:  # J(t+h), h = 2..H: every step of the window weighs
        ahead_angle = ahead_torque = ahead_palm = 0.0
        horizons = output.joints_ahead.shape[2]
        window = w
        for h in range(1, min(horizons, next_joints.shape[1] - 1) + 1):
            window = window[:, :-1] * w[:, h:]  # [B, T-h]: the product of the weights of t .. t+h
            ahead_error = output.joints_ahead[:, :-h, h - 1] - next_joints[:, h:]
            sq = ahead_error ** 2
            ahead_angle = ahead_angle + mean(angle_per_step(sq), window) / horizons
            ahead_torque = ahead_torque + mean(sq[..., n:].mean(-1), window) / horizons
            if palm_sensitivity is not None:
                ahead_palm = ahead_palm + mean(palm_per_step(ahead_error[..., :n], palm_sensitivity[:, h:]),
                                               window) / horizons
        total = total + weights.angle * ahead_angle + weights.torque * ahead_torque + weights.palm * ahead_palm
    return LossTerms(total=total, image=image, joint=joint, angle=angle, torque=torque, attention=attention,
                     palm=palm, placement=placement)
