"""The operator's page server: Starlette on uvicorn, in the service's event loop.

Routes (every one behind :class:`PageAuth` when it requires anything):

``GET /``
    the page (``static/index.html``; plain JavaScript modules, no build step, no
    internet: the map is drawn on a canvas in metres of the local plane).
``GET /static/...``
    the page's modules and style sheet.
``GET /events``
    server-sent events: the newest view document, then each new one as it is offered
    (``app/view.py``); ``retry: 1000`` makes the browser reconnect by itself within a
    second after a restart of the service. A page that falls ``queue_docs`` documents
    behind is dropped (:mod:`adapters.web.board`).
``GET /view``
    the newest view document (JSON; 503 before the first).
``GET /stats``
    the board's counters and the number of pages open.

The listening socket is bound by :meth:`PageServer.bind` before the service starts, so a
port in use is a configuration error, not a failure in flight. uvicorn's own signal
handling and logging set-up are switched off: the service owns both.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hmac
import logging
import socket
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles
from starlette.types import ASGIApp, Receive, Scope, Send

from gcs_tracker.errors import ConfigError
from gcs_tracker.service.adapters.web.board import BoardFullError, SnapshotBoard

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
COOKIE = "gcs_tracker_ui"
RETRY_MS = 1000  # the browser's reconnect delay after the stream ends


@dataclass(frozen=True)
class PageAuth:
    """What a request must carry: a bearer token, or the MQTT username and password.

    With neither set every request is served (the server then listens on loopback
    only; the configuration refuses anything else). A token may come as
    ``Authorization: Bearer TOKEN``, as ``?token=TOKEN`` (the page's address; the
    answer sets an HttpOnly, SameSite=Strict cookie so the page's own requests carry
    it) or as that cookie; the MQTT credentials as HTTP Basic. Compared in constant time.
    """

    token: str | None = None
    basic: tuple[str, str] | None = None  # (username, password)

    @property
    def required(self) -> bool:
        return self.token is not None or self.basic is not None

    def check(self, request: Request) -> tuple[bool, str | None]:
        """(allowed, the token given by ``?token=``: to be set as the cookie)."""
        if not self.required:
            return True, None
        header = request.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        if self.token is not None:
            for given in (
                value.strip() if scheme.lower() == "bearer" else None,
                request.cookies.get(COOKIE),
            ):
                if given is not None and hmac.compare_digest(given.encode(), self.token.encode()):
                    return True, None
            query = request.query_params.get("token")
            if query is not None and hmac.compare_digest(query.encode(), self.token.encode()):
                return True, query
        if self.basic is not None and scheme.lower() == "basic":
            try:
                user, _, password = base64.b64decode(value.strip()).decode().partition(":")
            except (ValueError, UnicodeDecodeError):
                return False, None
            want_user, want_password = self.basic
            ok_user = hmac.compare_digest(user.encode(), want_user.encode())
            ok_pass = hmac.compare_digest(password.encode(), want_password.encode())
            return ok_user and ok_pass, None
        return False, None


class _AuthMiddleware:
    """Refuses (401) a request without the credentials :class:`PageAuth` requires."""

    def __init__(self, app: ASGIApp, auth: PageAuth, on_refused: Callable[[], None]) -> None:
        self.app = app
        self.auth = auth
        self.on_refused = on_refused

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        allowed, set_cookie = self.auth.check(Request(scope))
        if not allowed:
            self.on_refused()
            challenge = "Bearer" if self.auth.token is not None else 'Basic realm="gcs-tracker"'
            refused = JSONResponse(
                {"error": "unauthorized", "detail": "this page needs the tracker's UI token"},
                status_code=401,
                headers={"WWW-Authenticate": challenge},
            )
            await refused(scope, receive, send)
            return
        if set_cookie is None:
            await self.app(scope, receive, send)
            return

        async def send_with_cookie(message: dict[str, object]) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))  # type: ignore[call-overload]
                cookie = f"{COOKIE}={set_cookie}; HttpOnly; SameSite=Strict; Path=/"
                headers.append((b"set-cookie", cookie.encode()))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_cookie)  # type: ignore[arg-type]


class PageServer:
    """The page's server over a :class:`SnapshotBoard`; a :class:`ports.ViewSink`.

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: any free port; :attr:`url` then says which).
    auth : PageAuth
    board : SnapshotBoard, optional
    shutdown_timeout_s : float
        How long open streams get to end when the service stops.
    """

    def __init__(
        self,
        host: str,
        port: int,
        auth: PageAuth,
        board: SnapshotBoard | None = None,
        shutdown_timeout_s: float = 1.0,
    ) -> None:
        self.host = host
        self.port = port
        self.auth = auth
        self.board = board if board is not None else SnapshotBoard()
        self.refused = 0  # requests refused for want of credentials
        self._sock: socket.socket | None = None
        self._shutdown_timeout_s = shutdown_timeout_s
        self.app = _AuthMiddleware(self._routes(), auth, self._count_refused)

    def _count_refused(self) -> None:
        self.refused += 1

    # ------------------------------------------------------------------ the port
    def offer(self, document: bytes) -> None:
        """The newest view document (never waits)."""
        self.board.offer(document)

    def bind(self) -> None:
        """Open the listening socket now; ConfigError if the address cannot be had."""
        if self._sock is not None:
            return
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            raise ConfigError(f"ui: cannot listen on {self.host}:{self.port}: {exc}") from None
        sock.listen(64)
        sock.setblocking(False)
        self._sock = sock
        self.port = int(sock.getsockname()[1])

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    async def serve(self) -> None:
        """Serve until cancelled; then end the open streams and close the socket."""
        self.bind()
        sock = self._sock
        if sock is None:  # bind() set it or raised
            raise ConfigError("ui: no listening socket")
        config = uvicorn.Config(
            self.app,
            log_config=None,
            lifespan="off",
            access_log=False,
            server_header=False,
            timeout_graceful_shutdown=max(1, round(self._shutdown_timeout_s)),
        )
        server = _QuietServer(config)
        log.info("ui at %s", self.url)
        try:
            await server.serve(sockets=[sock])
        finally:
            self.board.close()
            server.should_exit = True
            with contextlib.suppress(Exception):
                await asyncio.shield(_shutdown(server))
            sock.close()
            self._sock = None

    # ------------------------------------------------------------------ routes
    def _routes(self) -> Starlette:
        return Starlette(
            routes=[
                Route("/", self._index),
                Route("/events", self._events),
                Route("/view", self._view),
                Route("/stats", self._stats),
                Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
            ]
        )

    async def _index(self, request: Request) -> Response:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    async def _view(self, request: Request) -> Response:
        if self.board.latest is None:
            return JSONResponse({"error": "no snapshot yet"}, status_code=503)
        return Response(self.board.latest, media_type="application/json")

    async def _stats(self, request: Request) -> Response:
        c = self.board.counters
        return JSONResponse(
            {
                "pages_open": self.board.n_subscribers,
                "offered": c.offered,
                "subscribed": c.subscribed,
                "dropped_slow": c.dropped_slow,
                "refused_full": c.refused_full,
                "refused_auth": self.refused,
            }
        )

    async def _events(self, request: Request) -> Response:
        try:
            sub = self.board.subscribe()
        except BoardFullError as exc:
            return JSONResponse({"error": exc.code, "detail": str(exc)}, status_code=503)
        board = self.board

        async def stream() -> AsyncIterator[bytes]:
            try:
                yield f"retry: {RETRY_MS}\n\n".encode()
                while True:
                    doc = await sub.queue.get()
                    if doc is None:  # dropped (too slow) or the server is stopping
                        return
                    yield b"data: " + doc + b"\n\n"
            finally:
                board.unsubscribe(sub)

        headers = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
        return StreamingResponse(stream(), media_type="text/event-stream", headers=headers)


class _QuietServer(uvicorn.Server):
    """uvicorn without its signal handlers: SIGINT and SIGTERM are the service's."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def _shutdown(server: uvicorn.Server) -> None:
    if server.started:
        await server.shutdown()
