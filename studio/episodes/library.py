"""The episode library: one data folder of episode files, their labels and the index.

The server and the CLI both use :class:`EpisodeLibrary`. Layout of a data folder::

    recordings/
        <id>.mcap              one episode (MCAP)
        <id>.labels.json       its labels (sidecar; survives reindexing)
        episodes.sqlite        the index (a cache of the above)
        trash/                 deleted episodes and their labels (restorable)
        recovered/             truncated originals kept after crash recovery
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from studio import __version__
from studio.episodes.exceptions import EpisodeConflict, EpisodeNotFound, InvalidEpisodeRef, StaleLabels
from studio.episodes.export import ExportResult, export_npz
from studio.episodes.ids import is_episode_id, new_episode_id, validate_episode_id
from studio.episodes.index import INDEX_FILE, EpisodeIndex
from studio.episodes.labels import EpisodeLabels, labels_path, read_labels, write_labels
from studio.episodes.models import EpisodeSummary
from studio.episodes.query import EpisodePage, EpisodeQuery
from studio.recording.exceptions import EpisodeFileCorrupt, EpisodeInUse, NotAnEpisodeFile, RecordingError
from studio.recording.metadata import EpisodeMetadata
from studio.recording.reader import EpisodeData, check_magic, inspect_episode, is_complete, read_episode
from studio.recording.recovery import TEMP_SUFFIX, is_locked, recover_episode
from studio.recording.writer import EpisodeRecorder
from studio.sim.world import MannequinPlacement

DEFAULT_DATA_DIR = "recordings"
TRASH_DIR = "trash"
EPISODE_SUFFIX = ".mcap"


class EpisodeLibrary:
    """Episodes in one data folder: record, list, label, delete/restore, reindex, export.

    Opening a library recovers truncated episode files (a crashed recording) first, then
    brings the index up to date with the files. Problems with single files (not MCAP, not
    recorded by the studio, unreadable labels) never stop it: the file is skipped, left
    untouched, and a line is added to :attr:`warnings`.

    Args:
        data_dir: The data folder (created if missing).
        recover: Recover truncated files on opening (the default; the CLI and server always do).
        create: Create the data folder if it does not exist (else :class:`EpisodeNotFound`).

    Attributes:
        warnings: One line per skipped file or problem found while opening or refreshing.
        notices: One line per file recovered.
    """

    def __init__(self, data_dir: str | os.PathLike = DEFAULT_DATA_DIR, *, recover: bool = True,
                 create: bool = True) -> None:
        self.data_dir = Path(data_dir)
        if self.data_dir.exists() and not self.data_dir.is_dir():
            raise InvalidEpisodeRef(f"data folder {self.data_dir} is not a folder")
        if not create and not self.data_dir.exists():
            raise EpisodeNotFound(f"data folder {self.data_dir} does not exist "
                                  f"(record episodes into it with: studio demo --episodes 9 --data {self.data_dir})")
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._root = self.data_dir.resolve()
        self.warnings: list[str] = []
        self.notices: list[str] = []
        self._lock = threading.RLock()
        self._index = EpisodeIndex(self.data_dir / INDEX_FILE)
        if self._index.rebuilt_reason:
            self.warnings.append(self._index.rebuilt_reason)
        self.refresh(recover=recover)

    @property
    def trash_dir(self) -> Path:
        return self.data_dir / TRASH_DIR

    def close(self) -> None:
        self._index.close()

    def __enter__(self) -> "EpisodeLibrary":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------- scanning
    def _episode_files(self) -> list[tuple[Path, bool]]:
        out = [(p, False) for p in sorted(self.data_dir.glob("*" + EPISODE_SUFFIX))]
        if self.trash_dir.is_dir():
            out += [(p, True) for p in sorted(self.trash_dir.glob("*" + EPISODE_SUFFIX))]
        return [(p, deleted) for p, deleted in out if p.is_file() and not p.is_symlink()]

    def refresh(self, recover: bool = True) -> None:
        """Recover truncated files (if ``recover``), then sync the index with the folder."""
        with self._lock:
            if recover:
                self._recover_all()
            self._sync()

    def _recover_all(self) -> None:
        for folder in (self.data_dir, self.trash_dir):
            for temp in folder.glob(f".*{EPISODE_SUFFIX}{TEMP_SUFFIX}") if folder.is_dir() else ():
                temp.unlink(missing_ok=True)  # a recovery cut short; its source is untouched
        known = self._index.file_stats()
        for path, _ in self._episode_files():
            rel = self._rel(path)
            stat = path.stat()
            if known.get(path.stem) == (rel, stat.st_size, stat.st_mtime_ns):
                continue  # indexed as complete and unchanged since
            try:
                check_magic(path)
                if is_complete(path) or is_locked(path):
                    continue
                info = recover_episode(path, self.data_dir)
            except (NotAnEpisodeFile, EpisodeInUse):
                continue  # reported by _sync / still being recorded
            except (RecordingError, OSError) as exc:
                self.warnings.append(f"cannot recover {rel}: {exc}")
                continue
            self.notices.append(f"recovered {rel}: {info.steps} steps readable; "
                                f"the truncated original is kept as {info.partial_file}")

    def _sync(self) -> None:
        known = self._index.file_stats()
        seen: set[str] = set()
        for path, deleted in self._episode_files():
            rel = self._rel(path)
            episode_id = path.stem
            if not is_episode_id(episode_id):
                self.warnings.append(f"skipping {rel}: its name is not a valid episode id "
                                     "(letters, digits, '-' and '_' only); left untouched")
                continue
            if episode_id in seen:
                self.warnings.append(f"skipping {rel}: an episode with id {episode_id} exists outside the trash")
                continue
            sidecar, problem = read_labels(path)
            if problem:
                self.warnings.append(problem)
            stat = path.stat()
            old = self._index.get(episode_id)
            if known.get(episode_id) == (rel, stat.st_size, stat.st_mtime_ns) and old is not None:
                seen.add(episode_id)
                if sidecar is not None and (sidecar.labels, sidecar.revision) != (old.labels, old.labels_revision):
                    self._index.set_labels(episode_id, sidecar.labels, sidecar.revision)
                continue
            try:
                info = inspect_episode(path)
            except NotAnEpisodeFile as exc:
                self.warnings.append(f"skipping {rel}: {exc}; left untouched")
                continue
            except (EpisodeFileCorrupt, RecordingError, OSError, ValueError) as exc:
                self.warnings.append(f"skipping {rel}: unreadable ({exc}); left untouched")
                continue
            if info.status == "truncated":
                if not is_locked(path):
                    self.warnings.append(f"skipping {rel}: truncated and not recovered; left untouched")
                continue  # else: being recorded right now
            if sidecar is not None:
                labels, labels_revision = sidecar.labels, sidecar.revision
            elif old is not None:
                labels, labels_revision = old.labels, old.labels_revision
            else:
                labels, labels_revision = EpisodeLabels(), 0
            meta = info.metadata
            self._index.upsert(EpisodeSummary(
                id=episode_id, file=rel, created=meta.created, duration_s=info.duration_s, steps=info.steps,
                bed_height_cm=meta.bed_height_cm, source=meta.source, seed=meta.seed, operator=meta.operator,
                software_version=meta.software_version, model_hash=meta.model_hash, status=info.status,
                deleted=deleted, size_bytes=info.size_bytes, labels=labels, labels_revision=labels_revision),
                stat.st_mtime_ns)
            seen.add(episode_id)
        self._index.remove([i for i in known if i not in seen])

    def reindex(self) -> int:
        """Rebuild the index from the episode files and label sidecars alone; returns the episode count."""
        with self._lock:
            self._index.clear()
            self.refresh()
            return len(self._index.all(deleted=None))

    def _rel(self, path: Path) -> str:
        return path.relative_to(self.data_dir).as_posix()

    # -------------------------------------------------------------- lookups
    def resolve_id(self, ref: str) -> str:
        """The episode id named by ``ref``: an id, or the path of an episode file in the data folder.

        Raises:
            InvalidEpisodeRef: Not a safe id, or a path outside the data folder.
        """
        if is_episode_id(ref):
            return ref
        if not isinstance(ref, str) or "\x00" in ref:
            raise InvalidEpisodeRef("an episode id must be a plain name")
        if ref.endswith(EPISODE_SUFFIX):
            allowed = {self._root, (self.data_dir / TRASH_DIR).resolve()}
            for candidate in (Path(ref), self.data_dir / ref):
                resolved = candidate.resolve()
                if resolved.parent in allowed and is_episode_id(resolved.stem):
                    return resolved.stem
            raise InvalidEpisodeRef(f"{ref!r} is not an episode file inside the data folder {self.data_dir}")
        if "/" in ref or "\\" in ref or ".." in ref:
            raise InvalidEpisodeRef(f"{ref!r} escapes the data folder: an episode id is a plain name "
                                    "(letters, digits, '-' and '_')")
        return validate_episode_id(ref)

    def get(self, ref: str) -> EpisodeSummary:
        """The indexed episode ``ref`` (id or file path), deleted or not.

        Raises:
            InvalidEpisodeRef: ``ref`` is unsafe.
            EpisodeNotFound: No such episode.
        """
        episode_id = self.resolve_id(ref)
        summary = self._index.get(episode_id)
        if summary is None:
            raise EpisodeNotFound(f"no episode {episode_id!r} in {self.data_dir}")
        return summary

    def list(self, deleted: bool | None = False) -> list[EpisodeSummary]:
        """Episodes oldest first: live ones (default), ``deleted=True`` the trash, ``None`` both."""
        return self._index.all(deleted=deleted)

    def query(self, query: EpisodeQuery | None = None) -> EpisodePage:
        """One page of the episodes matching ``query`` (filters, sort, paging; see :class:`EpisodeQuery`),
        answered by the index alone: the files are not read."""
        return self._index.query(query or EpisodeQuery())

    def path(self, ref: str) -> Path:
        """The episode's ``.mcap`` file."""
        return self.data_dir / self.get(ref).file

    def read(self, ref: str) -> EpisodeData:
        """The episode's aligned arrays (see :func:`studio.recording.read_episode`)."""
        return read_episode(self.path(ref))

    # ------------------------------------------------------------ recording
    def new_recording(self, *, bed_height_cm: float, source: str, seed: int | None = None, operator: str = "",
                      model_hash: str | None = None, placement: MannequinPlacement | None = None,
                      image_size_px: int = 64, episode_id: str | None = None) -> EpisodeRecorder:
        """A recorder for a new episode: attach it as ``ControlLoop.sink``, ``close()`` it when done.

        The closed file is indexed at once; a recorder that fails (disk full) leaves a
        partial file that the next opening of the library recovers.
        """
        placement = placement or MannequinPlacement()
        for _ in range(20):
            eid = validate_episode_id(episode_id) if episode_id else new_episode_id()
            path = self.data_dir / f"{eid}{EPISODE_SUFFIX}"
            if self._index.get(eid) is not None or (self.trash_dir / path.name).exists() or path.exists():
                if episode_id:
                    raise EpisodeConflict(f"episode {eid!r} exists already")
                continue
            metadata = EpisodeMetadata(
                episode_id=eid, bed_height_cm=bed_height_cm, source=source, seed=seed, operator=operator,
                software_version=__version__, model_hash=model_hash, placement_dx_m=placement.dx_m,
                placement_dy_m=placement.dy_m, placement_dyaw_rad=placement.dyaw_rad, image_size_px=image_size_px)
            try:
                return EpisodeRecorder(path, metadata, on_close=self._recorded)
            except RecordingError:
                if episode_id or not path.exists():
                    raise
                # another process took this id a moment ago: draw another
        raise EpisodeConflict("could not pick a free episode id; try again")

    def _recorded(self, recorder: EpisodeRecorder) -> None:
        with self._lock:
            self._sync()

    # ---------------------------------------------------------- reviewing
    def label(self, ref: str, *, expected_revision: int | None = None, **changes) -> EpisodeSummary:
        """Change some labels (``success``, ``phase_boundary_step``, ``notes``, ``split``, ``tags``).

        Each change that succeeds adds 1 to the episode's ``labels_revision`` (kept in the sidecar).

        Args:
            ref: The episode (id or file path).
            expected_revision: The ``labels_revision`` the change is based on; if the labels
                changed since (another browser, another process), nothing is written.
            **changes: The labels to set; the others stay as they are.

        Raises:
            StaleLabels: ``expected_revision`` is not the current revision.
            pydantic.ValidationError: A value of the wrong type or range, or an unknown label.
            ValueError: A phase boundary beyond the episode's steps.
        """
        with self._lock:
            with self._index.exclusive():  # other processes' label writes wait, too
                summary = self.get(ref)
                if expected_revision is not None and expected_revision != summary.labels_revision:
                    raise StaleLabels(summary.id, summary.labels_revision, expected_revision)
                labels = EpisodeLabels.model_validate({**summary.labels.model_dump(), **changes})
                if labels.phase_boundary_step is not None and labels.phase_boundary_step >= max(summary.steps, 1):
                    raise ValueError(f"phase boundary step must be within 0..{summary.steps - 1}, "
                                     f"got {labels.phase_boundary_step}")
                revision = summary.labels_revision + 1
                write_labels(self.data_dir / summary.file, summary.id, labels, revision)
                self._index.set_labels(summary.id, labels, revision)
            return self._index.get(summary.id)

    def delete(self, ref: str) -> EpisodeSummary:
        """Move the episode (and its labels) to ``trash/``; :meth:`restore` brings it back."""
        with self._lock:
            summary = self.get(ref)
            if summary.deleted:
                return summary
            self.trash_dir.mkdir(exist_ok=True)
            self._move(self.data_dir / summary.file, self.trash_dir)
            self._sync()
            return self._index.get(summary.id)

    def restore(self, ref: str) -> EpisodeSummary:
        """Move a deleted episode back out of ``trash/``."""
        with self._lock:
            summary = self.get(ref)
            if not summary.deleted:
                return summary
            if (self.data_dir / f"{summary.id}{EPISODE_SUFFIX}").exists():
                raise EpisodeConflict(f"cannot restore {summary.id}: a live episode of that name exists")
            self._move(self.data_dir / summary.file, self.data_dir)
            self._sync()
            return self._index.get(summary.id)

    def _move(self, episode: Path, folder: Path) -> None:
        sidecar = labels_path(episode)
        os.replace(episode, folder / episode.name)
        if sidecar.exists():
            os.replace(sidecar, folder / sidecar.name)

    # ------------------------------------------------------------- export
    def export_npz(self, out_path: str | os.PathLike, refs: list[str] | None = None, split: str | None = None,
                   success_only: bool = False, steps: int | None = None) -> ExportResult:
        """Export live episodes (all, the ``refs`` given, or one ``split``) as EIPL arrays.

        See :func:`studio.episodes.export.export_npz` for the arrays.
        """
        if refs:
            chosen = [self.get(r) for r in refs]
        else:
            chosen = self.list()
        if split is not None:
            chosen = [s for s in chosen if s.labels.split == split]
        if success_only:
            chosen = [s for s in chosen if s.labels.success]
        if not chosen:
            raise ValueError("no episodes match (check --split / --success-only, or record some with studio demo)")
        return export_npz([(s.id, read_episode(self.data_dir / s.file)) for s in chosen], out_path, steps=steps)
