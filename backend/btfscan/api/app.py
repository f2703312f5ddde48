"""The server: `create_app(settings)` builds the FastAPI app; its lifespan checks the schema, registers the
configured rigs, reconciles the scans no rig's worker owns, starts the event hub and (embedded default) one
worker per rig.

Contract: the app refuses to start on an outdated schema (`SchemaOutdated` says which command fixes it);
every route is typed in the OpenAPI schema; errors reach clients as `{"detail", "field"}` JSON only.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import mimetypes
import re
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.openapi.utils import get_openapi
from fastapi.responses import FileResponse, HTMLResponse, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy import select
from sqlalchemy.orm import sessionmaker
from starlette.middleware.gzip import GZipMiddleware

import btfscan
from btfscan.api import (
    routes_evaluations,
    routes_jobs,
    routes_previews,
    routes_reconstructions,
    routes_scans,
    routes_transfer,
)
from btfscan.api.deps import (
    ERROR_RESPONSES,
    MAX_ID,
    OPEN_PATHS,
    SESSION_COOKIE,
    Admin,
    ApiError,
    Db,
    DbId,
    Principal,
    ServerState,
    State,
    api_routes,
    check,
    identify,
    install_error_handlers,
    presented_key,
    principal,
    query_key,
    roles,
)
from btfscan.api.guard import HSTS, Guard, StrictTransport
from btfscan.api.schemas import HealthOut, KeyIn, KeyOut, MeOut, NewKeyOut, build
from btfscan.api.settings import Settings
from btfscan.rig.config import build_rig, load_config
from btfscan.service.events import KEY_REVOKED, EventHub, publish
from btfscan.service.hosting import EmbeddedWorker, WorkerProcess
from btfscan.service.rigs import register_rig
from btfscan.service.worker import RigWorker
from btfscan.store.archive import Archive
from btfscan.store.db import check_schema, head_revision, make_engine
from btfscan.store.keys import allows, create_key, revoke
from btfscan.store.models import ApiKey, Role

log = logging.getLogger("btfscan.api")
FRONTEND = Path(__file__).resolve().parents[3] / "frontend" / "dist"


class EventsQuery(BaseModel):
    """The query of `WS /api/events` (besides `key`), checked after the socket is accepted."""

    model_config = ConfigDict(extra="ignore")
    job: list[Annotated[int, Field(ge=1, le=MAX_ID, strict=False)]] | None = Field(None, max_length=100)
    after: Annotated[int, Field(ge=0, le=MAX_ID)] | None = None
    auth: Literal["message"] | None = None


FIRST_MESSAGE_S = 10.0  # a WebSocket with auth=message that sends no key by then is closed
PACKED = ("image/png", "image/x-exr", "application/zip", "application/octet-stream", "text/event-stream")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = make_engine(settings.database_url)
        check_schema(engine)
        sessions = sessionmaker(engine, expire_on_commit=False)
        archive = Archive(settings.archive, settings.archive_cache)
        archive.check()  # the bucket and its credentials, before anything is taken
        specs = {spec.name: spec for spec in load_config(settings.config)}
        for spec in specs.values():
            register_rig(sessions, spec)
        if settings.reconcile:  # scans of no rig here; each rig's worker checks its own (it alone writes them)
            with sessions() as s:
                log.warning("archive %s: %s", archive.root, archive.reconcile(s, unowned=True))
        hub = EventHub(engine, settings.event_poll_s)
        await hub.start()
        workers: list[WorkerProcess | EmbeddedWorker] = []
        for spec in specs.values() if settings.workers else ():
            # the rig is opened by its worker, which tries again while it cannot be reached: one rig
            # unplugged does not keep the server (and the other rigs) from starting
            if settings.worker_threads:
                opened = functools.partial(build_rig, spec)
                workers.append(EmbeddedWorker(RigWorker(sessions, opened, archive, name=spec.name)))
            else:
                config = settings.config.resolve() if settings.config is not None else None
                workers.append(WorkerProcess(spec.name, settings.database_url, archive, config))
            workers[-1].start()
        state = ServerState(settings, engine, sessions, archive, specs, hub, [w.name for w in workers])
        app.state.btfscan = state
        try:
            yield
        finally:
            await hub.stop()
            await asyncio.to_thread(state.offload.close)
            await asyncio.gather(*(asyncio.to_thread(w.shutdown) for w in workers))
            engine.dispose()

    app = FastAPI(
        title="btfscan",
        version=btfscan.__version__,
        description="Adaptive BTF scanning: rigs, scan jobs, the archive and live events.",
        lifespan=lifespan,
        responses=ERROR_RESPONSES,
    )
    install_error_handlers(app)
    app.add_middleware(Guard, limits={"/api/scans/import": settings.max_upload_mb << 20})
    # JSON and pages compressed when the client takes it (a 272-sample scan's samples: 105 kB, 11 kB gzipped);
    # not what is compressed already (images, archives) or a stream (events would wait for a buffer)
    app.add_middleware(GZipMiddleware, minimum_size=1024, compresslevel=6, exclude_content_types=PACKED)
    app.add_middleware(StrictTransport, value=HSTS)  # outermost: the guard's own refusals carry it too
    routers = [
        routes_jobs.router,
        routes_scans.router,
        routes_previews.router,
        routes_transfer.router,
        routes_evaluations.router,
        routes_reconstructions.router,
        _core_router(),
    ]
    for router in routers:
        app.include_router(router)
    _mount_frontend(app, settings.static or FRONTEND)
    rigs = [spec.name for spec in load_config(settings.config)]
    app.state.routers = routers
    app.openapi = lambda: served_schema(app, rigs, settings.reading_is_open())  # type: ignore[method-assign]
    return app


def served_schema(app: FastAPI, rigs: list[str] | None, open_reading: bool) -> dict[str, Any]:
    """The OpenAPI schema as this server answers: with `rigs`, rig names are an enum of the configured ones;
    with `open_reading`, reads need no key; `/api/me` and `/api/health` never need one. Without `rigs` (the
    schema the dashboard's client is generated from) a rig name is any string."""
    if app.openapi_schema is not None:
        return app.openapi_schema
    schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    asked = {  # by the schema's path: without the converters (`{scan_id:id}` is `{scan_id}` there)
        (re.sub(r"\{(\w+):\w+\}", r"{\1}", route.path), method.lower()): roles(route.dependant)
        for route in api_routes(app)
        for method in route.methods or ()
    }
    readable = {operation for operation, those in asked.items() if Role.viewer in those}
    needs = {operation: max(those, key=list(Role).index) for operation, those in asked.items() if those}
    for path, operations in schema["paths"].items():
        for method, op in operations.items():
            if (path, method) in needs:
                op["x-role"] = needs[path, method].value  # who may call it (the docs' REST reference says so)
            security = op.get("security")
            if security and (path in OPEN_PATHS or (open_reading and (path, method) in readable)):
                op["security"] = [{}, *security]  # {}: no key needed
            for param in op.get("parameters", []):
                if rigs and param["name"] == "name" and path.startswith("/api/rigs/"):
                    param["schema"] = {"type": "string", "enum": rigs}
    if rigs:
        schema["components"]["schemas"]["JobIn"]["properties"]["rig"]["enum"] = rigs
    app.openapi_schema = schema
    return schema


def _me(state: ServerState, who: Principal) -> MeOut:
    role = who.role
    can = {
        "read": role is not None or state.settings.reading_is_open(),
        "submit": role is not None and allows(role, Role.operator),
        "control": role is not None and allows(role, Role.operator),
        "admin": role is not None and allows(role, Role.admin),
    }
    return MeOut(role=role, key_name=who.name, anonymous_read=state.settings.reading_is_open(), can=can)


def _core_router() -> APIRouter:
    router = APIRouter(prefix="/api")

    @router.get("/health", response_model=HealthOut, tags=["server"])
    async def health(state: State) -> HealthOut:
        """Answers even while every request thread is busy: its one query runs on a thread of its own pool."""

        def ping() -> None:
            with state.sessions() as session:
                session.execute(select(1))

        await asyncio.to_thread(ping)
        return HealthOut(
            status="ok",
            version=btfscan.__version__,
            schema_revision=head_revision(),
            database=state.engine.url.get_backend_name(),
            workers=state.workers,
        )

    @router.get("/me", response_model=MeOut, tags=["server"])
    def me(state: State, who: Annotated[Principal, Depends(principal)]) -> MeOut:
        return _me(state, who)

    @router.post("/session", response_model=MeOut, tags=["server"])
    def start_session(
        request: Request,
        response: Response,
        state: State,
        who: Annotated[Principal, Depends(principal)],
        presented: Annotated[str | None, Depends(presented_key)],
    ) -> MeOut:
        """A browser's session (any valid key, in a header): the key kept in a cookie that the browser sends with
        its reads under /api (images, downloads), so that no address carries it. HttpOnly (no script reads it),
        SameSite=Strict, Secure over HTTPS, ends with the browser; writes still need the key in a header."""
        if who.role is None or presented is None:
            raise ApiError(401, "a session needs a key (send it as `Authorization: Bearer KEY`)")
        secure = request.url.scheme == "https"  # behind a TLS proxy: uvicorn's --proxy-headers tells it
        response.set_cookie(SESSION_COOKIE, presented, path="/api", httponly=True, samesite="strict", secure=secure)
        return _me(state, who)

    @router.delete("/session", response_model=MeOut, tags=["server"])
    def end_session(response: Response, state: State) -> MeOut:
        """The browser's session ends: its cookie is cleared (no key needed); the answer is what the browser
        may do without it."""
        response.delete_cookie(SESSION_COOKIE, path="/api", httponly=True, samesite="strict")
        return _me(state, Principal(None, None))

    @router.get("/keys", response_model=list[KeyOut], tags=["keys"])
    def list_keys(_: Admin, session: Db) -> list[KeyOut]:
        return [_key_out(k) for k in session.scalars(select(ApiKey).order_by(ApiKey.id))]

    @router.post("/keys", response_model=NewKeyOut, status_code=201, tags=["keys"])
    def new_key(body: KeyIn, _: Admin, session: Db) -> NewKeyOut:
        row, key = create_key(session, body.name, body.role)
        return build(NewKeyOut, row, key=key)

    @router.delete("/keys/{key_id:id}", response_model=KeyOut, tags=["keys"])
    def revoke_key(key_id: DbId, _: Admin, session: Db) -> KeyOut:
        row = revoke(session, key_id)
        if row is None:
            raise ApiError(404, f"no key {key_id}")
        publish(session, KEY_REVOKED, {"key": key_id})  # its open WebSockets close (4401) in every process
        session.commit()
        return _key_out(row)

    @router.websocket("/events")
    async def events(ws: WebSocket) -> None:
        """Live events as JSON: `job` (state changes), `sample` (each stored sample with progress and ETA),
        `rig`, `retry`, `queue`. A client watching jobs (`job=`, repeatable, at most 100) first gets their
        stored events (or those after `after=`), then live ones; the first message is `hello` with the newest
        event id. The key: `key=` in the URL, or with `auth=message` as the client's first message (so it is
        in no URL, log or console). The socket is accepted first, then closed with a code and the reason:
        4400 for a query that is not valid, 4401 for no or a bad key (or one revoked while open), 4403 for
        the role."""
        await ws.accept()
        try:
            query = EventsQuery.model_validate(
                {name: ws.query_params.getlist(name) for name in ("job",) if name in ws.query_params}
                | {name: ws.query_params[name] for name in ("after", "auth") if name in ws.query_params}
            )
        except ValidationError as e:
            problem = e.errors()[0]
            where = ".".join(str(p) for p in problem["loc"]) or "query"
            await ws.close(code=4400, reason=f"{where}: {problem['msg']}"[:120])
            return
        state: ServerState = ws.app.state.btfscan
        key: str | None = None
        job, after = query.job, query.after
        try:
            if query.auth == "message":
                try:
                    first = await asyncio.wait_for(ws.receive_json(), timeout=FIRST_MESSAGE_S)
                    if not isinstance(first, dict) or "key" not in first:
                        raise ValueError("no key")
                    key = first["key"]
                    if key is not None and not isinstance(key, str):
                        raise ValueError("key is not a string")
                except WebSocketDisconnect:
                    return  # the client left before it said who it is
                except (TimeoutError, ValueError, KeyError, RuntimeError):
                    with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
                        await ws.close(code=4401, reason='the first message must be {"key": KEY} (or {"key": null})')
                    return
            else:
                key = query_key(ws.scope.get("query_string", b""))
            check(state, identify(state, key), Role.viewer)
        except ApiError as e:
            with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
                await ws.close(code=4401 if e.status == 401 else 4403, reason=e.detail[:120])
            return
        hub: EventHub = ws.app.state.btfscan.hub
        try:
            await ws.send_json({"kind": "hello", "id": hub.last_id, "jobs": job})
        except WebSocketDisconnect:
            return  # gone between saying who it is and the greeting (a page closed at once)
        stream = hub.subscribe(frozenset(job) if job else None, after)

        async def pump() -> None:
            async for message in stream:
                await ws.send_json(message)

        async def listen() -> None:  # notices a client that leaves while no event is due
            while (await ws.receive())["type"] != "websocket.disconnect":
                pass

        async def guard(key: str) -> None:  # a key revoked while its socket is open: closed at once
            while True:
                await hub.revocation()
                try:
                    await asyncio.to_thread(identify, state, key)
                except ApiError as e:
                    with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
                        await ws.close(code=4401, reason=e.detail[:120])
                    return

        tasks = {asyncio.create_task(pump()), asyncio.create_task(listen())}
        if key:
            tasks.add(asyncio.create_task(guard(key)))
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                error = None if t.cancelled() else t.exception()
                if error is not None and not isinstance(error, WebSocketDisconnect | RuntimeError):
                    raise error
        finally:
            for t in tasks:  # the stream closes with its task; nothing here waits on a client that left
                t.cancel()

    return router


def _inside(root: Path, page: str) -> Path | None:
    """The file `page` names inside `root`, if there is one; a name no file can have (a NUL, a part longer
    than the file system takes) is simply not there."""
    if "\x00" in page or len(page) > 1024 or any(len(part) > 255 for part in page.split("/")):
        return None
    try:
        target = (root / page).resolve()
        return target if target.is_relative_to(root) and target.is_file() else None
    except (OSError, ValueError):
        return None


def _key_out(row: ApiKey) -> KeyOut:
    return build(KeyOut, row)


IMMUTABLE = "public, max-age=31536000, immutable"  # a hashed asset: a new build has new names
REVALIDATE = "no-cache"  # index.html and unhashed files: asked again each load (a new build shows at once)


def accepted_encodings(header: str) -> set[str]:
    """The content codings an Accept-Encoding header allows (`q=0` refuses one)."""
    allowed = set()
    for part in header.split(","):
        name, _, params = part.strip().partition(";")
        q = params.strip()
        if name and not (q.startswith("q=") and _q(q[2:]) == 0.0):
            allowed.add(name.strip().lower())
    return allowed


def _q(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return 1.0


def static_file(request: Request, path: Path, cache: str) -> FileResponse:
    """`path`, or its brotli / gzip copy from the build when the browser takes it (made by the frontend's
    scripts/compress.mjs), with the cache policy `cache`."""
    media_type = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    headers = {"Cache-Control": cache, "Vary": "Accept-Encoding"}
    accepted = accepted_encodings(request.headers.get("accept-encoding", ""))
    for coding, suffix in (("br", ".br"), ("gzip", ".gz")):
        packed = path.with_name(path.name + suffix)
        if coding in accepted and packed.is_file():
            return FileResponse(packed, media_type=media_type, headers={**headers, "Content-Encoding": coding})
    return FileResponse(path, media_type=media_type, headers=headers)


def _mount_frontend(app: FastAPI, dist: Path) -> None:
    if (dist / "index.html").is_file():
        root = dist.resolve()
        assets = (dist / "assets").resolve()

        @app.get("/assets/{name:path}", include_in_schema=False)
        def asset(name: str, request: Request) -> FileResponse:
            """The build's hashed files: compressed when the browser takes it, cached for good."""
            target = _inside(assets, name)
            if target is None:
                raise ApiError(404, f"no asset /assets/{name[:200]}")
            return static_file(request, target, IMMUTABLE)

        @app.get("/{page:path}", include_in_schema=False)
        def spa(page: str, request: Request) -> FileResponse:
            """The dashboard (one page; its views are #/ routes) and the files of its build; nothing else."""
            if page in ("", "index.html"):
                return static_file(request, dist / "index.html", REVALIDATE)
            target = _inside(root, page)
            if target is None:
                where = "API route" if page.startswith("api/") else "page"
                raise ApiError(404, f"no {where} /{page[:200]}")
            return static_file(request, target, REVALIDATE)

        return

    @app.get("/", include_in_schema=False)
    def no_frontend() -> HTMLResponse:
        return HTMLResponse(
            "<!doctype html><title>btfscan</title><h1>btfscan server</h1>"
            "<p>The dashboard is not built (run <code>make setup</code>). "
            'The API is at <a href="/api/health">/api</a>; its documentation at <a href="/docs">/docs</a>.</p>'
        )
