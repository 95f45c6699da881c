"""The model's configuration: a pydantic model, stored in every checkpoint."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

ModelKind = Literal["sknet", "baseline"]

N_JOINTS = 14
JOINT_CHANNELS = 2 * N_JOINTS  # angles then torques


class ModelConfig(BaseModel):
    """Shape of the SARNN (+ SKNet) model.

    Attributes:
        kind: ``sknet`` (the paper's model: proprioceptive attention on J) or ``baseline``
            (EIPL's SARNN: raw J into the LSTM).
        image_size_px: Side of the square eye images.
        conv_channels: Channels of the first two 3×3 layers of every conv stack (the third
            has ``attention_points`` channels) and, reversed, of the image decoder.
        attention_points: Attention points per image (5).
        hidden_size: LSTM state size.
        sk_channels_per_modality: SKNet branch channels per modality (angle, torque).
        sk_hidden_dim: Width of SKNet's F_fc.
        temperature: Spatial softmax temperature (features are divided by it).
        heatmap_size: Width of the inverse spatial softmax bump (squared normalised distance).
        negative_slope: Leaky ReLU slope everywhere.
        joint_prediction: What the joint head adds its output to. ``absolute`` (default):
            nothing, y_J = head(h) (EIPL). ``change``: J(t), so the head predicts the step.
            ``velocity``: J(t) with the angles carried on at their last step's velocity,
            y = J(t) + [a(t) − a(t−1), 0] + head(h). The output is J(t+1) itself either way.
            Measured on the 9 headline demonstrations (offline: the model fed its own
            commands back with the demonstrations' images, max error over the episode):
            ``change`` fits each step best teacher-forced (0.1–0.2° after 70 epochs, against
            1–3° for ``absolute`` after 30) but its errors compound when it is fed its own
            commands (10–25° by the lift, even with steps in units of each channel's typical
            step), while ``absolute`` errors stay bounded (2–8° after the approach); in the
            world, at those epochs, only ``absolute`` raised the torso past 20° (2 of 12
            trials). ``velocity`` starts from rest in closed loop and stays there.
        joint_horizon: Steps of J the joint head predicts, J(t+1) … J(t+H) (action chunks);
            only J(t+1) is commanded, the rest is an auxiliary target that makes the state
            carry where the motion is going. 1: the paper's single step. Needs the
            ``absolute`` head.
        right_point_norm: Standardise the right-image points before the LSTM: subtract their
            mean over the training sequences' clean I_r(0) and divide by their spread (kept in
            the model, refitted after every training epoch). I_r(0) is fixed per episode, so
            its points are one value per episode, and the bed moves them by a pixel or less
            (the neck itself moves 4.4 px in the right eye over 15 cm of bed): raw, that is a
            small offset on a constant input; standardised, an input of unit size. Measured:
            it makes the policy's step depend on the images far more, but did not raise
            closed-loop success (docs/headline_run.md), so it is off by default.
        point_skip: The joint head also reads this step's attention points (left f̂(t) and
            the right points, as the LSTM gets them) directly, through a linear map added to
            its output, past the LSTM. Decoded (``scripts/placement_decoding.py``), a step's
            points carry where the mannequin lies to 3.4–4.4 mm and the LSTM state to
            4.3–5.2 mm: the skip lets the command use the points' share the state drops. The
            map starts at zero, so a policy given one (``scripts/widen_lstm.py --point-skip``)
            drives as before until fine-tuned; it trains at ``POINT_SKIP_LR_FACTOR`` (10) times
            the model's learning rate, as it starts from nothing beside a trained model.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: ModelKind = "sknet"
    image_size_px: int = Field(default=64, ge=16, le=256)
    joints: int = Field(default=N_JOINTS, ge=1)
    conv_channels: tuple[int, int] = (8, 16)
    attention_points: int = Field(default=5, ge=1, le=32)
    hidden_size: int = Field(default=64, ge=4, le=1024)
    sk_channels_per_modality: int = Field(default=2, ge=1, le=32)
    sk_hidden_dim: int = Field(default=8, ge=1, le=256)
    temperature: float = Field(default=1e-3, gt=0.0)
    heatmap_size: float = Field(default=0.1, gt=0.0)
    negative_slope: float = Field(default=0.01, ge=0.0, lt=1.0)
    joint_prediction: Literal["absolute", "change", "velocity"] = "absolute"
    joint_horizon: int = Field(default=1, ge=1, le=50)
    right_point_norm: bool = False
    point_skip: bool = False

    @model_validator(mode="before")
    @classmethod
    def _older_fields(cls, data: object) -> object:
        # checkpoints of format /2 written before joint_prediction had ``joint_residual``
        if isinstance(data, dict) and "joint_residual" in data:
            data = dict(data)
            residual = data.pop("joint_residual")
            data.setdefault("joint_prediction", "change" if residual else "absolute")
        return data

    @model_validator(mode="after")
    def _chunks_need_the_absolute_head(self) -> "ModelConfig":
        if self.joint_horizon > 1 and self.joint_prediction != "absolute":
            raise ValueError("joint_horizon > 1 (--joint-horizon) needs the absolute joint head "
                             f"(--joint-head absolute), not {self.joint_prediction!r}")
        return self

    @property
    def joint_channels(self) -> int:
        return 2 * self.joints
