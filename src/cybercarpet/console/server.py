"""The console's web server: Starlette + a WebSocket, in its own process beside the loop.

Why a process: the page is served, encoded and pushed by Python code; in the loop's process
that code would take the interpreter lock from the 250-1000 Hz cycle.  Here the loop only
sends one UDP datagram every 40 ms (:class:`~cybercarpet.console.state.ConsolePublisher`) and
this process does the rest.

Live mode (``cybercarpet run --console``)
    frames arrive on a UDP socket on 127.0.0.1 (:attr:`ConsoleServer.state_port`, from
    loopback senders only); the newest is pushed to every page over ``/ws`` at
    :data:`PUSH_HZ`; a page that connects late gets the last :data:`HISTORY_S` of frames and
    the virtual path so far.  The page's commands come back over the same WebSocket and go to
    the loop over its operator channel (:mod:`cybercarpet.live.operator`), signed with the
    operator key for ``arm`` and ``start`` -- which this process accepts only with the token
    (the operator key, given once in the link ``/?token=...``; compared in constant time).
    ``stop`` and ``estop`` never need it.
Replay mode (``cybercarpet view``)
    the frames of a run are served once (``/api/replay``); the page plays them with a time
    scrubber; there are no commands.

Who may connect: the socket binds to loopback unless a wider address is asked for, and then
only clients in the allowed networks are served (the rule of the tracker sockets,
:func:`cybercarpet.live.tracker.base.check_allowed_senders`).  On loopback the ``Host``
header must name loopback (no DNS rebinding), and a WebSocket whose ``Origin`` is not this
server is refused (no other site's page can drive it from the operator's browser).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import os
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

__all__ = ["PUSH_HZ", "ConsoleServer", "ConsoleSettings", "main"]

#: Frames pushed to a page per second (the issue asks for at least 20).
PUSH_HZ = 25.0
#: Seconds of frames a page that connects late receives.
HISTORY_S = 60.0
#: Virtual-path points kept for a late page (one per 0.2 s of run: over 2 h).
MAX_PATH_POINTS = 40_000
#: Commands the page may send.
PAGE_COMMANDS = ("arm", "start", "stop", "estop")
_SIGNED = frozenset({"arm", "start"})
_LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "[::1]"})


@dataclass(frozen=True)
class ConsoleSettings:
    """What a console server serves and to whom.

    host / port: where the page is served (port 0: a free one).
    allowed: networks clients may connect from (None: loopback only, which needs a loopback
        ``host``; see the module doc).
    operator_port: the loop's operator port (live mode; None in replay mode).
    token: the operator key (arm/start need it); None: arm/start are always refused.
    replay: the frames of a replay (None: live mode), with ``title`` for the page.
    """

    host: str = "127.0.0.1"
    port: int = 0
    allowed: tuple[str, ...] | None = None
    operator_port: int | None = None
    token: bytes | None = field(default=None, repr=False)
    replay: list[dict[str, Any]] | None = field(default=None, repr=False)
    title: str = "cybercarpet"

    def __post_init__(self) -> None:
        from cybercarpet.live.tracker.base import check_allowed_senders, validate_port

        validate_port("console port", self.port, allow_zero=True)
        if self.operator_port is not None:
            validate_port("operator port", self.operator_port, allow_zero=False)
        allowed = check_allowed_senders("console allowed clients", self.allowed, self.host)
        object.__setattr__(self, "allowed", allowed)
        if (self.replay is None) == (self.operator_port is None):
            raise ValueError("a console serves either a live loop (operator_port) or a replay")

    @property
    def loopback(self) -> bool:
        return _is_loopback(self.host)


def _is_loopback(host: str) -> bool:
    if host in _LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ConsoleServer:
    """One console: the Starlette app, its sockets and, in live mode, the state receiver.

    :meth:`bind` opens the sockets (so their ports are known before serving), :meth:`serve`
    runs until :meth:`stop` (or SIGINT/SIGTERM, which uvicorn handles).
    """

    def __init__(self, settings: ConsoleSettings) -> None:
        import ipaddress as _ip

        self.settings = settings
        nets = settings.allowed or ("127.0.0.0/8",)
        self._networks = tuple(_ip.ip_network(n, strict=False) for n in nets)
        self._frames: deque[dict[str, Any]] = deque(maxlen=int(HISTORY_S * 25) + 1)
        self._path: list[tuple[float, float]] = []
        self._path_t = -1e9
        self._latest: dict[str, Any] | None = None
        self._seq = 0
        self.stats = {"frames": 0, "bad_frames": 0, "foreign_frames": 0, "commands": 0,
                      "refused": 0}
        self.http_socket: socket.socket | None = None
        self.state_socket: socket.socket | None = None
        self._server: Any = None
        self.app = self._make_app()

    # ------------------------------------------------------------------ sockets
    def bind(self) -> None:
        s = self.settings
        family = socket.AF_INET6 if ":" in s.host else socket.AF_INET
        http = socket.socket(family, socket.SOCK_STREAM)
        http.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        http.bind((s.host, s.port))
        http.listen(64)
        http.setblocking(False)
        self.http_socket = http
        if s.replay is None:
            udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            udp.bind(("127.0.0.1", 0))
            udp.setblocking(False)
            self.state_socket = udp

    @property
    def port(self) -> int:
        assert self.http_socket is not None
        return int(self.http_socket.getsockname()[1])

    @property
    def state_port(self) -> int:
        assert self.state_socket is not None
        return int(self.state_socket.getsockname()[1])

    def url(self, token: str | None = None) -> str:
        host = self.settings.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
        if ":" in shown:
            shown = f"[{shown}]"
        return f"http://{shown}:{self.port}/" + (f"?token={token}" if token else "")

    # ------------------------------------------------------------------ serving
    def serve(self) -> None:
        """Run the server until stopped (blocking)."""
        import uvicorn

        if self.http_socket is None:
            self.bind()
        config = uvicorn.Config(self.app, log_level="warning", lifespan="off",
                                ws_max_size=1 << 16, access_log=False,
                                timeout_graceful_shutdown=2)
        self._server = uvicorn.Server(config)
        assert self.http_socket is not None
        asyncio.run(self._serve(self._server, self.http_socket))

    async def _serve(self, server: Any, sock: socket.socket) -> None:
        receiver = None
        if self.state_socket is not None:
            receiver = asyncio.create_task(self._receive_frames(self.state_socket))
        try:
            await server.serve(sockets=[sock])
        finally:
            if receiver is not None:
                receiver.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await receiver

    def stop(self) -> None:
        """Ask the server to end (thread-safe)."""
        if self._server is not None:
            self._server.should_exit = True

    async def _receive_frames(self, sock: socket.socket) -> None:
        loop = asyncio.get_running_loop()
        while True:
            data, addr = await loop.sock_recvfrom(sock, 65536)
            if not _is_loopback(addr[0]):
                self.stats["foreign_frames"] += 1
                continue
            try:
                frame = json.loads(data)
                if not isinstance(frame, dict) or frame.get("type") != "cybercarpet.console":
                    raise ValueError
            except ValueError:
                self.stats["bad_frames"] += 1
                continue
            self._add_frame(frame)

    def _add_frame(self, frame: dict[str, Any]) -> None:
        self.stats["frames"] += 1
        self._frames.append(frame)
        self._latest = frame
        self._seq += 1
        t, vx, vy = frame.get("t"), frame.get("vx"), frame.get("vy")
        if (isinstance(t, int | float) and isinstance(vx, int | float)
                and isinstance(vy, int | float) and t - self._path_t >= 0.2
                and len(self._path) < MAX_PATH_POINTS):
            self._path_t = t
            self._path.append((vx, vy))

    # ------------------------------------------------------------------ the app
    def _client_allowed(self, host: str | None) -> bool:
        if host is None:
            return False
        try:
            addr = ipaddress.ip_address(host)
        except ValueError:
            return False
        if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
            addr = addr.ipv4_mapped
        if addr.is_loopback and self.settings.loopback:
            return True
        return any(addr.version == n.version and addr in n for n in self._networks)

    def _host_ok(self, host_header: str | None) -> bool:
        """On loopback the Host header must name loopback (DNS-rebinding guard)."""
        if not self.settings.loopback:
            return True
        if not host_header:
            return False
        name = urlsplit(f"//{host_header}").hostname or ""
        return name in _LOOPBACK_NAMES or _is_loopback(name)

    def _make_app(self) -> Any:
        from starlette.applications import Starlette
        from starlette.responses import JSONResponse, PlainTextResponse, Response
        from starlette.routing import Mount, Route, WebSocketRoute
        from starlette.staticfiles import StaticFiles

        static = resources.files("cybercarpet.console") / "static"
        index_html = (static / "index.html").read_text(encoding="utf-8")
        srv = self

        class Guard:
            """Refuses clients outside the allowed networks and foreign Host headers."""

            def __init__(self, app: Any) -> None:
                self.app = app

            async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
                if scope["type"] in ("http", "websocket"):
                    client = scope.get("client")
                    headers = dict(scope.get("headers") or [])
                    host = headers.get(b"host", b"").decode("latin-1")
                    if not srv._client_allowed(client[0] if client else None) or (
                            not srv._host_ok(host)):
                        if scope["type"] == "http":
                            await PlainTextResponse("forbidden", 403)(scope, receive, send)
                        else:
                            await send({"type": "websocket.close", "code": 1008})
                        return
                await self.app(scope, receive, send)

        async def index(request: Any) -> Response:
            mode = "replay" if srv.settings.replay is not None else "live"
            page = index_html.replace("{{MODE}}", mode).replace(
                "{{TITLE}}", _html_escape(srv.settings.title))
            return Response(page, media_type="text/html",
                            headers={"Cache-Control": "no-store",
                                     "Referrer-Policy": "no-referrer",
                                     "X-Frame-Options": "DENY"})

        async def replay(request: Any) -> Response:
            if srv.settings.replay is None:
                return JSONResponse({"error": "not a replay"}, 404)
            return JSONResponse({"title": srv.settings.title, "frames": srv.settings.replay})

        async def ws(websocket: Any) -> None:
            origin = websocket.headers.get("origin")
            host = websocket.headers.get("host")
            if origin is not None and urlsplit(origin).netloc != host:
                await websocket.close(code=1008)
                return
            await websocket.accept()
            await srv._session(websocket)

        async def no_icon(request: Any) -> Response:
            return Response(status_code=204)

        routes = [
            Route("/", index),
            Route("/favicon.ico", no_icon),
            Route("/api/replay", replay),
            WebSocketRoute("/ws", ws),
            Mount("/static", app=StaticFiles(directory=str(static)), name="static"),
        ]
        app = Starlette(routes=routes)
        return Guard(app)

    async def _session(self, websocket: Any) -> None:
        """One page: history first, then the newest frame at PUSH_HZ; commands in between."""
        from starlette.websockets import WebSocketDisconnect

        live = self.settings.replay is None
        try:
            await websocket.send_text(json.dumps({
                "kind": "hello", "mode": "live" if live else "replay",
                "history": list(self._frames), "path": self._path}))
        except (WebSocketDisconnect, RuntimeError, OSError):
            return

        async def pusher() -> None:
            seen = self._seq
            period = 1.0 / PUSH_HZ
            while True:
                await asyncio.sleep(period)
                if self._seq != seen and self._latest is not None:
                    seen = self._seq
                    await websocket.send_text(json.dumps({"kind": "frame",
                                                          "frame": self._latest}))

        task = asyncio.create_task(pusher()) if live else None
        try:
            while True:
                text = await websocket.receive_text()
                reply = await self._command(text)
                await websocket.send_text(json.dumps({"kind": "reply", **reply}))
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass
        finally:
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await task

    async def _command(self, text: str) -> dict[str, Any]:
        """One command of the page: ``{"cmd": NAME, "token": ..., "click_ms": ...}``."""
        try:
            msg = json.loads(text)
            name = str(msg.get("cmd", ""))
        except (ValueError, AttributeError):
            return {"cmd": "", "ok": False, "text": "error: not a command"}
        out: dict[str, Any] = {"cmd": name, "click_ms": msg.get("click_ms")}
        s = self.settings
        if name not in PAGE_COMMANDS:
            return {**out, "ok": False, "text": f"error: unknown command {name[:20]!r}"}
        if s.operator_port is None:
            return {**out, "ok": False, "text": "refused: a replay sends no commands"}
        key: bytes | None = None
        if name in _SIGNED:
            token = msg.get("token")
            given = token.encode("utf-8", "replace") if isinstance(token, str) else b""
            # constant time: the comparison takes as long whatever the first wrong byte
            if s.token is None or not hmac.compare_digest(given, s.token):
                self.stats["refused"] += 1
                return {**out, "ok": False,
                        "text": f"refused {name}: the console needs the operator key -- open "
                                f"the link with ?token=... that 'cybercarpet run' printed"}
            key = s.token
        self.stats["commands"] += 1
        answer = await asyncio.to_thread(_send_command, s.operator_port, name, key)
        return {**out, "ok": answer.startswith("ok "), "text": answer}


def _send_command(port: int, name: str, key: bytes | None) -> str:
    """The command to the loop's operator socket, as ``cybercarpet operator`` sends it; the
    loop's answer, or what failed.  An unanswered ``stop``/``estop`` is sent once more (they
    are idempotent and a datagram may be lost on a loaded machine); a signed command is not
    (a second one would carry a new counter and could act twice)."""
    from cybercarpet.live.operator import send_operator_command

    tries = 2 if key is None else 1
    for _ in range(tries):
        try:
            return send_operator_command(port, name, timeout_s=0.5, key=key)
        except TimeoutError:
            continue
        except OSError as e:
            return f"error: {getattr(e, 'strerror', None) or e}"
    return f"error: no answer from the loop on 127.0.0.1:{port}"


def _html_escape(text: str) -> str:
    return (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


# ---------------------------------------------------------------------------- the process
def _watch_stdin(server: ConsoleServer) -> None:
    """End the server when stdin closes: the loop's process holds the other end, so this
    process ends with it even if that one was killed."""
    try:
        while sys.stdin.buffer.read(1024):
            pass
    except (OSError, ValueError):
        pass
    server.stop()
    time.sleep(5.0)  # the graceful shutdown takes at most 2 s; past 5 s, end regardless
    os._exit(0)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m cybercarpet.console``: the live console beside a loop (started by
    ``cybercarpet run --console``).  The operator key comes from the environment
    (:data:`~cybercarpet.live.operator.KEY_ENV`).  Prints one line on stdout once its sockets
    are bound: ``console ready state_port=N port=M``, then serves until stdin closes or a
    SIGTERM."""
    import argparse

    from cybercarpet.live.operator import KEY_ENV

    p = argparse.ArgumentParser(prog="python -m cybercarpet.console")
    p.add_argument("--operator-port", type=int, required=True)
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--bind", default="127.0.0.1")
    p.add_argument("--allow", action="append", default=None)
    args = p.parse_args(argv)
    try:  # the console yields the processor to the loop beside it (best effort)
        os.nice(10)
    except (AttributeError, OSError):
        pass
    key = os.environ.get(KEY_ENV)
    try:
        settings = ConsoleSettings(host=args.bind, port=args.port,
                                   allowed=tuple(args.allow) if args.allow else None,
                                   operator_port=args.operator_port,
                                   token=key.strip().encode("utf-8") if key else None,
                                   title="cybercarpet run")
        server = ConsoleServer(settings)
        server.bind()
    except (ValueError, OSError) as e:
        print(f"console error: {getattr(e, 'strerror', None) or e}", flush=True)
        return 2
    print(f"console ready state_port={server.state_port} port={server.port}", flush=True)
    threading.Thread(target=_watch_stdin, args=(server,), daemon=True,
                     name="console-stdin").start()
    try:
        server.serve()
    except KeyboardInterrupt:
        pass
    return 0
