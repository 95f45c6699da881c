"""The Episodes view's API: the library paged and filtered, one episode for review, labels,
trash / restore, its plot arrays and eye images, the MCAP download, export, and the 3D replay.

Who may do what: anyone who may open the page (the token) may read and label episodes —
label changes carry the revision they were based on, so two browsers cannot overwrite each
other unknowingly. The 3D replay holds the live robot still, so it takes what driving takes:
the control lock, or control free.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Header, Path, Query, Request
from fastapi.responses import FileResponse, Response
from pydantic import ValidationError

from studio.core.validation import validation_error_line

from studio.episodes.exceptions import EpisodeConflict, EpisodeNotFound, InvalidEpisodeRef, StaleLabels
from studio.episodes.query import EpisodePage, EpisodeQuery
from studio.recording.exceptions import RecordingError
from studio.review.exceptions import ReviewError
from studio.server.exceptions import Conflict, StudioServerError
from studio.server.messages import episodes as e
from studio.server.messages import http as m
from studio.server.routes.client_id import client_id
from studio.server.routes.state import StateView
from studio.server.service import StudioService
from studio.review.series import EpisodeSeries

EXPORT_DIR = "exports"
EXPORT_MAX_EPISODES = 500
ERRORS = {400: {"model": m.ErrorResponse}, 404: {"model": m.ErrorResponse}, 409: {"model": m.ErrorResponse},
          422: {"model": m.ErrorResponse}}
EpisodeId = Annotated[str, Path(min_length=1, max_length=200, description="an episode id")]


class NotFound(StudioServerError):
    status_code = 404


class Invalid(StudioServerError):
    status_code = 422


def _events(data) -> list[e.EpisodeEvent]:
    out = []
    for row, events in enumerate(data.events):
        for event in events:
            kind = event.get("type")
            if kind in ("mode", "phase"):
                out.append(e.EpisodeEvent(row=row, type=kind, value=str(event.get(kind, ""))))
    return out


def episodes_router(service: StudioService, view: StateView) -> APIRouter:
    router = APIRouter()
    library = service.library
    desk = service.review

    def detail(ref: str) -> e.EpisodeDetail:
        opened = desk.open(ref)
        meta = opened.data.metadata
        return e.EpisodeDetail(
            summary=library.get(opened.summary.id), proposal=opened.proposal, events=_events(opened.data),
            placement={"dx_m": meta.placement_dx_m, "dy_m": meta.placement_dy_m, "dyaw_rad": meta.placement_dyaw_rad},
            image_size_px=meta.image_size_px, has_mannequin_poses=opened.data.mannequin_bodies is not None,
            download_url=f"/api/episodes/{opened.summary.id}/file")

    @router.get("/api/episodes", response_model=EpisodePage, responses=ERRORS)
    def list_episodes(request: Request) -> EpisodePage:
        """Episodes matching the filters, one page (``offset``, ``limit``), sorted (``sort``, ``order``)."""
        params = dict(request.query_params)
        try:
            query = EpisodeQuery.model_validate(params, strict=False)
        except ValidationError as exc:
            raise Invalid(validation_error_line(exc)) from None
        return library.query(query)

    @router.get("/api/episodes/{episode_id}", response_model=e.EpisodeDetail, responses=ERRORS)
    def get_episode(episode_id: EpisodeId) -> e.EpisodeDetail:
        return _guard(lambda: detail(episode_id))

    @router.get("/api/episodes/{episode_id}/series", response_model=EpisodeSeries, responses=ERRORS)
    def get_series(episode_id: EpisodeId,
                   max_points: Annotated[int, Query(ge=2, le=100_000)] = 2000) -> Response:
        """The arrays the timeline plots, at most ``max_points`` points per line."""
        series = _guard(lambda: desk.series(episode_id, max_points))
        # tens of thousands of floats: serialized once here, not validated again on the way out
        return Response(series.model_dump_json(), media_type="application/json")

    @router.get("/api/episodes/{episode_id}/image", responses={**ERRORS, 200: {"content": {"image/png": {}}}},
                response_class=Response)
    def get_image(episode_id: EpisodeId, step: Annotated[int, Query(ge=0)],
                  eye: Literal["left", "right"] = "left") -> Response:
        """One eye image at a row of the episode, as PNG."""
        png = _guard(lambda: desk.image_png(episode_id, step, eye))
        return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})

    @router.get("/api/episodes/{episode_id}/telemetry", responses=ERRORS)
    def get_telemetry(episode_id: EpisodeId, step: Annotated[int, Query(ge=0)]) -> dict:
        """A policy run's record of one row: attention points (pixels), SKNet a / b, who drove (null: none)."""
        return {"step": step, "telemetry": _guard(lambda: desk.telemetry(episode_id, step))}

    @router.get("/api/episodes/{episode_id}/file", response_class=FileResponse, responses=ERRORS)
    def download(episode_id: EpisodeId) -> FileResponse:
        """The episode's MCAP file (opens in Foxglove)."""
        path = _guard(lambda: library.path(episode_id))
        return FileResponse(path, media_type="application/octet-stream", filename=path.name)

    @router.post("/api/episodes/{episode_id}/labels", response_model=e.EpisodeDetail, responses=ERRORS)
    def set_labels(episode_id: EpisodeId, body: e.LabelsUpdate) -> e.EpisodeDetail:
        """Change labels; refused (409) if they changed since ``revision``."""
        changes = {k: getattr(body, k) for k in body.model_fields_set if k != "revision"}
        if "tags" in changes:
            changes["tags"] = tuple(changes["tags"] or ())
        if "notes" in changes and changes["notes"] is None:
            changes["notes"] = ""
        _guard(lambda: library.label(episode_id, expected_revision=body.revision, **changes))
        return _guard(lambda: detail(episode_id))

    @router.post("/api/episodes/{episode_id}/trash", response_model=e.EpisodeDetail, responses=ERRORS)
    def trash(episode_id: EpisodeId, x_studio_client: str | None = Header(default=None)) -> e.EpisodeDetail:
        """Move the episode to the trash (its file is kept; restore brings it back)."""
        replay = desk.replay
        if replay is not None and replay.episode_id == episode_id:
            desk.end_replay(client_id(x_studio_client), force=True)
        _guard(lambda: library.delete(episode_id))
        return _guard(lambda: detail(episode_id))

    @router.post("/api/episodes/{episode_id}/restore", response_model=e.EpisodeDetail, responses=ERRORS)
    def restore(episode_id: EpisodeId) -> e.EpisodeDetail:
        _guard(lambda: library.restore(episode_id))
        return _guard(lambda: detail(episode_id))

    @router.post("/api/episodes/export", response_model=e.ExportResponse, responses=ERRORS)
    def export(body: e.ExportRequest) -> e.ExportResponse:
        """Write the filter's episodes (all pages, at most 500) as EIPL ``.npz`` into the data folder's exports/."""
        query = body.query.model_copy(update={"offset": 0, "limit": 1})
        total = library.query(query).total
        if total == 0:
            raise Invalid("no episodes match the filter: nothing to export")
        if total > EXPORT_MAX_EPISODES:
            raise Invalid(f"the filter matches {total} episodes; export at most {EXPORT_MAX_EPISODES} at once "
                          "(narrow the filter)")
        ids: list[str] = []
        while len(ids) < total:
            page = library.query(body.query.model_copy(update={"offset": len(ids), "limit": 500}))
            if not page.episodes:
                break
            ids += [s.id for s in page.episodes]
        out = library.data_dir / EXPORT_DIR / f"{body.name}.npz"
        result = _guard(lambda: library.export_npz(out, refs=ids, steps=body.steps))
        return e.ExportResponse(file=f"{EXPORT_DIR}/{result.path.name}", episodes=len(result.episode_ids),
                                steps=result.steps, longest_steps=result.longest_steps, download_url=f"/api/exports/{result.path.name}")

    @router.get("/api/exports/{name}", response_class=FileResponse, responses=ERRORS)
    def download_export(name: Annotated[str, Path(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\.npz$")]) -> FileResponse:
        path = library.data_dir / EXPORT_DIR / name
        if not path.is_file():
            raise NotFound(f"no export {name!r}")
        return FileResponse(path, media_type="application/octet-stream", filename=name)

    # ------------------------------------------------------------- replay
    @router.get("/api/review", response_model=m.ReplayStatus)
    def replay_status() -> m.ReplayStatus:
        return view.replay_status()

    @router.post("/api/review/replay", response_model=m.ReplayStatus, responses=ERRORS)
    def start_replay(body: e.ReplayRequest, x_studio_client: str | None = Header(default=None)) -> m.ReplayStatus:
        """Show the episode in the 3D view; the live robot holds still until the replay ends."""
        _guard(lambda: desk.start_replay(body.episode_id, client_id(x_studio_client), body.step))
        return view.replay_status()

    @router.post("/api/review/seek", response_model=m.ReplayStatus, responses=ERRORS)
    def seek(body: e.ReplaySeek, x_studio_client: str | None = Header(default=None)) -> m.ReplayStatus:
        desk.seek(body.step, client_id(x_studio_client))
        return view.replay_status()

    @router.post("/api/review/end", response_model=m.ReplayStatus, responses=ERRORS)
    def end_replay(x_studio_client: str | None = Header(default=None)) -> m.ReplayStatus:
        """Back to the live scene, exactly as it was."""
        desk.end_replay(client_id(x_studio_client))
        return view.replay_status()

    return router


def _guard(fn):
    """Run a library call, answering its errors with the status that fits each."""
    try:
        return fn()
    except EpisodeNotFound as exc:
        raise NotFound(str(exc)) from None
    except InvalidEpisodeRef as exc:
        raise StudioServerError(str(exc)) from None
    except (StaleLabels, EpisodeConflict) as exc:
        raise Conflict(str(exc)) from None
    except ValidationError as exc:
        raise Invalid(validation_error_line(exc)) from None
    except (RecordingError, ReviewError) as exc:
        raise Invalid(f"the episode file cannot be read: {str(exc).splitlines()[0]}") from None
    except ValueError as exc:
        raise Invalid(str(exc).splitlines()[0]) from None
