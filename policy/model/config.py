"""The model's configuration: a pydantic model, stored in every checkpoint."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

ModelKind = Literal["sknet", "baseline"]

N_JOINTS = 14
JOINT_CHANNELS = 2 * N_JOINTS  # angles then torques


class ModelConfig(BaseModel):
    """Shape of the SARNN (+ SKNet) model.

    Every field says what it does in its ``description`` (`studio train --list-settings`
    prints them as ``model.*``); what was measured with them is in docs/research/train-knobs.md.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: ModelKind = Field(
        default="sknet",
        description="sknet: the paper's model (SKNet proprioceptive attention on J); baseline: EIPL's SARNN "
                    "(raw J into the LSTM).")
    image_size_px: int = Field(default=64, ge=16, le=256,
                               description="Side of the square eye images (training takes the data's).")
    joints: int = Field(default=N_JOINTS, ge=1, description="Joints per arm pair: J has an angle and a torque each.")
    conv_channels: tuple[int, int] = Field(
        default=(8, 16),
        description="Channels of the first two 3x3 layers of every conv stack (the third has attention_points "
                    "channels) and, reversed, of the image decoder.")
    attention_points: int = Field(default=5, ge=1, le=32,
                                  description="Attention points per image (the paper's 5).")
    hidden_size: int = Field(default=64, ge=4, le=1024, description="LSTM state size.")
    sk_channels_per_modality: int = Field(default=2, ge=1, le=32,
                                          description="SKNet branch channels per modality (angle, torque).")
    sk_hidden_dim: int = Field(default=8, ge=1, le=256, description="Width of SKNet's F_fc.")
    temperature: float = Field(
        default=1e-3, gt=0.0,
        description="Spatial softmax temperature: the attention-point features are divided by it (smaller is "
                    "sharper).")
    heatmap_size: float = Field(
        default=0.1, gt=0.0,
        description="Width of the inverse spatial softmax bump (squared normalised distance).")
    negative_slope: float = Field(default=0.01, ge=0.0, lt=1.0, description="Leaky ReLU slope everywhere.")
    joint_prediction: Literal["absolute", "change", "velocity"] = Field(
        default="absolute",
        description="What the joint head adds its output to. absolute: nothing, y_J = head(h) (EIPL). change: "
                    "J(t), so the head predicts the step, in units of each channel's typical step. velocity: J(t) "
                    "with the angles carried on at their last step's velocity, y = J(t) + [a(t) - a(t-1), 0] + "
                    "head(h). The output is J(t+1) itself either way.")
    joint_horizon: int = Field(
        default=1, ge=1, le=50,
        description="Steps of J the joint head predicts, J(t+1) ... J(t+H) (action chunks): only J(t+1) is "
                    "commanded, the rest are auxiliary targets (same angle and torque weights, averaged over the "
                    "horizons) that make the state carry where the motion goes. 1: the paper's single step. "
                    "Needs the absolute head.")
    right_point_norm: bool = Field(
        default=False,
        description="Standardise the right-image attention points before the LSTM: subtract their mean over "
                    "the training sequences' clean I_r(0) and divide by their spread (floored; kept in the model, "
                    "refitted after every training epoch), so the one right image per episode is an input of "
                    "unit size rather than a near-constant offset.")
    point_skip: bool = Field(
        default=False,
        description="The joint head also reads this step's attention points (left f(t) and the right points, "
                    "as the LSTM gets them) through a linear map added to its output, a path past the LSTM. The "
                    "map starts at zero, so a policy given one (python -m research.widen_lstm --point-skip) drives as "
                    "before until fine-tuned; it trains at POINT_SKIP_LR_FACTOR (10) times the model's learning "
                    "rate, as it starts from nothing beside a trained model.")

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
            raise ValueError("joint_horizon > 1 needs the absolute joint head (joint_prediction absolute), "
                             f"not {self.joint_prediction!r}")
        return self

    @property
    def joint_channels(self) -> int:
        return 2 * self.joints
