"""Servers at the edge (issue 10): bad ports and hosts fail fast, foreign origins are refused.
(That a recording is never lost is tested in test_live.py, beside the other live-page tests.)"""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from typer.testing import CliRunner

from teleadapt.cli import app
from teleadapt.viz._serve import BindError, check_bind, origin_allowed

runner = CliRunner()


@pytest.mark.parametrize("host,port,needle", [
    ("127.0.0.1", 99999, "[0, 65535]"),
    ("127.0.0.1", -1, "[0, 65535]"),
    ("203.0.113.7", 8080, "cannot serve on 203.0.113.7:8080"),  # TEST-NET-3: not this machine
    ("no-such-host.invalid", 8080, "not an address of this machine"),
])
def test_bad_port_or_host_fails_within_seconds(host, port, needle):
    t0 = time.perf_counter()
    with pytest.raises(BindError) as e:
        check_bind(host, port)
    assert needle in str(e.value)
    assert time.perf_counter() - t0 < 10.0


def test_port_in_use_is_an_error_not_another_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(BindError, match="in use"):
            check_bind("127.0.0.1", port)


def test_view_and_live_exit_2_on_a_bad_port(tmp_path, short_trace):
    p = short_trace.save(tmp_path / "t.npz")
    t0 = time.perf_counter()
    res = runner.invoke(app, ["view", str(p), "--port", "99999"])
    assert res.exit_code == 2 and "65535" in res.output
    res = runner.invoke(app, ["live", "--port", "99999", "--set", "duration=1"])
    assert res.exit_code == 2 and "65535" in res.output
    res = runner.invoke(app, ["view", str(p), "--host", "203.0.113.7"])
    assert res.exit_code == 2 and "cannot serve" in res.output
    assert time.perf_counter() - t0 < 60.0  # before: forever


def test_view_of_a_corrupt_trace_is_exit_2(tmp_path):
    p = tmp_path / "trace.npz"
    p.write_bytes(b"PK\x03\x04 not really a zip")
    res = runner.invoke(app, ["view", str(p)])
    assert res.exit_code == 2 and isinstance(res.exception, SystemExit), res.output


@pytest.mark.parametrize("origin,host,ok", [
    (None, "127.0.0.1:8080", True),  # not a browser
    ("http://127.0.0.1:8080", "127.0.0.1:8080", True),
    ("http://localhost:8080", "localhost:8080", True),
    ("http://evil.example", "127.0.0.1:8080", False),
    ("http://127.0.0.1:9999", "127.0.0.1:8080", False),  # another local page
    ("http://evil.example:8080", "evil.example:8080", False),  # DNS rebinding
    ("null", "127.0.0.1:8080", False),
])
def test_origin_rule(origin, host, ok):
    assert origin_allowed(origin, host, "127.0.0.1") is ok


def _handshake(port: int, origin: str | None) -> int:
    """HTTP status of a websocket handshake to the server (101: accepted)."""
    import websockets.asyncio.client as wsc
    from websockets.exceptions import InvalidStatus

    async def go():
        try:
            async with wsc.connect(f"ws://127.0.0.1:{port}", origin=origin, subprotocols=["viser-v0"],
                                   open_timeout=10):
                return 101
        except InvalidStatus as e:
            return e.response.status_code

    return asyncio.run(go())


def test_websocket_from_another_origin_is_refused(short_trace, free_port):
    pytest.importorskip("viser")
    from teleadapt.viz.scene import serve_trace

    view = serve_trace(short_trace, port=free_port, verbose=False)
    try:
        port = view.server.get_port()
        assert _handshake(port, "http://evil.example") == 403
        assert _handshake(port, f"http://127.0.0.1:{port}") == 101
    finally:
        view.stop()
