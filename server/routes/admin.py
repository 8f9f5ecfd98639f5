"""The researcher's API: login, participants and progress, enrolment, CSV exports, server figures.

Every endpoint but the login needs the admin: the session cookie (with the CSRF rule for
state-changing requests) or HTTP Basic; see ``server.auth``.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request, Response, status
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.concurrency import iterate_in_threadpool, run_in_threadpool

from server.auth import SESSION_COOKIE, AdminAuthDep, AdminDep, client_address, refuse_foreign_origin
from server.deps import DatabaseDep, GamesDep, MetricsDep, RegistryDep, SessionDep
from server.exports import EXPORT_ORDER, export_chunks
from server.flow_service import StudyService, iso, load_participant, study_participants
from server.models import ParticipantEvent, Round
from server.routes.participants import StudyDep
from server.schemas import AgentPublic, AgentsAdmin, RefusedCheckpoint, RoundPublic
from server.study_agents import MissingAgent
from study.export_schema import TABLES
from study.flow import TERMINAL_STAGES, Stage

router = APIRouter(prefix="/api/admin", tags=["admin"])


class LoginBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    username: str = Field(max_length=256)
    password: str = Field(max_length=1024)


class EnrolBody(BaseModel):
    model_config = ConfigDict(extra="forbid")

    external_id: str | None = Field(default=None, min_length=1, max_length=128)
    """E.g. a Prolific id; only with ``count`` 1."""
    count: int = Field(default=1, ge=1, le=100)

    @model_validator(mode="after")
    def _one_external_id(self) -> EnrolBody:
        if self.count > 1 and self.external_id is not None:
            raise ValueError("external_id can only be given when enrolling one participant (count 1)")
        return self


@router.post("/login", status_code=status.HTTP_204_NO_CONTENT)
async def login(body: LoginBody, request: Request, response: Response, auth: AdminAuthDep) -> None:
    refuse_foreign_origin(request)
    # scrypt: off the event loop
    if not await run_in_threadpool(auth.check, body.username, body.password, client=client_address(request)):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong admin credentials")
    session_id, session = auth.open_session()
    auth.set_cookies(response, session_id, session)


@router.post("/logout", status_code=status.HTTP_204_NO_CONTENT)
def logout(request: Request, response: Response, auth: AdminAuthDep, _: AdminDep) -> None:
    auth.close_session(request.cookies.get(SESSION_COOKIE))
    auth.clear_cookies(response)


@router.get("/session")
def read_session(username: AdminDep) -> dict[str, str]:
    return {"username": username}


def _progress(session: Session, study: StudyService) -> dict[str, Any]:
    protocol = study.protocol
    participants, others = study_participants(session, protocol)
    events: dict[int, list[ParticipantEvent]] = {p.id: [] for p in participants}
    for row in session.scalars(select(ParticipantEvent).order_by(ParticipantEvent.participant_id,
                                                                 ParticipantEvent.seq)):
        events.setdefault(row.participant_id, []).append(row)
    rows = []
    totals = {"enrolled": 0, "consented": 0, "in_progress": 0, "done": 0, "withdrawn": 0, "rounds_completed": 0,
              "rounds_skipped": 0, "questionnaires": 0}
    for p in participants:
        loaded = load_participant(session, protocol, p, events[p.id])
        position = loaded.position
        totals["enrolled"] += 1
        totals["consented"] += any(e.kind == "consent" for e in loaded.events)
        totals["in_progress"] += position.stage not in TERMINAL_STAGES
        totals["done"] += position.stage is Stage.DONE
        totals["withdrawn"] += position.stage is Stage.WITHDRAWN
        totals["rounds_completed"] += position.rounds_completed
        totals["rounds_skipped"] += position.rounds_skipped
        totals["questionnaires"] += len(position.questionnaires)
        last = loaded.events[-1].created_at if loaded.events else p.created_at
        rows.append({"index": p.participant_index, "external_id": p.external_id, "link": f"/p/{p.token}",
                     "stage": position.stage.value, "rounds_completed": position.rounds_completed,
                     "rounds_skipped": position.rounds_skipped, "rounds_total": len(loaded.flow.assignment.rounds),
                     "questionnaires_done": len(position.questionnaires), "layouts_total": len(protocol.layouts),
                     "enrolled_at": iso(p.created_at), "last_event_at": iso(last)})
    return {"study": {"name": protocol.name, "title": protocol.title, "rounds_total": protocol.n_rounds,
                      "layouts": list(protocol.layouts)},
            "totals": totals, "participants": rows, "other_protocols": others}


@router.get("/participants")
def read_participants(_: AdminDep, session: SessionDep, study: StudyDep) -> dict[str, Any]:
    return _progress(session, study)


@router.post("/participants", status_code=status.HTTP_201_CREATED)
async def enrol_participants(_: AdminDep, body: EnrolBody, study: StudyDep) -> dict[str, Any]:
    try:
        made = await study.enrol([body.external_id] * body.count)
    except MissingAgent as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, str(exc)) from None
    return {"participants": [{"index": p.participant_index, "token": p.token, "link": f"/p/{p.token}",
                              "external_id": p.external_id} for p in made]}


@router.get("/exports")
def list_exports(_: AdminDep) -> dict[str, Any]:
    return {"exports": [{"name": name, "filename": TABLES[name].filename, "doc": TABLES[name].doc,
                         "url": f"/api/admin/exports/{name}.csv"} for name in EXPORT_ORDER]}


@router.get("/exports/{filename}")
def download_export(_: AdminDep, filename: str, db: DatabaseDep, study: StudyDep) -> StreamingResponse:
    name = filename.removesuffix(".csv")
    if not filename.endswith(".csv") or name not in EXPORT_ORDER:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"no export {filename!r}; exports: "
                                                       f"{', '.join(n + '.csv' for n in EXPORT_ORDER)}")
    chunks = export_chunks(name, db.sessions, study.protocol)
    return StreamingResponse(iterate_in_threadpool(chunks), media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": f'attachment; filename="{name}.csv"',
                                      "Cache-Control": "no-store"})


@router.get("/metrics")
def read_metrics(_: AdminDep, metrics: MetricsDep, games: GamesDep) -> dict:
    return metrics.summary(live_games=len(games), pending_rows=games.recorder.backlog)


@router.post("/metrics/reset")
def reset_metrics(_: AdminDep, metrics: MetricsDep) -> dict[str, str]:
    metrics.reset()
    return {"status": "reset"}


@router.get("/agents")
def read_agents(_: AdminDep, registry: RegistryDep) -> AgentsAdmin:
    return AgentsAdmin(
        agents=[AgentPublic(name=p.info.name, algorithm=p.info.algorithm, layout=p.info.layout) for p in registry],
        refused=[RefusedCheckpoint(path=r.path, reason=r.reason) for r in registry.refused])


@router.get("/rounds")
def list_rounds(_: AdminDep, session: SessionDep, limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0) -> list[RoundPublic]:
    rows = session.scalars(select(Round).order_by(Round.id.desc()).limit(limit).offset(offset)).all()
    return [RoundPublic.model_validate(r) for r in rows]

