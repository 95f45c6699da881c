"""The review desk: recorded episodes as the Episodes view reads them, and the 3D replay.

Reads go through the one :class:`~studio.episodes.library.EpisodeLibrary`; an opened episode's
arrays (without images), its plot series and the success checker's proposal are kept in a
small cache keyed by the file's identity, so paging through the timeline costs nothing and
a changed file is read again. One eye image at a step is read alone, through the MCAP index.

The 3D replay is the studio's, not a tab's: the 3D view is shared by every viewer. While a
replay is shown the control thread holds still (no physics runs, so leaving review finds the
live scene exactly as it was), every page shows the REVIEW banner, and the scene thread draws
the replayed geom poses. Only a browser that may drive can start a replay, and only while
nothing is being recorded; the browser that started it moves its step and ends it (closing its
state socket ends it too); anyone who may drive can end it.
"""

from __future__ import annotations

import collections
import io
import threading
from dataclasses import dataclass
from typing import Literal

import numpy as np
from PIL import Image

from studio.episodes.library import EpisodeLibrary
from studio.episodes.models import EpisodeSummary
from studio.recording.reader import EpisodeData, read_episode, read_step_images
from studio.review.proposal import Proposal, propose
from studio.review.replay import Replay, episode_replay
from studio.review.series import EpisodeSeries, episode_series
from studio.server.control_lock import ControlLock
from studio.server.control_thread import ControlThread
from studio.server.exceptions import Conflict, StudioServerError

CACHE_EPISODES = 32  # ~0.5 MB each without images
CACHE_IMAGES = 256


class StepOutOfRange(StudioServerError):
    """A step index outside the episode."""

    status_code = 422


@dataclass(frozen=True)
class OpenedEpisode:
    """One episode read for review (no images), with what the view derives from it."""

    summary: EpisodeSummary
    data: EpisodeData
    proposal: Proposal


@dataclass
class ReplayState:
    episode_id: str
    replay: Replay
    steps: int
    step: int
    client_id: str | None


class ReviewDesk:
    """Episode reads for the Episodes view and the studio-wide 3D replay.

    Args:
        library: The episode library.
        control: The control thread (held still during a replay).
        lock: The control lock (who may start and end a replay).
    """

    def __init__(self, library: EpisodeLibrary, control: ControlThread, lock: ControlLock) -> None:
        self.library = library
        self.control = control
        self.lock = lock
        self._mutex = threading.Lock()
        self._episodes: collections.OrderedDict[tuple, OpenedEpisode] = collections.OrderedDict()
        self._images: collections.OrderedDict[tuple, bytes] = collections.OrderedDict()
        self._reading: dict[tuple, threading.Lock] = {}
        self._replay: ReplayState | None = None
        #: bumped on every replay change, so the state hub sends a frame while the robot holds still
        self.revision = 0

    # ---------------------------------------------------------------- reads
    def _key(self, summary: EpisodeSummary) -> tuple:
        return summary.id, summary.file, summary.size_bytes

    def open(self, ref: str) -> OpenedEpisode:
        """The episode ``ref`` read for review (cached while its file is unchanged)."""
        summary = self.library.get(ref)
        key = self._key(summary)
        with self._mutex:
            reading = self._reading.setdefault(key, threading.Lock())
        with reading:  # the page asks for the metadata and the plot arrays at once: read the file once
            with self._mutex:
                cached = self._episodes.get(key)
                if cached is not None:
                    self._episodes.move_to_end(key)
                    return OpenedEpisode(summary, cached.data, cached.proposal)  # labels may have changed
            data = read_episode(self.library.data_dir / summary.file, images=False)
            opened = OpenedEpisode(summary, data, propose(data))
            with self._mutex:
                self._episodes[key] = opened
                while len(self._episodes) > CACHE_EPISODES:
                    self._episodes.popitem(last=False)
                self._reading.pop(key, None)
        return opened

    def series(self, ref: str, max_points: int) -> EpisodeSeries:
        return episode_series(self.open(ref).data, max_points)

    def image_png(self, ref: str, step: int, eye: Literal["left", "right"]) -> bytes:
        """One eye image at row ``step`` as PNG."""
        summary = self.library.get(ref)
        if not 0 <= step < summary.steps:
            raise StepOutOfRange(f"step must be within 0..{summary.steps - 1}, got {step}")
        key = (*self._key(summary), step, eye)
        with self._mutex:
            png = self._images.get(key)
        if png is not None:
            return png
        left, right = read_step_images(self.library.data_dir / summary.file, step)
        out = {}
        for name, image in (("left", left), ("right", right)):
            buf = io.BytesIO()
            Image.fromarray(np.asarray(image, dtype=np.uint8)).save(buf, format="PNG", compress_level=1)
            out[name] = buf.getvalue()
        with self._mutex:
            for name, data in out.items():
                self._images[(*self._key(summary), step, name)] = data
            while len(self._images) > CACHE_IMAGES:
                self._images.popitem(last=False)
        return out[eye]

    def telemetry(self, ref: str, step: int) -> dict | None:
        """A policy run's record of row ``step`` (attention points, a / b, who drove); None if none."""
        data = self.open(ref).data
        if not 0 <= step < data.steps:
            raise StepOutOfRange(f"step must be within 0..{data.steps - 1}, got {step}")
        return data.policy_telemetry[step] if data.policy_telemetry is not None else None

    # --------------------------------------------------------------- replay
    @property
    def replay(self) -> ReplayState | None:
        return self._replay

    def start_replay(self, ref: str, client_id: str | None, step: int = 0) -> ReplayState:
        """Show ``ref`` in the 3D view at ``step``; the live robot holds still until :meth:`end_replay`.

        Raises:
            ControlHeld: Another browser drives.
            Conflict: Recording, or another browser's replay is shown.
        """
        self.lock.check(client_id)
        current = self._replay
        if current is not None and current.client_id != client_id:
            raise Conflict(f"another browser is replaying episode {current.episode_id} in the 3D view")
        opened = self.open(ref)
        if opened.data.steps == 0:
            raise Conflict(f"episode {opened.summary.id} has no steps to replay")
        replay = episode_replay(opened.data)
        self.control.call(lambda: self.control.hold_still(f"episode {opened.summary.id} is replayed"))
        with self._mutex:
            self._replay = ReplayState(opened.summary.id, replay, opened.data.steps,
                                       min(max(step, 0), opened.data.steps - 1), client_id)
            self.revision += 1
        return self._replay

    def seek(self, step: int, client_id: str | None) -> ReplayState:
        """Move the replay to row ``step`` (clamped to the episode)."""
        with self._mutex:
            current = self._replay
            if current is None:
                raise Conflict("no episode is replayed in the 3D view")
            if current.client_id != client_id:
                raise Conflict(f"another browser replays episode {current.episode_id}; it moves the timeline")
            current.step = min(max(int(step), 0), current.steps - 1)
            self.revision += 1
            return current

    def end_replay(self, client_id: str | None, *, force: bool = False) -> None:
        """Back to the live scene, exactly as it was (a no-op when nothing is replayed)."""
        current = self._replay
        if current is None:
            return
        if not force and current.client_id != client_id:
            self.lock.check(client_id)
        with self._mutex:
            self._replay = None
            self.revision += 1
        self.control.call(lambda: self.control.hold_still(None))

    def client_left(self, client_id: str | None) -> None:
        """A page's state socket closed: its replay ends."""
        current = self._replay
        if current is not None and client_id is not None and current.client_id == client_id:
            self.end_replay(client_id, force=True)

    def geom_poses(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The replayed geom poses to draw now (for the scene thread), or None for the live scene."""
        current = self._replay
        if current is None:
            return None
        return current.replay.geom_xpos[current.step], current.replay.geom_xmat[current.step]
