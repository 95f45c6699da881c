"""What the review timeline plots: an episode's per-step arrays, columnar and downsampled on request."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, Field

from studio.evaluation.success import LEFT_WRIST, WRIST_TORQUE_THRESHOLD_NM
from studio.recording.reader import EpisodeData

#: decimals kept in the JSON arrays (0.01 mrad, 0.01 mN·m): well below what a plot shows
_DECIMALS = 5


class EpisodeSeries(BaseModel):
    """Plot arrays of one episode. Per-joint arrays are ``[joint][point]``, joints as ``joint_names``.

    Attributes:
        steps: Rows in the episode; ``row`` holds the ones kept (every ``stride``-th, and the last).
        time_s: Episode time of each kept row.
        joint_angles_rad, commanded_angles_rad, joint_torques_nm: Measured angles, commanded angles, torques.
        left_wrist_torque_nm: Left j6 torque (the success checker's reading) and its threshold.
        impedance_hard: 1 where the impedance mode was hard.
    """

    steps: int
    stride: int
    joint_names: list[str]
    row: list[int]
    time_s: list[float]
    joint_angles_rad: list[list[float]]
    commanded_angles_rad: list[list[float]]
    joint_torques_nm: list[list[float]]
    left_wrist_torque_nm: list[float]
    wrist_torque_threshold_nm: float = WRIST_TORQUE_THRESHOLD_NM
    impedance_hard: list[int]
    policy: dict[str, list[float | None]] | None = Field(
        None, description="a policy run's SKNet a per modality (`sk_a_angle`, `sk_a_torque`) and `operator` "
                          "(1 where the operator drove) per kept row; None when no policy drove")
    max_points: int = Field(description="the point budget asked for")


def kept_rows(steps: int, max_points: int) -> tuple[np.ndarray, int]:
    """Row indices to plot (every ``stride``-th and the last) so at most ``max_points`` remain."""
    if steps <= 0:
        return np.zeros(0, dtype=int), 1
    stride = max(1, -(-steps // max(1, max_points - 1))) if steps > max_points else 1
    rows = np.arange(0, steps, stride)
    if rows[-1] != steps - 1:
        rows = np.append(rows, steps - 1)
    return rows, stride


def _columns(values: np.ndarray, rows: np.ndarray) -> list[list[float]]:
    return np.round(values[rows].T, _DECIMALS).tolist()


def episode_series(data: EpisodeData, max_points: int = 2000) -> EpisodeSeries:
    """The plot arrays of ``data`` with at most ``max_points`` points per line."""
    rows, stride = kept_rows(data.steps, max_points)
    return EpisodeSeries(
        steps=data.steps, stride=stride, joint_names=list(data.metadata.joint_names), row=rows.tolist(),
        time_s=np.round(data.time_s[rows], 4).tolist(),
        joint_angles_rad=_columns(data.joint_angles_rad, rows),
        commanded_angles_rad=_columns(data.commanded_angles_rad, rows),
        joint_torques_nm=_columns(data.joint_torques_nm, rows),
        left_wrist_torque_nm=np.round(data.joint_torques_nm[rows, LEFT_WRIST], _DECIMALS).tolist(),
        impedance_hard=(data.impedance_mode[rows] == "hard").astype(int).tolist(),
        policy=_policy_series(data, rows),
        max_points=max_points,
    )


def _policy_series(data: EpisodeData, rows: np.ndarray) -> dict[str, list[float | None]] | None:
    telemetry = data.policy_telemetry
    if telemetry is None:
        return None

    def a_of(row: int, modality: str) -> float | None:
        t = telemetry[row]
        return None if t is None or not t.get("sk_a") else round(float(t["sk_a"][modality]), 4)

    return {"sk_a_angle": [a_of(r, "angle") for r in rows], "sk_a_torque": [a_of(r, "torque") for r in rows],
            "operator": [int(telemetry[r] is not None and telemetry[r].get("driver") == "operator") for r in rows]}
