"""Train and evaluate from the page: jobs (create, list, show, cancel, resume, log, loss curves, plots),
the policies list, and ``/ws/jobs``, a WebSocket of job events (no polling per client).

Jobs change no live state, so they take no control lock: anyone who may open the page may start
one (on a server off loopback, the token already limits who that is).
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Path as PathParam, Query, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse
from pydantic import ValidationError

from studio.core.validation import validation_error_line
from studio.jobs import JobParamsError, JobRecord, JobStateError, UnknownJob
from studio.jobs.specs import PLOTS_DIR
from studio.server.exceptions import Conflict
from studio.server.jobs_desk import Invalid, JobsDesk, NotFound
from studio.server.messages import http as m
from studio.server.messages import jobs as j

ERRORS = {404: {"model": m.ErrorResponse}, 409: {"model": m.ErrorResponse}, 422: {"model": m.ErrorResponse}}
JobId = Annotated[str, PathParam(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
PLOT_NAMES = r"^[A-Za-z0-9_-]{1,64}\.png$"


def _guard(fn):
    try:
        return fn()
    except UnknownJob as exc:
        raise NotFound(str(exc)) from None
    except JobStateError as exc:
        raise Conflict(str(exc)) from None
    except JobParamsError as exc:
        raise Invalid(str(exc)) from None
    except ValidationError as exc:
        raise Invalid(validation_error_line(exc)) from None


def jobs_router(desk: JobsDesk) -> APIRouter:
    router = APIRouter()
    runner = desk.runner

    @router.post("/api/jobs/train/plan", response_model=j.TrainPlan, responses=ERRORS)
    def plan_training(form: j.TrainForm) -> j.TrainPlan:
        """What the train form would run: episodes selected, validation, epochs, an estimate, or why it cannot."""
        return _guard(lambda: desk.plan(form)[0])

    @router.post("/api/jobs/train", response_model=j.TrainStarted, responses=ERRORS)
    def start_training(form: j.TrainForm) -> j.TrainStarted:
        """Queue a training job (refused in one line, before anything starts, if it cannot run)."""
        return _guard(lambda: desk.start_training(form))

    @router.post("/api/jobs/eval", response_model=JobRecord, responses=ERRORS)
    def start_evaluation(form: j.EvalForm) -> JobRecord:
        """Queue an evaluation job: paper Table I of one policy, with its plots."""
        return _guard(lambda: desk.start_evaluation(form))

    @router.get("/api/jobs", response_model=j.JobList)
    def list_jobs(limit: Annotated[int, Query(ge=1, le=1000)] = 100) -> j.JobList:
        """Jobs, newest first."""
        return j.JobList(jobs=desk.store.list(limit=limit))

    @router.get("/api/jobs/{job_id}", response_model=JobRecord, responses=ERRORS)
    def get_job(job_id: JobId) -> JobRecord:
        return _guard(lambda: runner.get(job_id))

    @router.post("/api/jobs/{job_id}/cancel", response_model=JobRecord, responses=ERRORS)
    def cancel(job_id: JobId) -> JobRecord:
        """End the job's whole process group; its run folder is kept."""
        return _guard(lambda: runner.cancel(job_id))

    @router.post("/api/jobs/{job_id}/resume", response_model=JobRecord, responses=ERRORS)
    def resume(job_id: JobId, body: j.ResumeRequest | None = None) -> JobRecord:
        """Continue an interrupted, cancelled or failed training from its last epoch (a new job)."""
        return _guard(lambda: runner.resume(job_id, body.epochs if body else None))

    @router.get("/api/jobs/{job_id}/log", response_model=j.JobLog, responses=ERRORS)
    def log(job_id: JobId, lines: Annotated[int, Query(ge=1, le=5000)] = 200) -> j.JobLog:
        return j.JobLog(job_id=job_id, lines=_guard(lambda: runner.log_tail(job_id, lines)))

    @router.get("/api/jobs/{job_id}/curves", response_model=j.JobCurves, responses=ERRORS)
    def curves(job_id: JobId) -> j.JobCurves:
        """The run's epochs so far (``log.jsonl``): losses per term, timing."""
        record = _guard(lambda: runner.get(job_id))
        return j.JobCurves(job_id=job_id, rows=desk.curves(record))

    @router.get("/api/jobs/{job_id}/plots/{name}", response_class=FileResponse, responses=ERRORS)
    def plot(job_id: JobId, name: Annotated[str, PathParam(pattern=PLOT_NAMES)]) -> FileResponse:
        """A PNG an evaluation job wrote (left wrist torque, hand height, SKNet a / b over time)."""
        record = _guard(lambda: runner.get(job_id))
        path = Path(record.run_dir) / PLOTS_DIR / name
        if not path.is_file():
            raise NotFound(f"job {job_id} has no plot {name}")
        return FileResponse(path, media_type="image/png")

    @router.get("/api/policies", response_model=j.PolicyList)
    def policies() -> j.PolicyList:
        """The shipped policies and every training job's best checkpoint, with what each was trained on."""
        return desk.policies()

    @router.post("/api/policies/rename", response_model=j.PolicyInfo, responses=ERRORS)
    def rename(body: j.PolicyRename) -> j.PolicyInfo:
        return desk.rename(body.path, body.name)

    @router.post("/api/policies/trash", response_model=j.PolicyList, responses=ERRORS)
    def trash(body: j.PolicyRef) -> j.PolicyList:
        """Move a job's run folder to the data folder's trash (shipped policies stay)."""
        desk.trash(body.path)
        return desk.policies()

    @router.websocket("/ws/jobs")
    async def ws_jobs(ws: WebSocket) -> None:
        """``{"type": "jobs", "jobs": [...]}`` on connect, then ``{"type": "job_event", "event": {...}}``."""
        await ws.accept()
        queue: asyncio.Queue[str] = asyncio.Queue(maxsize=2000)
        desk.hub.queues.add(queue)
        try:
            await ws.send_text(j.JobList(jobs=desk.store.list(limit=100)).model_dump_json()
                               .replace('{"jobs"', '{"type":"jobs","jobs"', 1))

            async def pump() -> None:
                while True:
                    await ws.send_text(await queue.get())

            sender = asyncio.create_task(pump())
            try:
                while (await ws.receive())["type"] != "websocket.disconnect":
                    pass  # nothing to say from the client; keep-alives are ignored
            finally:
                sender.cancel()
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        finally:
            desk.hub.queues.discard(queue)
            with contextlib.suppress(Exception):
                await ws.close()

    return router

