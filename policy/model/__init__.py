"""The network: SARNN (EIPL) with optional SKNet proprioceptive attention."""

from policy.model.config import ModelConfig
from policy.model.sarnn import SARNN, LossWeights, SarnnOutput, prediction_loss

__all__ = ["SARNN", "LossWeights", "ModelConfig", "SarnnOutput", "prediction_loss"]
