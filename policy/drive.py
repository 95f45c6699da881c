"""How a checkpoint's predictions become commands: one settings model for every caller.

`studio eval` (:class:`studio.evaluation.runner.PolicySpec`) and `studio dagger`
(:class:`studio.workflows.dagger.RolloutSettings`) both inherit :class:`DriveSettings`, so a
policy is driven the same way wherever it drives; :class:`policy.infer.PolicySource` does the
work. A checkpoint can name its own drive (:attr:`policy.config.CheckpointMetadata.drive`),
which applies to each setting not given (:func:`policy.checkpoint.checkpoint_drive`); the
command-line options are :func:`studio.commands.options.add_drive_arguments`.
Light on purpose (no torch at import, nothing of the policy package): a scripted evaluation
imports it without loading the model code, and the checkpoint's metadata can hold it.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

#: which joints get the predicted torque / hard-mode stiffness added to their command
TorqueFeedforward = Literal["none", "right", "both"]


class DriveSettings(BaseModel):
    """Run-time shaping of a policy's predicted angles into joint targets.

    Attributes:
        velocity_feedforward: Lead each target by D/(K·Δt) × its change, so a moving joint
            does not settle D·v/K behind it (on by default; see :class:`policy.infer.PolicySource`).
        temporal_ensemble: Average a multi-step joint head's overlapping predictions, the one
            made k steps ago weighted exp(−m·k) (temporal ensembling: m > 0 the newest most,
            m < 0 the oldest most, as ACT does); None: the newest alone.
        torque_feedforward: Add the predicted torque / K_hard at the joints training did not
            compensate: the right arm's (``right``), every arm's (``both``) or none.
    """

    velocity_feedforward: bool = True
    temporal_ensemble: float | None = Field(default=None, allow_inf_nan=False)
    torque_feedforward: TorqueFeedforward = "none"

    def drive_options(self) -> dict[str, Any]:
        """These settings as :meth:`policy.infer.PolicySource.from_checkpoint` keywords."""
        return {name: getattr(self, name) for name in DriveSettings.model_fields}

    def drive_settings(self) -> "DriveSettings":
        """These settings alone (of a model that inherits them), for a report."""
        return DriveSettings(**self.drive_options())

    @property
    def shaped(self) -> bool:
        """Whether anything beyond the default (velocity feed-forward only) is switched on."""
        return self.temporal_ensemble is not None or self.torque_feedforward != "none" or not self.velocity_feedforward
