"""Non-finite numbers in request bodies: refused with a 422 that names the field.

JSON has no NaN or Infinity, but Python's parser (and so FastAPI's) reads the tokens
``NaN``, ``Infinity`` and ``-Infinity`` that JavaScript and ``json.dumps`` write. Such a
value would pass a free-form field (agent options, a scenario config) and fail later in
the store, or reach the validation-error handler, which cannot echo it back as JSON. So
every JSON body is walked once before the route runs (an app-wide dependency, so new
routes are covered too) and each non-finite number is reported at its path:
``{"loc": ["body", "options", "lr0"], "msg": "options.lr0: ...", "type": "finite_number"}``.

:func:`jsonable_errors` makes any validation error list safe to send (a non-finite
``input`` or ``ctx`` value becomes its JSON-ish text).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from typing import Any

from fastapi import Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError

from .auth import bearer, require_token

_WITH_BODY = frozenset({"POST", "PUT", "PATCH", "DELETE"})
MESSAGE = "Input should be a finite number (JSON has no NaN or Infinity)"


def number_text(x: float) -> str:
    """How JavaScript and ``json.dumps`` spell a non-finite float."""
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


def non_finite_paths(value: Any, path: tuple[str | int, ...] = ()
                     ) -> Iterator[tuple[tuple[str | int, ...], float]]:
    """``(path, value)`` of every NaN / ±Infinity inside parsed JSON."""
    if isinstance(value, float):
        if not math.isfinite(value):
            yield path, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from non_finite_paths(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from non_finite_paths(v, (*path, i))


def non_finite_errors(data: Any) -> list[dict[str, Any]]:
    errors = []
    for path, x in non_finite_paths(data):
        dotted = ".".join(str(p) for p in path)
        errors.append({"type": "finite_number", "loc": ("body", *path),
                       "msg": f"{dotted}: {MESSAGE}" if dotted else MESSAGE,
                       "input": number_text(x)})
    return errors


async def reject_non_finite(request: Request) -> None:
    """App-wide dependency: a JSON body holding NaN or ±Infinity is a 422.

    Every route with a body is a mutation behind the token (docs/api.md), and a stranger
    learns nothing about a body: the token is checked first (401), as the route would.
    """
    if request.method not in _WITH_BODY:
        return
    await require_token(request, await bearer(request))
    body = await request.body()  # cached on the request: FastAPI has read it already
    if not body or (b"N" not in body and b"I" not in body):
        return  # no NaN / Infinity token can be in it: skip the second parse
    try:
        data = json.loads(body)
    except ValueError:
        return  # not JSON (or not UTF-8): FastAPI reports that itself
    errors = non_finite_errors(data)
    if errors:
        raise RequestValidationError(errors)


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return number_text(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def jsonable_errors(errors: Any) -> list[Any]:
    """A validation error list that ``json.dumps(allow_nan=False)`` accepts."""
    return _finite(jsonable_encoder(errors))
