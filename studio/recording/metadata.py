"""The on-disk metadata of an episode: MCAP metadata records, one pydantic model each.

MCAP metadata is a string-to-string map, so every field is stored as text and parsed back
by the model (``"65.0"`` -> 65.0); ``None`` fields are left out.
"""

from __future__ import annotations

from datetime import datetime, timedelta, timezone
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from studio.core.clock import utc_now
from studio.sim.types import JOINT_NAMES

EPISODE_RECORD = "studio.episode"
END_RECORD = "studio.episode_end"
RECOVERY_RECORD = "studio.recovery"


_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


def datetime_to_ns(moment: datetime) -> int:
    """Nanoseconds since the Unix epoch, exactly (a float timestamp would round to ~256 ns)."""
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)
    return (moment - _EPOCH) // timedelta(microseconds=1) * 1000


#: the largest seed an episode may carry: SQLite's integer, the library index's column (numpy's
#: generators take at most 2**32 - 1: the commands' own bound)
SEED_MAX_STORED = 2**63 - 1


class _McapRecord(BaseModel):
    model_config = ConfigDict(extra="ignore")

    def to_mcap(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for key, value in self.model_dump(mode="json").items():
            if value is None:
                continue
            out[key] = ",".join(value) if isinstance(value, list) else str(value)
        return out

    @classmethod
    def from_mcap(cls, data: dict[str, str]):
        return cls.model_validate(dict(data))


class EpisodeMetadata(_McapRecord):
    """What an episode is: written first into every episode file.

    Attributes:
        episode_id: The episode's id (the file's stem).
        bed_height_cm: Mattress height above the floor.
        source: Who drove the robot (``scripted``, ``gizmo``, ``pose_stream``, ``policy``...).
        seed: Seed of the scripted demonstrator (or policy run), if any.
        operator: Who recorded it (a name, or empty).
        software_version: ``studio`` version that wrote the file.
        model_hash: Hash of the policy checkpoint that drove the robot, if one did.
        created: When recording began (UTC).
        placement_dx_m, placement_dy_m, placement_dyaw_rad: Mannequin displacement from nominal.
        control_period_s: Time between recorded steps (0.05 s = 20 Hz).
        image_size_px: Side of the square eye images.
        joint_names: Order of the 14 joints in every joint array.
    """

    episode_id: str
    bed_height_cm: float
    source: str
    seed: int | None = Field(default=None, ge=0, le=SEED_MAX_STORED)
    operator: str = ""
    software_version: str
    model_hash: str | None = None
    created: datetime = Field(default_factory=utc_now)
    placement_dx_m: float = 0.0
    placement_dy_m: float = 0.0
    placement_dyaw_rad: float = 0.0
    control_period_s: float = 0.05
    image_size_px: int = 64
    joint_names: tuple[str, ...] = JOINT_NAMES

    @field_validator("joint_names", mode="before")
    @classmethod
    def _split_joint_names(cls, value: object) -> object:
        return tuple(v for v in value.split(",") if v) if isinstance(value, str) else value


class EpisodeEnd(_McapRecord):
    """Written when recording stops normally.

    Attributes:
        steps: Control steps recorded.
        duration_s: Episode time from the first to the last step.
        ended: When recording stopped (UTC).
        stop_reason: ``finished`` (the source was done), ``stopped`` (operator), ``interrupted``.
    """

    steps: int
    duration_s: float
    ended: datetime = Field(default_factory=utc_now)
    stop_reason: str = "finished"


class RecoveryInfo(_McapRecord):
    """Written into a file rebuilt from a truncated one (a crash or a failed write).

    Attributes:
        status: Always ``recovered``.
        recovered_at: When the file was rebuilt (UTC).
        steps: Complete steps (every channel present) that were readable.
        messages: Messages copied from the truncated file.
        original_bytes: Size of the truncated file.
        partial_file: Where the truncated original is kept, relative to the data folder.
    """

    status: Literal["recovered"] = "recovered"
    recovered_at: datetime = Field(default_factory=utc_now)
    steps: int
    messages: int
    original_bytes: int
    partial_file: str
