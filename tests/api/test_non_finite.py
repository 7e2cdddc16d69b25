"""NaN, Infinity and -Infinity in any field of any route: a 422 that names the field.

The routes and their fields are read from the app's own OpenAPI document, so a route
added later is probed too. Python's JSON parser (and so FastAPI's) accepts the three
tokens, which JavaScript's ``JSON.stringify``-less encoders and ``json.dumps`` write.
"""

from __future__ import annotations

import json
import math
import re

import pytest

from uavris_api.finite import jsonable_errors, non_finite_errors

pytestmark = pytest.mark.timeout(120)

BAD = ("NaN", "Infinity", "-Infinity")


def _resolve(doc, schema):
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        schema = doc["components"]["schemas"][name]
    return schema


def _types(doc, schema) -> set[str]:
    """JSON types a schema admits (``anyOf`` / ``oneOf`` flattened); empty = anything."""
    schema = _resolve(doc, schema)
    out = set()
    if "type" in schema:
        t = schema["type"]
        out |= set(t) if isinstance(t, list) else {t}
    for key in ("anyOf", "oneOf"):
        for sub in schema.get(key, []):
            sub_types = _types(doc, sub)
            if not sub_types:
                return set()
            out |= sub_types
    return out


def _free_form(doc, schema) -> bool:
    """An object whose values are arbitrary JSON (options, config, overrides)."""
    schema = _resolve(doc, schema)
    if schema.get("type") == "object" and "properties" not in schema:
        return True
    return any(_free_form(doc, s) for s in schema.get("anyOf", []))


def _filler(doc, name, schema):
    """A plain valid value for a required field that is not the one being probed."""
    types = _types(doc, schema)
    if name in ("scenario", "base"):
        return "small"
    if "string" in types:
        return "nan-probe"
    if "integer" in types or "number" in types:
        return 1
    if "boolean" in types:
        return False
    return {}


def body_probes(doc):
    """(method, path template, body text, expected loc) for every body field."""
    for path, item in doc["paths"].items():
        for method, op in item.items():
            content = op.get("requestBody", {}).get("content", {})
            if "application/json" not in content:
                continue
            schema = _resolve(doc, content["application/json"]["schema"])
            props = schema.get("properties", {})
            assert props, f"{method} {path}: body schema without properties"
            required = schema.get("required", [])
            for field, field_schema in props.items():
                base = {n: _filler(doc, n, props[n]) for n in required if n != field}
                for bad in BAD:
                    values = [(bad, [field])]
                    if _free_form(doc, field_schema) or not _types(doc, field_schema):
                        # nested at depth, where only a walk of the whole body finds it
                        values.append(('{"a": {"b": [1, %s]}}' % bad, [field, "a", "b", 1]))
                    for text, loc in values:
                        parts = [f'"{k}": {json.dumps(v)}' for k, v in base.items()]
                        parts.append(f'"{field}": {text}')
                        yield method.upper(), path, "{" + ", ".join(parts) + "}", ["body", *loc]


def param_probes(doc):
    """(method, path template, query, expected loc) for every numeric path/query param."""
    for path, item in doc["paths"].items():
        for method, op in item.items():
            for p in op.get("parameters", []):
                if p["in"] not in ("path", "query"):
                    continue
                if not _types(doc, p["schema"]) & {"integer", "number"}:
                    continue
                for bad in BAD:
                    yield method.upper(), path, p["in"], p["name"], bad


@pytest.fixture
def probe(client):
    """The client, a run and a user scenario to aim the path templates at."""
    run_id = client.post("/runs", json={"scenario": "small", "episodes": 1}).json()["id"]
    assert client.post("/scenarios", json={"name": "mine", "base": "small"}).status_code == 201

    def fill(path: str, values: dict[str, str] | None = None) -> str:
        values = values or {}

        def one(m):
            name = m.group(1)
            if name in values:
                return values[name]
            return {"run_id": run_id, "name": "mine", "index": "0"}.get(name, "x")
        return re.sub(r"\{([^}]+)\}", one, path)
    return client, fill, run_id


def _assert_names(r, loc, what):
    assert r.status_code == 422, (what, r.status_code, r.text)
    detail = json.loads(r.text, parse_constant=lambda c: pytest.fail(f"{what}: {c} in reply"))
    locs = [e["loc"] for e in detail["detail"]]
    assert loc in locs, (what, locs)


def test_every_body_field_of_every_route(probe):
    client, fill, run_id = probe
    doc = client.get("/openapi.json").json()
    probes = list(body_probes(doc))
    routes = {(m, p) for m, p, _, _ in probes}
    # the routes the issue named, found from the schema (not listed here to be probed)
    assert {("POST", "/runs"), ("POST", "/scenarios"), ("PUT", "/scenarios/{name}")} <= routes
    before = client.get("/runs").json()["runs"]
    for method, path, text, loc in probes:
        r = client.request(method, fill(path), content=text,
                           headers={"content-type": "application/json"})
        _assert_names(r, loc, f"{method} {path} {text}")
    # nothing was created or changed by any probe
    assert client.get("/runs").json()["runs"] == before
    assert [s["name"] for s in client.get("/scenarios").json() if not s["builtin"]] == ["mine"]


def test_every_numeric_path_and_query_parameter(probe):
    client, fill, _ = probe
    doc = client.get("/openapi.json").json()
    probes = list(param_probes(doc))
    assert any(where == "path" for _, _, where, _, _ in probes)
    assert any(where == "query" for _, _, where, _, _ in probes)
    for method, path, where, name, bad in probes:
        if where == "path":
            r = client.request(method, fill(path, {name: bad}))
        else:
            r = client.request(method, fill(path), params={name: bad})
        _assert_names(r, [where, name], f"{method} {path} {where} {name}={bad}")


def test_agent_options_with_nan_never_reach_the_store(client):
    r = client.post("/runs", content='{"scenario": "small", "episodes": 2, '
                    '"options": {"lr0": NaN, "hidden": 8}}',
                    headers={"content-type": "application/json"})
    _assert_names(r, ["body", "options", "lr0"], "options")
    assert "options.lr0" in r.json()["detail"][0]["msg"]
    assert client.get("/runs").json()["runs"] == []


def test_error_lists_are_made_sendable():
    errors = [{"loc": ("body", "x"), "msg": "m", "type": "t", "input": math.nan,
               "ctx": {"limit": math.inf, "values": [-math.inf, 1.5]}}]
    safe = jsonable_errors(errors)
    text = json.dumps(safe, allow_nan=False)
    assert '"input": "NaN"' in text and '"limit": "Infinity"' in text
    assert '["-Infinity", 1.5]' in text
    assert [e["loc"] for e in non_finite_errors({"a": [1.0, {"b": math.nan}], "c": 2.0})] == \
        [("body", "a", 1, "b")]
