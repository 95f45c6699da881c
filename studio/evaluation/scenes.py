"""Which scenes a run draws: the seeded mannequin placements of `studio eval` and `studio dagger`.

Scene ``k`` at a bed height is seeded :func:`trial_seed` ``(seed, height, k)``: the seed fixes
the mannequin's placement (:meth:`~studio.sim.world.MannequinPlacement.sample`) and the
demonstrator's variation. :class:`SceneDraw` can keep only the draws with the mannequin far
along the body (toward the bed's head end, its foot end or either): each height's scenes are
then the first of its draws that lie that far, so a restricted run is as reproducible as a full one.
The command-line options are :func:`studio.commands.options.add_scene_arguments`.
"""

from __future__ import annotations

import zlib
from typing import Literal

from pydantic import BaseModel, Field, model_validator

from studio.sim.world import MAX_PLACEMENT_XY_M, PLACEMENT_XY_M, MannequinPlacement

#: the farthest ``min_along_body_m`` may ask, as a share of ``placement_xy_m``
MAX_ALONG_SHARE = 0.8
#: which way along the body: toward the bed's head end (dx < 0: the head lies at −x), its foot end, or either
AlongSide = Literal["either", "head", "feet"]


def trial_seed(seed: int, bed_height_cm: float, trial: int) -> int:
    """The seed of draw ``trial`` at ``bed_height_cm`` in a run seeded ``seed``."""
    return zlib.crc32(f"{seed}:{bed_height_cm:.2f}:{trial}".encode()) & 0x7FFFFFFF


def along_body_m(placement: MannequinPlacement, side: AlongSide) -> float:
    """How far the mannequin lies along the body off nominal, toward ``side`` (negative: the other way)."""
    return {"either": abs(placement.dx_m), "head": -placement.dx_m, "feet": placement.dx_m}[side]


class SceneDraw(BaseModel):
    """How a run's scenes are drawn.

    Attributes:
        seed: Seeds the scenes (placement and demonstrator).
        placement_xy_m: Largest displacement of the mannequin along and across the bed (uniform
            in ±this; 3 cm by default, as every evaluation so far).
        min_along_body_m: Keep only scenes with the mannequin at least this far along the body
            off nominal (|dx|, or dx toward ``along_side``): each height's scenes are the first of
            its seeded draws that are (0: every draw). At most ``MAX_ALONG_SHARE`` of
            ``placement_xy_m``, so at least a fifth of the draws pass (a tenth on one side).
        along_side: Which way along the body those scenes lie: ``"head"`` (the mannequin shifted
            toward the bed's head end, dx ≤ 0), ``"feet"`` (dx ≥ 0) or ``"either"``; one side keeps
            its sign even with ``min_along_body_m`` 0.
    """

    seed: int = 0
    placement_xy_m: float = Field(default=PLACEMENT_XY_M, ge=0.0, le=MAX_PLACEMENT_XY_M)
    min_along_body_m: float = Field(default=0.0, ge=0.0)
    along_side: AlongSide = "either"

    @model_validator(mode="after")
    def _some_draws_pass(self) -> "SceneDraw":
        limit_m = MAX_ALONG_SHARE * self.placement_xy_m
        # the limit itself passes, whatever cm -> m rounded; with no placement range no draw lies off nominal
        if self.min_along_body_m > limit_m + 1e-9 or (self.min_along_body_m > 0 and limit_m == 0):
            raise ValueError(f"{self.min_along_body_m * 100:g} cm along the body asked: at most "
                             f"{MAX_ALONG_SHARE:g} of the placement range ({limit_m * 100:g} cm)")
        return self

    @property
    def restricted(self) -> bool:
        """Whether some draws are skipped (a minimum distance along the body, or one side)."""
        return self.min_along_body_m > 0 or self.along_side != "either"

    def draw_seeds(self, height: float, count: int) -> list[int]:
        """The seeds of one height's first ``count`` scenes: its draws k = 0, 1, .. that lie far
        enough along, on the side asked (every draw when unrestricted)."""
        seeds, k = [], 0
        while len(seeds) < count:
            seed = trial_seed(self.seed, height, k)
            placement = MannequinPlacement.sample(seed, xy_m=self.placement_xy_m)
            if along_body_m(placement, self.along_side) >= self.min_along_body_m:
                seeds.append(seed)
            k += 1
        return seeds

    def scene_seed(self, height: float, k: int) -> int:
        """The seed of scene ``k`` at ``height``: draw ``k`` itself when every draw is kept."""
        return self.draw_seeds(height, k + 1)[-1] if self.restricted else trial_seed(self.seed, height, k)

    def draw_settings(self) -> "SceneDraw":
        """These settings alone (of a model that inherits them), for a report."""
        return SceneDraw(**{name: getattr(self, name) for name in SceneDraw.model_fields})
