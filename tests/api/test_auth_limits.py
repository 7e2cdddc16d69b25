"""Bearer token on mutating endpoints, body size limit, and the OpenAPI contract."""

from __future__ import annotations

import pytest

from .conftest import client_for

pytestmark = pytest.mark.timeout(60)

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture
def secured(settings):
    secured_settings = type(settings).model_validate({**settings.model_dump(), "api_token": TOKEN})
    with client_for(secured_settings) as c:
        yield c


def _mutations(run_id: str):
    return [
        ("POST", "/scenarios", {"name": "x", "base": "small"}),
        ("PUT", "/scenarios/x", {"base": "small"}),
        ("DELETE", "/scenarios/x", None),
        ("POST", "/runs", {"scenario": "small", "episodes": 1}),
        ("POST", f"/runs/{run_id}/stop", None),
    ]


@pytest.mark.parametrize("headers", [
    {},
    {"Authorization": "Bearer wrong"},
    {"Authorization": f"Bearer {TOKEN}x"},
    {"Authorization": f"Basic {TOKEN}"},
    {"Authorization": TOKEN},
    {"Authorization": "Bearer "},
])
def test_mutations_need_the_token(secured, headers):
    rid = secured.post("/runs", json={"scenario": "small", "episodes": 1},
                       headers=AUTH).json()["id"]
    for method, path, body in _mutations(rid):
        r = secured.request(method, path, json=body, headers=headers)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["www-authenticate"] == "Bearer"
    # Even an invalid body is 401 first: nothing is validated for a stranger.
    assert secured.post("/scenarios", json={"bogus": 1}, headers=headers).status_code == 401
    assert [r["id"] for r in secured.get("/runs").json()["runs"]] == [rid]


def test_token_accepted_and_reads_stay_open(secured):
    rid = secured.post("/runs", json={"scenario": "small", "episodes": 1},
                       headers=AUTH).json()["id"]
    codes = [secured.request(m, p, json=b, headers=AUTH).status_code
             for m, p, b in _mutations(rid)]
    assert codes == [201, 200, 204, 201, 200]
    for path in ("/health", "/scenarios", "/scenarios/small", "/runs", f"/runs/{rid}",
                 f"/runs/{rid}/episodes", f"/runs/{rid}/metrics", "/openapi.json"):
        assert secured.get(path).status_code == 200, path


def test_no_token_configured_means_open(client):
    assert client.post("/scenarios", json={"name": "x", "base": "small"}).status_code == 201


def test_oversized_bodies_are_413_json(client):
    big = {"name": "x", "config": {"description": "a" * 300_000}}
    r = client.post("/scenarios", json=big)
    assert r.status_code == 413 and r.json() == {"detail": "Content Too Large"}

    def chunks():  # no Content-Length: the limit applies while the body is read
        yield b'{"name": "x", "config": {"description": "'
        for _ in range(40):
            yield b"a" * 10_000
        yield b'"}}'
    r = client.post("/scenarios", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and r.json() == {"detail": "Content Too Large"}
    assert client.get("/scenarios/x").status_code == 404
    # A normal body passes.
    assert client.post("/scenarios", json={"name": "x", "config": {"description": "ok"}}
                       ).status_code == 201


def test_openapi_declares_every_error(client):
    spec = client.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            codes = set(op["responses"])
            if method in ("post", "put", "delete"):
                assert {"401", "413", "422"} <= codes, (method, path, codes)
                # no token configured: the token is optional, as the gateway enforces it
                assert op["security"] == [{"HTTPBearer": []}, {}], (method, path)
            if ("{run_id}" in path or "{name}" in path) and method != "put":  # PUT creates
                assert {"404", "422"} <= codes, (method, path, codes)
    dl = spec["paths"]["/runs/{run_id}/episodes/{index}"]["get"]["responses"]
    assert "application/vnd.mcap" in dl["200"]["content"] and "206" in dl
    metrics = spec["paths"]["/runs/{run_id}/metrics"]["get"]["responses"]["200"]["content"]
    assert {"application/json", "text/csv"} <= set(metrics)
    assert "text/event-stream" in \
        spec["paths"]["/runs/{run_id}/events"]["get"]["responses"]["200"]["content"]


def test_openapi_requires_the_token_only_where_the_gateway_does(secured, client):
    """With UAVRIS_API_TOKEN every mutation requires the bearer token in the document;
    without it the token is an alternative to nothing (and requests without it pass)."""
    for c, expected in ((secured, [{"HTTPBearer": []}]),
                        (client, [{"HTTPBearer": []}, {}])):
        spec = c.get("/openapi.json").json()
        mutations = [op for ops in spec["paths"].values() for m, op in ops.items()
                     if m in ("post", "put", "delete")]
        assert mutations and all(op["security"] == expected for op in mutations)
        reads = [op for ops in spec["paths"].values() for m, op in ops.items() if m == "get"]
        assert all("security" not in op for op in reads)
    assert client.post("/scenarios", json={"name": "y", "base": "small"}).status_code == 201
