"""The OpenAPI document says every answer a route gives, errors included.

Every error of the service has one body, ``ErrorResponse`` (``detail``: what and where, as a
sentence; ``errors``: the field errors of a 422 from request validation; the trial reader adds
``reason``, ``row``, ``column``).  ``install_openapi(app)`` replaces FastAPI's generated document
with one in which

- every error status a route can answer is listed with that body: 401 where a token is needed
  (found from the route's dependencies), 403 where the instructor token is, 404 where the path
  names a resource, 400 and 422 where there is a body or parameters, plus the codes a route
  declares itself (``responses={409: {"description": ...}}``) or that ``EXTRA_CODES`` lists;
- FastAPI's own 422 schema (``detail`` as an array) is gone: ours has ``detail`` as a string.

tests/test_app_fuzz.py runs schemathesis with ``--checks all`` against a real server to hold the
document to what the server answers.
"""
from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute
from pydantic import BaseModel, ConfigDict, Field

from .auth import require_any, require_instructor, require_reader


class FieldError(BaseModel):
    """One failed rule of request validation."""
    loc: list[str | int] = Field(description="where: 'body', 'query' or 'path', then the field names")
    msg: str = Field(description="what is wrong")
    type: str = Field(description="the rule's name (pydantic's error type)")


class ErrorResponse(BaseModel):
    """The body of every error answer (4xx)."""
    model_config = ConfigDict(extra="allow")
    detail: str = Field(description="what is wrong and where, as a sentence")
    errors: list[FieldError] | None = Field(None, description="422 from request validation: each failed rule")
    reason: str | None = Field(None, description="trial uploads: the reader's reason, without the place")
    row: int | None = Field(None, description="trial uploads: the line of the file (1-based), where known")
    column: str | None = Field(None, description="trial uploads: the column, where known")


DESCRIPTIONS = {
    400: "the body could not be parsed (not JSON, or a broken multipart form)",
    401: "missing or invalid token (Authorization: Bearer <token>, or ?token= where the route takes it)",
    403: "this action needs the instructor token",
    404: "no such resource",
    408: "the request body did not arrive in time",
    409: "the resource is not in a state that allows this",
    413: "the body is larger than the limit",
    415: "the body is not of a type this route reads",
    422: "the request is well-formed but invalid: 'detail' says what and where",
    429: "a limit was reached (queue, sessions, rate, request bodies arriving at once): try again later",
    503: "the service is not ready for this yet",
}

# Codes a route answers that cannot be read from its signature, by "METHOD /path".
EXTRA_CODES: dict[str, tuple[int, ...]] = {
    "POST /api/sessions": (404, 409, 429),     # unknown model_id; no free slot; per-token limit
    "POST /api/trials": (408, 413, 415, 503),  # body too slow, too large, not multipart; changed under the parser
}


def _dependants(dependant) -> list:
    """``dependant`` and all its sub-dependencies."""
    out, stack = [], [dependant]
    while stack:
        d = stack.pop()
        out.append(d)
        stack.extend(d.dependencies)
    return out


def _dependency_calls(dependant) -> set:
    return {d.call for d in _dependants(dependant) if d.call is not None}


def api_routes(app: FastAPI):
    """(APIRoute, its path as served) for every route of ``app``, through included routers
    (FastAPI 0.16x keeps them as route contexts; older ones flatten them into ``app.routes``)."""
    from fastapi import routing
    if hasattr(routing, "iter_route_contexts"):
        for ctx in routing.iter_route_contexts(app.routes):
            if isinstance(ctx.original_route, APIRoute):
                yield ctx.original_route, ctx.path_format
    else:
        for route in app.routes:
            if isinstance(route, APIRoute):
                yield route, route.path_format


def error_codes(route: APIRoute, method: str, path: str | None = None) -> set[int]:
    """The error statuses ``route`` can answer, from its dependencies, parameters and body."""
    codes = {int(c) for c in route.responses if str(c).isdigit() and int(c) >= 400}
    calls = _dependency_calls(route.dependant)
    if calls & {require_any, require_reader, require_instructor}:
        codes.add(401)
    if require_instructor in calls:
        codes.add(403)
    deps = _dependants(route.dependant)
    if any(d.path_params for d in deps):
        codes.add(404)
    has_params = route.body_field is not None or any(d.path_params or d.query_params or d.header_params
                                                     for d in deps)
    if has_params:
        codes.add(422)
    if route.body_field is not None or method in ("POST", "PUT", "PATCH"):
        codes |= {400, 422, 408, 413, 429}     # 408/413/429: the body guard (app/core/bodies.py)
    codes |= set(EXTRA_CODES.get(f"{method} {path or route.path_format}", ()))
    return codes


def build_openapi(app: FastAPI) -> dict[str, Any]:
    schema = get_openapi(title=app.title, version=app.version, description=app.description,
                         routes=app.routes)
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    err = ErrorResponse.model_json_schema(ref_template="#/components/schemas/{model}")
    components.update(err.pop("$defs", {}))
    components["ErrorResponse"] = err
    components.pop("HTTPValidationError", None)
    components.pop("ValidationError", None)
    ref = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorResponse"}}}
    for route, path in api_routes(app):
        if not route.include_in_schema:
            continue
        for method in route.methods:
            op = schema.get("paths", {}).get(path, {}).get(method.lower())
            if op is None:
                continue
            responses = op.setdefault("responses", {})
            codes = error_codes(route, method, path) | {int(c) for c in responses if c in ("422",)}
            for code in sorted(codes):
                r = responses.setdefault(str(code), {})
                r["description"] = r.get("description") or DESCRIPTIONS.get(code, "error")
                if r.get("description") in ("Validation Error", "Additional Response"):
                    r["description"] = DESCRIPTIONS.get(code, "error")
                r["content"] = ref
    return schema


def allowed_methods(app: FastAPI, path: str) -> list[str]:
    """The methods some route of ``app`` serves at ``path`` (for the Allow header of a 405)."""
    from starlette.routing import compile_path
    matches = [(route, route_path) for route, route_path in api_routes(app)
               if compile_path(route_path)[0].match(path)]
    if any(route_path == path for _, route_path in matches):      # /api/sessions/ended, not .../{id}
        matches = [(r, rp) for r, rp in matches if rp == path]
    methods = set()
    for route, _ in matches:
        methods |= set(route.methods or ())
    if "GET" in methods:
        methods.add("HEAD")
    return sorted(methods)


def install_openapi(app: FastAPI) -> None:
    """Serve ``build_openapi(app)`` (made once, on the first request) as /openapi.json."""
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app)
        return app.openapi_schema
    app.openapi = openapi
