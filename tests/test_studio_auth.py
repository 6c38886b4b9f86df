"""The studio's token (studio.auth): who needs one, the rule on a request head, and the gate in front of
a real viser server on loopback, refusing the page and the websocket without the token."""

import http.cookiejar
import logging
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from studio import auth

TOKEN = "t0ken-for-the-tests-0123456789"
PROTOCOL = [f"viser-v{viser.__version__}"]


def head(target="/", **headers) -> auth.Request:
    lines = [f"GET {target} HTTP/1.1", "Host: 127.0.0.1:8080", *(f"{k.replace('_', '-')}: {v}" for k, v in headers.items())]
    return auth.parse_head(("\r\n".join(lines) + "\r\n\r\n").encode())


def test_a_token_is_required_beyond_loopback_and_when_given():
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.5"):
        assert auth.choose_token(host, None, env={}) is None  # as before
    made = {auth.choose_token(host, None, env={}) for host in ("0.0.0.0", "192.168.1.20", "::", "lab-pc")}
    assert len(made) == 4 and all(len(t) >= 32 for t in made)
    assert auth.choose_token("127.0.0.1", TOKEN, env={}) == TOKEN
    assert auth.choose_token("0.0.0.0", None, env={auth.TOKEN_ENV: TOKEN}) == TOKEN
    assert auth.choose_token("0.0.0.0", TOKEN, env={auth.TOKEN_ENV: "another-token-0123456789"}) == TOKEN
    for bad in ("short", "has a space in it, ok?", "semi;colon-0123456789"):
        with pytest.raises(ValueError, match="at least 16 characters"):
            auth.choose_token("0.0.0.0", bad, env={})
    served = auth.Served(server=None, host="0.0.0.0", port=8080, token=TOKEN)
    assert served.url.endswith(f":8080/?token={TOKEN}") and "0.0.0.0" not in served.url


def test_the_rule_on_request_heads():
    c = auth.cookie_name(8080)
    refused = lambda r: auth.decide(TOKEN, c, r).reason  # noqa: E731
    assert refused(head("/")) == "no token"
    assert refused(head(f"/?token={TOKEN}x")) == "a wrong token in the URL"
    assert refused(head("/", Cookie=f"{c}=nope")) == "a wrong token in the cookie"
    assert refused(head("/", Cookie=f"{auth.cookie_name(8081)}={TOKEN}")) == "no token"  # another studio's cookie
    d = auth.decide(TOKEN, c, head(f"/?a=1&token={TOKEN}&b=2"))
    assert d.allow and d.redirect == "/?a=1&b=2"  # the token leaves the address, the rest stays
    assert auth.decide(TOKEN, c, head(f"/?token={TOKEN}")).redirect == "/"
    ok = auth.decide(TOKEN, c, head("/", Cookie=f"other=1; {c}={TOKEN}"))
    assert ok.allow and ok.redirect is None
    ws = {"Upgrade": "websocket", "Connection": "Upgrade"}
    assert auth.decide(TOKEN, c, head(f"/?token={TOKEN}", **ws)) == auth.Decision(True)
    assert auth.decide(TOKEN, c, head("/", Cookie=f"{c}={TOKEN}", Origin="http://127.0.0.1:8080", **ws)).allow
    assert refused(head("/", Cookie=f"{c}={TOKEN}", Origin="http://evil.example", **ws)).startswith("a websocket from another site")
    assert refused(head("/", Cookie="=;;\"garbage", **ws)) == "no token"
    with pytest.raises(ValueError):
        auth.parse_head(b"\x16\x03\x01 not http\r\n\r\n")


@pytest.fixture
def gated():
    served = auth.open_server("127.0.0.1", 0, TOKEN)
    yield served
    served.stop()


def test_the_gate_refuses_page_and_websocket_without_the_token_and_logs_it(gated, caplog):
    caplog.set_level(logging.INFO, logger="studio.auth")
    base = f"http://127.0.0.1:{gated.port}"
    assert gated.port != gated.server.get_port()  # viser itself listens elsewhere, on loopback
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(base + "/", timeout=10)
    assert e.value.code == 403 and b"needs its token" in e.value.read()
    with pytest.raises(InvalidStatus, match="403"):
        connect(f"ws://127.0.0.1:{gated.port}/", subprotocols=PROTOCOL, open_timeout=10)
    with pytest.raises(InvalidStatus, match="403"):
        connect(f"ws://127.0.0.1:{gated.port}/", subprotocols=PROTOCOL, open_timeout=10,
                additional_headers={"Cookie": f"{auth.cookie_name(gated.port)}=wrong-token-0123456789"})
    with pytest.raises(InvalidStatus, match="403"):  # the right cookie, from a page of another site
        connect(f"ws://127.0.0.1:{gated.port}/", subprotocols=PROTOCOL, open_timeout=10, origin="http://evil.example",
                additional_headers={"Cookie": f"{auth.cookie_name(gated.port)}={TOKEN}"})
    with socket.create_connection(("127.0.0.1", gated.port), timeout=10):
        pass  # a connection that sends nothing (a browser's speculative one) is no refusal
    with socket.create_connection(("127.0.0.1", gated.port), timeout=10) as raw:
        raw.sendall(b"\x16\x03\x01 a TLS hello, say\r\n\r\n")
        assert raw.recv(100) == b""  # closed unanswered
    refusals = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert refusals == [
        "refused GET / from 127.0.0.1: no token",
        "refused websocket / from 127.0.0.1: no token",
        "refused websocket / from 127.0.0.1: a wrong token in the cookie",
        "refused websocket / from 127.0.0.1: a websocket from another site (http://evil.example)",
        "refused a connection from 127.0.0.1: no readable HTTP request (not an HTTP request)",
    ]
    assert gated.gate.refused == 5 and not any(TOKEN in m for m in caplog.messages)  # the token is never logged


def test_with_the_token_the_page_sets_a_cookie_and_the_websocket_gets_the_studio(gated):
    jar = http.cookiejar.CookieJar()
    browser = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
    page = browser.open(gated.url, timeout=30)
    assert page.url == f"http://127.0.0.1:{gated.port}/" and page.read().lstrip().lower().startswith(b"<!doctype html>")
    (cookie,) = jar
    assert cookie.name == auth.cookie_name(gated.port) and cookie.value == TOKEN and cookie.has_nonstandard_attr("HttpOnly")
    gated.server.gui.add_markdown("behind the gate")
    with connect(f"ws://127.0.0.1:{gated.port}/", subprotocols=PROTOCOL, open_timeout=10,
                 additional_headers={"Cookie": f"{cookie.name}={cookie.value}"}) as ws:
        replay, deadline = b"", time.monotonic() + 20
        while b"behind the gate" not in replay and time.monotonic() < deadline:
            replay += unpacked(ws.recv(timeout=20))
    assert b"behind the gate" in replay  # the GUI replayed to a browser that came with the token


def unpacked(frame: bytes) -> bytes:
    """The msgpack of one viser websocket frame ([8 bytes size][8 bytes compressed size][zstd]...)."""
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(frame[16:16 + packed], max_output_size=size)


def test_share_urls_are_switched_off_behind_the_gate_and_on_loopback(gated):
    """A share URL would tunnel to viser's own port, around the gate, or open a loopback studio to the internet."""
    from viser import _messages

    assert _messages.ShareUrlRequest not in gated.server._websock_server._incoming_handlers
    plain = auth.open_server("127.0.0.1", 0, None)
    try:
        assert _messages.ShareUrlRequest not in plain.server._websock_server._incoming_handlers
    finally:
        plain.stop()


def test_gsc_studio_prints_the_address_with_its_token_and_logs_refusals():
    command = [shutil.which("gsc-studio")] if shutil.which("gsc-studio") else [sys.executable, "-m", "studio.app"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", auth.TOKEN_ENV: TOKEN}
    proc = subprocess.Popen([*command, "--port", "0", "--untrained"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env)
    try:
        deadline, line = time.monotonic() + 120, ""
        while time.monotonic() < deadline and "http://" not in line:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "gsc-studio exited early"
        url = line.split()[3]
        assert url.startswith("http://127.0.0.1:") and url.endswith(f"/?token={TOKEN}")
        with pytest.raises(urllib.error.HTTPError, match="403"):
            urllib.request.urlopen(url.split("?")[0], timeout=30)
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(http.cookiejar.CookieJar()))
        assert opener.open(url, timeout=30).read().lstrip().lower().startswith(b"<!doctype html>")
    finally:
        proc.terminate()
        rest = proc.communicate(timeout=30)[0]
    assert "studio.auth: refused GET / from 127.0.0.1: no token" in rest
