"""The studio's token: who may open it at all once it listens beyond loopback.

Mechanism: a small authenticating front. viser 1.1.1 has no authentication and no hook on a
connection's request: its HTTP handler (the static client page) and its websocket handler are
closures built inside `WebsockServer._background_worker` and handed straight to
`websockets.serve`, and a new websocket gets the whole replayed GUI and scene as soon as it opens.
So with a token viser listens on 127.0.0.1 on a free port, and a `Gate` listens on the public
address: it reads each TCP connection's first HTTP request head (the page or the websocket
upgrade), checks the token there, and only then pipes bytes both ways to viser. A refused
browser gets a 403 page; no byte of it reaches viser, so it gets no panel and no scene. This
relies on nothing inside viser beyond "HTTP and websocket on one port" and survives its updates.

The token comes in the URL once (`/?token=...`), is answered with a redirect that sets an
HttpOnly, SameSite=Lax cookie and drops it from the address; later requests and the websocket
carry the cookie. A websocket whose Origin is another site is refused. Refusals are logged (the
`studio.auth` logger), never with the token in them. What it does not do: no TLS (the token and
everything after it travel in clear text), and anyone with a shell on the studio's machine can
reach viser's loopback port directly. See docs/studio.md, "Opening the studio to the network".
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import logging
import os
import re
import secrets
import socket
import threading
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qsl, urlencode, urlsplit

import viser

log = logging.getLogger("studio.auth")

TOKEN_ENV = "GSC_STUDIO_TOKEN"
TOKEN_PATTERN = re.compile(r"[A-Za-z0-9._~-]{16,}")  # safe in a URL query and in a cookie as it is
HEAD_LIMIT = 64 * 1024  # bytes of one request head
HEAD_TIMEOUT_S = 10.0
CHUNK = 256 * 1024


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_token(token: str) -> str:
    if not TOKEN_PATTERN.fullmatch(token):
        raise ValueError("the token must be at least 16 characters of A-Z a-z 0-9 . _ ~ -")
    return token


def choose_token(host: str, given: str | None = None, env=os.environ) -> str | None:
    """The token to require: `given` (--token), else $GSC_STUDIO_TOKEN, else a new one beyond loopback;
    None (no token, as before) on loopback with neither."""
    token = given or env.get(TOKEN_ENV) or None
    if token is not None:
        return check_token(token)
    return None if is_loopback(host) else secrets.token_urlsafe(24)


def cookie_name(port: int) -> str:
    """Cookies are shared by every port of a host: one name per studio port."""
    return f"gsc_studio_token_{port}"


# --- the rule, on a parsed request head ------------------------------------------------------------


@dataclass(frozen=True)
class Request:
    method: str
    target: str  # path and query, as sent
    headers: dict[str, str]  # lower-case names; repeated headers joined with ", " (Cookie with "; ")

    @property
    def path(self) -> str:
        return urlsplit(self.target).path or "/"

    @property
    def websocket(self) -> bool:
        return self.headers.get("upgrade", "").lower() == "websocket"


def parse_head(head: bytes) -> Request:
    """An HTTP/1.1 request head (up to and including the blank line); ValueError if it is not one."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or not parts[2].startswith("HTTP/"):
        raise ValueError("not an HTTP request")
    headers: dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep:
            raise ValueError("a malformed header line")
        name, value = name.strip().lower(), value.strip()
        joiner = "; " if name == "cookie" else ", "
        headers[name] = f"{headers[name]}{joiner}{value}" if name in headers else value
    return Request(parts[0], parts[1], headers)


@dataclass(frozen=True)
class Decision:
    allow: bool
    reason: str = ""  # why refused, for the log
    redirect: str | None = None  # let in by the URL's token: go here (the token dropped) with the cookie set


def _same(a: str, b: str) -> bool:
    return hmac.compare_digest(a.encode(), b.encode())


def decide(token: str, cookie: str, request: Request) -> Decision:
    """Let a request through, send it on with the cookie, or refuse it (and say why)."""
    origin = request.headers.get("origin")
    if request.websocket and origin and urlsplit(origin).netloc.lower() != request.headers.get("host", "").lower():
        return Decision(False, f"a websocket from another site ({origin})")
    query = parse_qsl(urlsplit(request.target).query, keep_blank_values=True)
    given = [v for k, v in query if k == "token"]
    if given:
        if not _same(given[-1], token):
            return Decision(False, "a wrong token in the URL")
        if request.websocket:
            return Decision(True)
        rest = urlencode([(k, v) for k, v in query if k != "token"])
        return Decision(True, redirect=request.path + (f"?{rest}" if rest else ""))
    try:
        jar = SimpleCookie(request.headers.get("cookie", ""))
    except CookieError:
        jar = SimpleCookie()
    if cookie not in jar:
        return Decision(False, "no token")
    if not _same(jar[cookie].value, token):
        return Decision(False, "a wrong token in the cookie")
    return Decision(True)


REFUSED_PAGE = (
    b"<!doctype html><html><head><meta charset='utf-8'><title>GSC Studio: token needed</title></head><body>"
    b"<p><b>GSC Studio</b> needs its token here. Open the address <code>gsc-studio</code> printed when it started "
    b"(it ends in <code>?token=...</code>), or ask whoever started it.</p></body></html>"
)


def _response(status: str, headers: dict[str, str], body: bytes = b"") -> bytes:
    lines = [f"HTTP/1.1 {status}", *(f"{k}: {v}" for k, v in headers.items()),
             f"Content-Length: {len(body)}", "Connection: close", "Cache-Control: no-store", "", ""]
    return "\r\n".join(lines).encode("latin-1") + body


# --- the front ---------------------------------------------------------------------------------


class Gate:
    """Listens on the public (host, port); forwards each connection whose first request carries the
    token to viser at `upstream` on loopback, refuses the rest. Runs its own event loop thread."""

    def __init__(self, token: str, host: str, port: int, upstream: tuple[str, int]):
        self.token, self.host, self.requested_port, self.upstream = check_token(token), host, port, upstream
        self.port = port
        self.refused = 0  # requests refused so far
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._tasks: set[asyncio.Task] = set()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    @property
    def cookie(self) -> str:
        return cookie_name(self.port)

    def start(self) -> "Gate":
        ready = threading.Event()
        self._thread = threading.Thread(target=self._main, args=(ready,), name="gsc-studio-gate", daemon=True)
        self._thread.start()
        ready.wait()
        if self._error is not None:
            raise self._error
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(10.0)
            self._loop = None

    def _main(self, ready: threading.Event) -> None:
        loop = self._loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._serve(ready))
        except BaseException as e:  # a port that cannot be bound: start() raises it
            self._error = e
        finally:
            ready.set()
            loop.close()

    async def _serve(self, ready: threading.Event) -> None:
        self._stop = asyncio.Event()
        tries = 1 if self.requested_port == 0 else 100  # like viser: a busy port, try the next
        for k in range(tries):
            try:
                server = await asyncio.start_server(self._accept, self.host, self.requested_port + k, limit=HEAD_LIMIT)
                break
            except OSError:
                if k == tries - 1:
                    raise
        self.port = server.sockets[0].getsockname()[1]
        ready.set()
        async with server:
            await self._stop.wait()
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self._tasks.add(task)
        try:
            await self._handle(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._tasks.discard(task)
            writer.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        peer = peer[0] if isinstance(peer, tuple) else str(peer)
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), HEAD_TIMEOUT_S)
            request = parse_head(head)
        except asyncio.IncompleteReadError as e:
            if e.partial:  # (nothing at all: a browser's speculative connection, closed unused)
                self._refuse_unread(peer, "it ended inside the request")
            return
        except asyncio.TimeoutError:
            log.info("closed a connection from %s that sent no request in %.0f s", peer, HEAD_TIMEOUT_S)
            return
        except asyncio.LimitOverrunError:
            self._refuse_unread(peer, "a request head over 64 KiB")
            return
        except ValueError as e:
            self._refuse_unread(peer, str(e))
            return
        decision = decide(self.token, self.cookie, request)
        if not decision.allow:
            self.refused += 1
            kind = "websocket" if request.websocket else request.method
            log.warning("refused %s %s from %s: %s", kind, request.path, peer, decision.reason)
            writer.write(_response("403 Forbidden", {"Content-Type": "text/html; charset=utf-8"}, REFUSED_PAGE))
            await writer.drain()
            return
        if decision.redirect is not None:
            log.info("let in %s by the token in its URL (cookie set)", peer)
            cookie = f"{self.cookie}={self.token}; Path=/; HttpOnly; SameSite=Lax"
            writer.write(_response("303 See Other", {"Location": decision.redirect, "Set-Cookie": cookie}))
            await writer.drain()
            return
        up_reader, up_writer = await asyncio.open_connection(*self.upstream, limit=CHUNK)
        up_writer.write(head)
        to_viser = asyncio.create_task(_pump(reader, up_writer, half_close=True))
        try:
            await _pump(up_reader, writer)  # until viser closes (it does once the browser's side has ended)
        finally:
            to_viser.cancel()
            await asyncio.gather(to_viser, return_exceptions=True)
            up_writer.close()


    def _refuse_unread(self, peer: str, why: str) -> None:
        self.refused += 1
        log.warning("refused a connection from %s: no readable HTTP request (%s)", peer, why)


async def _pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter, half_close: bool = False) -> None:
    """Copy until `src` ends. `half_close` (browser to viser): pass the end on, or close viser's side
    if the browser vanished, so viser closes the connection and the copy back ends too."""
    try:
        while chunk := await src.read(CHUNK):
            dst.write(chunk)
            await dst.drain()
    except ConnectionError:
        if half_close:
            dst.close()
        return
    if half_close and dst.can_write_eof():
        with contextlib.suppress(OSError, RuntimeError):
            dst.write_eof()


# --- the studio's server, with or without the gate -----------------------------------------------


@dataclass
class Served:
    """viser's server and, with a token, the gate in front of it."""

    server: viser.ViserServer
    host: str
    port: int  # where browsers connect
    token: str | None = None
    gate: Gate | None = None

    @property
    def url(self) -> str:
        shown = socket.gethostname() if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{shown}:{self.port}" + (f"/?token={self.token}" if self.token else "")

    def stop(self) -> None:
        if self.gate is not None:
            self.gate.stop()
        self.server.stop()


def open_server(host: str, port: int, token: str | None, verbose: bool = False) -> Served:
    """viser on (host, port) as before when `token` is None; else viser on a free loopback port behind a
    `Gate` on (host, port). Either way viser's share-URL requests are switched off: a public share URL
    would open the studio to the internet, around the gate and around loopback alike."""
    if token is None:
        server = viser.ViserServer(host=host, port=port, verbose=verbose)
        _no_share_url(server)
        return Served(server, host, server.get_port())
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=verbose)
    try:
        _no_share_url(server)
        gate = Gate(token, host, port, ("127.0.0.1", server.get_port())).start()
    except BaseException:
        server.stop()
        raise
    return Served(server, host, gate.port, token, gate)


def _no_share_url(server: viser.ViserServer) -> None:
    """Any connected browser may ask viser for a public share URL (share.viser.studio), which would
    tunnel to viser's own port around the gate: drop that request's handler (viser has no public switch)."""
    from viser import _messages

    with contextlib.suppress(AttributeError, AssertionError):
        server._websock_server.unregister_handler(_messages.ShareUrlRequest)
