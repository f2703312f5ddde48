"""What every route shares: the server's state, database sessions, who is asking and what they may do,
and the one mapping from errors to HTTP responses.

Contract: a route raises `ApiError` (or one of the domain errors mapped in `ERRORS`) and the client gets
`{"detail": ..., "field": ...}` with the status; anything unexpected is logged and answered with a 500 that
says only that, never a stack trace.
"""

from __future__ import annotations

import re
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import PurePosixPath
from typing import Annotated, Any
from urllib.parse import unquote_plus

from fastapi import Depends, FastAPI, Path, Request, WebSocket
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker
from starlette.convertors import Convertor, register_url_convertor
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import Scope

from btfscan.api.schemas import ErrorOut
from btfscan.api.settings import Settings
from btfscan.dataset import DatasetError
from btfscan.exr import ExrError
from btfscan.plans import Plan, bind, plan_from_json
from btfscan.rig.config import RigSpec
from btfscan.rig.errors import RigError
from btfscan.rig.kinematics import Unreachable
from btfscan.service.errors import Busy, Invalid, NotPossible, TooLarge, shorten
from btfscan.service.eta import RigModel, path_size
from btfscan.service.evaluations import Evaluations
from btfscan.service.events import EventHub
from btfscan.service.jobs import JobInvalid, JobMoved
from btfscan.service.offload import Offload
from btfscan.service.previews import Previews
from btfscan.service.reconstructions import Reconstructions
from btfscan.service.rigs import RigBusy
from btfscan.store.archive import Archive, ArchiveError
from btfscan.store.keys import allows, authenticate
from btfscan.store.models import Job, Role
from btfscan.store.states import IllegalTransition
from btfscan.store.storage import StorageError, StorageUnavailable


class IdConvertor(Convertor[int]):
    """`{name:id}` in a route path: a signed whole number, so `/api/jobs/estimate` is not job "estimate" (a
    method it lacks is a 405 there, not a 422), while -1 or 2^63 still reach the schema's bounds (422)."""

    regex = "-?[0-9]+"

    def convert(self, value: str) -> int:
        return int(value)

    def to_string(self, value: int) -> str:
        return str(value)


register_url_convertor("id", IdConvertor())

# ids and positions are PostgreSQL `integer` columns: anything larger is refused by the schema (422), not the database
MAX_ID = 2**31 - 1
DbId = Annotated[int, Path(ge=1, le=MAX_ID, description="an id of the archive (1 .. 2^31 - 1)")]
Order = Annotated[int, Path(ge=0, le=MAX_ID, description="a sample's position in its scan, from 0")]
# the one documented place of a key in a query string (download links and the browser's WebSocket)
KEY_PARAMETER = "key"
# a browser's session (POST /api/session): its key in a cookie sent with reads only, so that images and download
# links carry no key; writes need the key in a header, which another site's page cannot send (no CSRF)
SESSION_COOKIE = "btfscan_session"
BEARER_CHALLENGE = {"WWW-Authenticate": 'Bearer realm="btfscan"'}


class ApiError(Exception):
    def __init__(
        self, status: int, detail: str, field: str | None = None, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(detail)
        self.status, self.detail, self.field = status, detail, field
        self.headers = headers


@dataclass
class ServerState:
    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    archive: Archive
    specs: dict[str, RigSpec]
    hub: EventHub
    workers: list[str] = field(default_factory=list)
    models: dict[str, RigModel] = field(init=False)  # one per rig, so its plans' travel is computed once
    plans: JobPlans = field(default_factory=lambda: JobPlans())  # parsed once per process, bounded
    evaluations: Evaluations = field(default_factory=Evaluations)  # the running and failed ones
    reconstructions: Reconstructions = field(default_factory=Reconstructions)  # likewise
    previews: Previews = field(default_factory=Previews)  # white points, cylinders, spheres
    offload: Offload = field(default_factory=Offload)  # the work process: sphere previews, long plans' checks

    def __post_init__(self) -> None:
        self.models = {name: RigModel.of_spec(spec) for name, spec in self.specs.items()}

    def job_plan(self, job: Job) -> JobPlan:
        """The job's plan, parsed and bound to its rig once per process (a job's plan never changes), so listing
        a job does not read or parse thousands of pairs again."""
        return self.plans.get(job, self.specs.get(job.rig))


class JobPlans:
    """Jobs' parsed plans, most recently used last, at most `kept` of them weighing at most `max_bytes` (by
    default 128 MB: 39 lists of 10,000 pairs, where a count alone let 1,024 of them hold 3.4 GB)."""

    def __init__(self, kept: int = 1024, max_bytes: int = 128 * 2**20) -> None:
        self.kept, self.max_bytes = kept, max_bytes
        self.plans: OrderedDict[int, JobPlan] = OrderedDict()
        self.bytes = 0  # their weight
        self.lock = threading.Lock()  # request threads share it

    def get(self, job: Job, spec: RigSpec | None) -> JobPlan:
        with self.lock:
            known = self.plans.get(job.id)
            if known is not None:
                self.plans.move_to_end(job.id)
                return known
        made = JobPlan.of(job.plan, spec)  # outside the lock: a long plan takes a while
        with self.lock:
            if job.id not in self.plans:
                self.plans[job.id] = made
                self.bytes += made.weight
            while len(self.plans) > self.kept or self.bytes > self.max_bytes:
                _, gone = self.plans.popitem(last=False)
                self.bytes -= gone.weight
        return made


PAIR_BYTES = {"DirectionList": 340}  # a parsed pair of an explicit list (measured: 3.4 MB for 10,000)


@dataclass(frozen=True)
class JobPlan:
    """A job's plan as the API shows it (`summary`: an explicit list as its count) and as its rig runs it."""

    summary: dict[str, Any]
    plan: Plan | None  # None if it no longer parses (kept as stored; not shown an estimate)

    @property
    def weight(self) -> int:
        """About the bytes it holds: a list's parsed pairs, 16 per pair of a hemisphere's index arrays."""
        if self.plan is None:
            return 1024
        return 1024 + PAIR_BYTES.get(type(self.plan).__name__, 16) * path_size(self.plan)

    @staticmethod
    def of(raw: dict[str, Any], spec: RigSpec | None) -> JobPlan:
        summary = raw
        if raw.get("kind") == "directions":
            summary = {"kind": "directions", "count": len(raw.get("directions") or [])}
        try:
            plan = plan_from_json(raw)
            return JobPlan(summary, bind(plan, spec.kinematics) if spec is not None else plan)
        except ValueError:
            return JobPlan(summary, None)


def server(request: Request) -> ServerState:
    state: ServerState = request.app.state.btfscan
    return state


def db(request: Request) -> Iterator[Session]:
    with server(request).sessions() as session:
        yield session


@dataclass(frozen=True)
class Principal:
    role: Role | None
    name: str | None

    @property
    def who(self) -> str:
        return self.name or "anonymous"


bearer = HTTPBearer(auto_error=False, description="an API key: `btfscan keys create --role R`")
header_key = APIKeyHeader(name="X-API-Key", auto_error=False, description="the same key, as a header")


def identify(state: ServerState, key: str | None) -> Principal:
    if not key:
        return Principal(None, None)
    with state.sessions() as s:
        row = authenticate(s, key)
        if row is None:
            raise ApiError(401, "the API key is not valid (unknown or revoked)")
        return Principal(row.role, row.name)


def query_key(query_string: bytes) -> str | None:
    """The key given as `key=` in a raw query string, under exactly that name: a name that only decodes to
    `key` (`%6Bey=`) is not the documented parameter, so it authenticates nobody (and is redacted from logs)."""
    for part in query_string.split(b"&"):
        name, eq, value = part.partition(b"=")
        if eq and name == KEY_PARAMETER.encode():
            return unquote_plus(value.decode("latin-1")) or None
    return None


def presented_key(
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
    key: Annotated[str | None, Depends(header_key)],
) -> str | None:
    """The key a request carries in a header (`Authorization: Bearer KEY` or `X-API-Key`), if any."""
    return credentials.credentials if credentials else key


def principal(request: Request, presented: Annotated[str | None, Depends(presented_key)]) -> Principal:
    if presented is None and request.method in ("GET", "HEAD"):  # an image or a link sends no header; reads only
        presented = query_key(request.scope.get("query_string", b""))
        if presented is None:
            return session_principal(server(request), request.cookies.get(SESSION_COOKIE))
    return identify(server(request), presented)


def session_principal(state: ServerState, key: str | None) -> Principal:
    """Who a browser's session cookie names: its key, or no one if that key is no longer valid (the browser
    cannot drop an HttpOnly cookie; the page learns from its own requests' 401s and ends the session)."""
    try:
        return identify(state, key)
    except ApiError:
        return Principal(None, None)


def check(state: ServerState, who: Principal, needed: Role) -> Principal:
    if who.role is None:
        if needed is Role.viewer and state.settings.reading_is_open():
            return who
        raise ApiError(401, f"this needs an API key with the {needed} role (send it as `Authorization: Bearer KEY`)")
    if not allows(who.role, needed):
        raise ApiError(403, f"this needs the {needed} role; the key {who.name!r} is a {who.role}")
    return who


def need(role: Role) -> Any:
    def dependency(request: Request, who: Annotated[Principal, Depends(principal)]) -> Principal:
        return check(server(request), who, role)

    dependency.role = role  # type: ignore[attr-defined]  # read by `roles`, for the served schema
    return Depends(dependency)


def roles(dependant: Dependant) -> set[Role]:
    """The roles a route's dependencies ask for."""
    found = set()
    for d in dependant.dependencies:
        role = getattr(d.call, "role", None)
        if isinstance(role, Role):
            found.add(role)
        found |= roles(d)
    return found


OPEN_PATHS = ("/api/me",)  # routes that take a key but answer without one too


def websocket_principal(ws: WebSocket) -> Principal:
    state: ServerState = ws.app.state.btfscan
    return check(state, identify(state, query_key(ws.scope.get("query_string", b""))), Role.viewer)


Viewer = Annotated[Principal, need(Role.viewer)]
Operator = Annotated[Principal, need(Role.operator)]
Admin = Annotated[Principal, need(Role.admin)]
Db = Annotated[Session, Depends(db)]
State = Annotated[ServerState, Depends(server)]

# domain errors -> their status (the body's `field` is the error's own `field` attribute, if it has one)
ERRORS: dict[type[Exception], int] = {
    JobInvalid: 422,
    DatasetError: 422,
    ExrError: 422,
    Unreachable: 422,
    IllegalTransition: 409,
    JobMoved: 409,
    RigBusy: 409,
    RigError: 503,
    ArchiveError: 400,
    TooLarge: 413,
    Invalid: 422,
    NotPossible: 409,
    Busy: 503,
    StorageUnavailable: 503,  # the archive's bucket does not answer: ask again
    StorageError: 502,  # it refused the request (credentials or policy changed since the start)
}


PLAN_KINDS = ("in-plane", "directions")


MAX_ECHO = 80  # characters of a refused value shown back in a 422
MAX_DETAIL = 2_000  # characters of any error's detail: a message never carries a request's bulk back


def validation_problem(errors: Sequence[Any]) -> tuple[str, str]:
    """What a 422 says of pydantic's `errors` (the first, and how many more), and the field it names."""
    first = errors[0] if errors else {"loc": (), "msg": "invalid request"}
    raw = [str(p) for p in first.get("loc", ()) if p not in ("body", "query", "path")]
    raw = [p if len(p) <= MAX_ECHO // 2 else f"{p[: MAX_ECHO // 2 - 3]}..." for p in raw]  # the request's keys
    # a tagged union (the plan) puts its tag in the location: plan.in-plane.resolution -> plan.resolution
    loc = [p for i, p in enumerate(raw) if not (i > 0 and raw[i - 1] == "plan" and p in PLAN_KINDS)]
    where = ".".join(loc) or "request"
    shown = echo(first.get("input"))
    more = f"; and {len(errors) - 1} more problem(s)" if len(errors) > 1 else ""
    return f"{where}: {first.get('msg', 'invalid')}{shown}{more}", where


def echo(value: object) -> str:
    """What a 422 shows of the value it refuses: a short scalar as written, else only its kind and size, never
    the value itself (a 14 MB list refused is not sent back)."""
    if value is None or isinstance(value, dict):
        return ""
    if isinstance(value, list | tuple):
        return f" (got a list of {len(value):,} items)"
    return f" (got {shorten(repr(value), MAX_ECHO, MAX_ECHO - 20)})"


OBJECT_AT = re.compile(r"<([\w.]+) object at 0x[0-9a-fA-F]+>")
# tempfile's folders: the system's (tmp and 8 random characters) and the archive's scratch ones (named after
# their process, then ~ and 8 random characters)
TEMPORARY = re.compile(r"[^\s'\"(]*/(?:tmp|[^/\s'\"(]*~)[a-z0-9_]{8}/(?:(?:dataset|bonn|clean)/)?")
EXPORTING = re.compile(r"[^\s'\"(]*exports/[^/\s'\"(]*~[a-z0-9_]{8}\.zip")  # an export's zip being made


def scrub(detail: str, roots: Sequence[str] = ()) -> str:
    """A message as a client may read it: an object's repr without its address (`<BytesIO>`), paths inside
    `roots` (the archive) relative to them, a temporary folder's path dropped (what follows it is a name in
    the client's own upload), and any other path in the system's temporary folder as its file name only."""
    detail = OBJECT_AT.sub(lambda m: f"<{m[1].rsplit('.', 1)[-1]}>", detail)
    for root in sorted((r for r in roots if len(r) > 1), key=len, reverse=True):
        detail = detail.replace(root.rstrip("/") + "/", "").replace(root, ".")
    detail = TEMPORARY.sub("", detail)
    detail = EXPORTING.sub("the export's temporary zip", detail)
    temp = re.escape(tempfile.gettempdir().rstrip("/") + "/")
    return re.sub(temp + r"[^\s'\"]*", lambda m: PurePosixPath(m[0]).name, detail)


def roots_of(request: Request | WebSocket) -> tuple[str, ...]:
    """The folders of this server that no message should name: its archive's."""
    state = getattr(request.app.state, "btfscan", None)
    return (state.archive.url,) if state is not None else ()


def error_body(
    status: int,
    detail: str,
    field: str | None = None,
    headers: Mapping[str, str] | None = None,
    roots: Sequence[str] = (),
) -> JSONResponse:
    if status == 401:  # every 401, whoever raised it, says how to authenticate
        headers = {**(headers or {}), **BEARER_CHALLENGE}
    detail = scrub(detail, roots)
    if len(detail) > MAX_DETAIL:
        detail = f"{detail[: MAX_DETAIL - 40]}... ({len(detail):,} characters in all)"
    if field is not None and len(field) > MAX_ECHO:  # a location built from the request's own keys
        field = f"{field[: MAX_ECHO - 3]}..."
    return JSONResponse({"detail": detail, "field": field}, status_code=status, headers=headers)


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def api_error(request: Request, e: ApiError) -> JSONResponse:
        return error_body(e.status, e.detail, e.field, e.headers, roots_of(request))

    @app.exception_handler(RequestValidationError)
    async def invalid(_: Request, e: RequestValidationError) -> JSONResponse:
        detail, where = validation_problem(e.errors())
        return error_body(422, detail, where)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, e: StarletteHTTPException) -> JSONResponse:
        headers = dict(e.headers or {})
        if e.status_code == 405:  # every method of the path, not only those of the first route that matched it
            headers["Allow"] = ", ".join(allowed_methods(request.app, request.scope))
        if e.status_code == 404 and e.detail == "Not Found":  # no route at all: say which address
            return error_body(404, f"no such address: {request.method} {request.url.path[:200]}", None, headers)
        return error_body(e.status_code, str(e.detail), getattr(e, "field", None), headers, roots_of(request))

    for kind, status in ERRORS.items():

        async def domain(request: Request, e: Exception, status: int = status) -> JSONResponse:
            headers = {"Retry-After": str(e.retry_after_s)} if isinstance(e, Busy) else None
            return error_body(status, str(e), getattr(e, "field", None), headers, roots_of(request))

        app.add_exception_handler(kind, domain)


def api_routes(app: FastAPI) -> Iterator[APIRoute]:
    """Every route of the API's routers (`create_app` keeps them in `app.state.routers`)."""
    for router in getattr(app.state, "routers", []):
        yield from (route for route in router.routes if isinstance(route, APIRoute))


def allowed_methods(app: FastAPI, scope: Scope) -> list[str]:
    methods: set[str] = set()
    for route in api_routes(app):
        if route.matches(scope)[0] is not Match.NONE:
            methods |= route.methods or set()
    return sorted(methods)


def internal_error(e: Exception) -> JSONResponse:
    return error_body(500, f"internal error ({type(e).__name__}); the server's log has the details")


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorOut, "description": text}
    for code, text in {
        400: "bad request",
        401: "no key, or a key that is not valid",
        403: "the key's role does not allow this",
        404: "no such object",
        409: "not possible in the object's current state",
        413: "the request body is larger than the server takes",
        422: "the request is invalid; `field` names what",
        503: "the rig reported a fault",
    }.items()
}
