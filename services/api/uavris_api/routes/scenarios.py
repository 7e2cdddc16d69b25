"""Scenarios: built-in ones are read-only; user-defined ones live in the store."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response, status

from ..auth import require_token
from ..catalog import ConfigInvalid, Resolved, UnknownScenario, is_builtin
from ..deps import GatewayDep, ScenarioNamePath
from ..errors import (
    BAD_BODY,
    CONFLICT,
    INVALID,
    NOT_FOUND,
    TOO_LARGE,
    UNAUTHORIZED,
    http_error,
    responses,
)
from ..schemas import ScenarioCreate, ScenarioDetail, ScenarioSpec, ScenarioSummary, _utc
from ..store import Conflict, NotFound

router = APIRouter(prefix="/scenarios", tags=["scenarios"])


def _detail(r: Resolved) -> ScenarioDetail:
    return ScenarioDetail(
        name=r.name, description=r.config.description, builtin=r.builtin,
        hash=r.config.stable_hash(), config=r.config,
        created_at=_utc(r.stored.created_at) if r.stored else None,
        updated_at=_utc(r.stored.updated_at) if r.stored else None)


def _build(gw, name: str, body: ScenarioSpec):
    try:
        return gw.catalog.build(name, config=body.config, base=body.base,
                                overrides=body.overrides)
    except UnknownScenario as exc:
        raise http_error(404, f"base: {exc}") from None


def _read_only(name: str) -> None:
    if is_builtin(name):
        raise http_error(409, f"scenario {name!r} is built in and read-only; create a new one "
                              f"with base={name!r}")


@router.get("", response_model=list[ScenarioSummary], summary="List scenarios")
def list_scenarios(gw: GatewayDep) -> list[ScenarioSummary]:
    out = []
    for name, _builtin in gw.catalog.names():
        try:
            r = gw.catalog.resolve(name)
        except (UnknownScenario, ConfigInvalid):
            continue  # deleted meanwhile, or no longer valid: GET /scenarios/{name} says why
        out.append(ScenarioSummary(name=r.name, description=r.config.description,
                                   builtin=r.builtin, hash=r.config.stable_hash()))
    return out


@router.get("/{name}", response_model=ScenarioDetail, summary="Full validated config",
            responses=responses(NOT_FOUND))
def get_scenario(name: ScenarioNamePath, gw: GatewayDep) -> ScenarioDetail:
    try:
        return _detail(gw.catalog.resolve(name))
    except UnknownScenario as exc:
        raise http_error(404, str(exc)) from None


@router.post("", response_model=ScenarioDetail, status_code=status.HTTP_201_CREATED,
             summary="Create a scenario from a config or from a base with overrides",
             dependencies=[Depends(require_token)],
             responses=responses(BAD_BODY, UNAUTHORIZED, NOT_FOUND, CONFLICT, TOO_LARGE,
                                 INVALID))
def create_scenario(body: ScenarioCreate, gw: GatewayDep, response: Response) -> ScenarioDetail:
    _read_only(body.name)
    config = _build(gw, body.name, body)
    try:
        gw.store.create_scenario(body.name, config.model_dump(mode="json"))
    except Conflict as exc:
        raise http_error(409, str(exc)) from None
    response.headers["Location"] = f"/scenarios/{body.name}"
    return _detail(gw.catalog.resolve(body.name))


@router.put("/{name}", response_model=ScenarioDetail,
            summary="Create or replace a user-defined scenario",
            dependencies=[Depends(require_token)],
            responses=responses({201: {"model": ScenarioDetail, "description": "Created"}},
                                BAD_BODY, UNAUTHORIZED, NOT_FOUND, CONFLICT, TOO_LARGE,
                                INVALID))
def put_scenario(name: ScenarioNamePath, body: ScenarioSpec, gw: GatewayDep,
                 response: Response) -> ScenarioDetail:
    _read_only(name)
    config = _build(gw, name, body)
    _, created = gw.store.put_scenario(name, config.model_dump(mode="json"))
    if created:
        response.status_code = status.HTTP_201_CREATED
    return _detail(gw.catalog.resolve(name))


@router.delete("/{name}", status_code=status.HTTP_204_NO_CONTENT,
               summary="Delete a user-defined scenario (runs keep their own copy)",
               dependencies=[Depends(require_token)],
               responses=responses(UNAUTHORIZED, NOT_FOUND, CONFLICT, TOO_LARGE, INVALID))
def delete_scenario(name: ScenarioNamePath, gw: GatewayDep) -> Response:
    _read_only(name)
    try:
        gw.store.delete_scenario(name)
    except NotFound as exc:
        raise http_error(404, str(exc)) from None
    return Response(status_code=status.HTTP_204_NO_CONTENT)
