"""The live view (`orchestrator.live`): a client speaking the Foxglove WebSocket protocol watches
an in-process run and receives exactly the log's records, with virtual time as log and server time.

The client is a minimal RFC 6455 client written here (text frames out, masked; frames in), so that
the test needs no WebSocket package. The SDK's server speaks the v1 Foxglove WebSocket protocol
(ws-protocol) under the subprotocol name ``foxglove.sdk.v1`` and refuses a handshake that offers
only the older name ``foxglove.websocket.v1`` (same messages); the client offers both, as
Foxglove does.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import socket
import struct
import sys
import threading
import time

import pytest

from orchestrator import live, log as logread, simulation
from orchestrator.errors import LiveError, OrchestratorError
from orchestrator.log import SCHEMAS
from orchestrator.simulation import RunOptions

SUBPROTOCOL = "foxglove.sdk.v1"
OFFERED = "foxglove.sdk.v1, foxglove.websocket.v1"
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
OP_MESSAGE_DATA, OP_TIME = 0x01, 0x02


class WsClient:
    """Just enough of a WebSocket client: handshake, masked text frames out, frames in."""

    def __init__(self, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {OFFERED}\r\n"
                           "\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self._fill()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        lines = head.decode().split("\r\n")
        assert lines[0].split()[1] == "101", lines[0]
        headers = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        assert headers["sec-websocket-accept"] == accept
        assert headers["sec-websocket-protocol"] == SUBPROTOCOL

    def _fill(self) -> None:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise EOFError("connection closed")
        self.buf += chunk

    def _take(self, n: int) -> bytes:
        while len(self.buf) < n:
            self._fill()
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self) -> tuple[str, bytes]:
        """("text" | "binary" | "close", payload) of the next message (pings answered)."""
        kind, parts = None, []
        while True:
            b0, b1 = self._take(2)
            fin, op, n = b0 & 0x80, b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._take(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._take(8))[0]
            mask = self._take(4) if b1 & 0x80 else None
            data = self._take(n)
            if mask:
                data = bytes(c ^ mask[k % 4] for k, c in enumerate(data))
            if op == 0x8:
                return "close", data
            if op == 0x9:
                self._send(0xA, data)
                continue
            if op == 0xA:
                continue
            if op in (0x1, 0x2):
                kind = "text" if op == 0x1 else "binary"
            parts.append(data)
            if fin:
                return kind, b"".join(parts)

    def recv_json(self) -> dict:
        while True:
            kind, data = self.recv()
            if kind == "text":
                return json.loads(data)
            assert kind == "binary", kind  # (a time message may come first)

    def _send(self, op: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x80 | op])
        head += (bytes([0x80 | n]) if n < 126 else
                 bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                 bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(head + mask + bytes(c ^ mask[k % 4] for k, c in enumerate(data)))

    def send_json(self, obj: dict) -> None:
        self._send(0x1, json.dumps(obj).encode())

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def views(monkeypatch):
    """Every LiveView the run creates (the run makes its own; the test needs its port)."""
    made: list[live.LiveView] = []

    class Spy(live.LiveView):
        def __init__(self, *a, **kw) -> None:
            super().__init__(*a, **kw)
            made.append(self)

    monkeypatch.setattr(live, "LiveView", Spy)
    return made


def _need_foxglove() -> None:
    """Skip without foxglove-sdk (the extra 'live'), except under CI, which installs it."""
    if os.environ.get("CI"):
        import foxglove  # noqa: F401  (CI must install '.[test,live]')
    else:
        pytest.importorskip("foxglove", reason="needs the extra 'live' (foxglove-sdk)")


def _port_is_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


@pytest.mark.timeout(60)
def test_a_foxglove_client_receives_the_logs_formation_records_live(paper, tmp_path, views) -> None:
    _need_foxglove()
    t0 = time.monotonic()
    sc, dz = paper
    sc = sc.with_overrides(horizon=0.02)
    path = tmp_path / "x.mcap"
    seen: dict = {"data": [], "times": [], "texts": []}
    client: list[WsClient] = []
    reader: list[threading.Thread] = []

    def read_all(c: WsClient) -> None:  # until the server closes the connection
        try:
            while True:
                kind, data = c.recv()
                if kind == "close":
                    seen["closed"] = True
                    return
                if kind == "text":
                    seen["texts"].append(json.loads(data))
                elif data[0] == OP_MESSAGE_DATA:
                    sub, ts = struct.unpack_from("<IQ", data, 1)
                    seen["data"].append((sub, ts, json.loads(data[13:])))
                elif data[0] == OP_TIME:
                    seen["times"].append(struct.unpack_from("<Q", data, 1)[0])
        except Exception as exc:  # reported by the assertions below
            seen["error"] = repr(exc)

    def on_start(swarm) -> None:
        (view,) = views
        c = WsClient(view.port)
        client.append(c)
        info = c.recv_json()
        assert info["op"] == "serverInfo" and "time" in info["capabilities"], info
        channels: dict[str, dict] = {}
        while "/formation" not in channels or "/run/error" not in channels:
            msg = c.recv_json()
            assert msg["op"] == "advertise", msg
            channels.update({ch["topic"]: ch for ch in msg["channels"]})
        seen["channels"] = channels
        c.send_json({"op": "subscribe",
                     "subscriptions": [{"id": 7, "channelId": channels["/formation"]["id"]}]})
        assert view.wait_subscribed("/formation", timeout=5.0), "the server never saw the subscription"
        t = threading.Thread(target=read_all, args=(c,), daemon=True)
        reader.append(t)
        t.start()

    try:
        res = simulation.run(sc, dz, "st", simulation.make_swarm("inprocess", sc.n_agents),
                             RunOptions(path=path, live=0, progress=False, on_start=on_start))
        reader[0].join(10)
        assert not reader[0].is_alive(), "the server did not close the connection"
    finally:
        for c in client:
            c.close()
    assert "error" not in seen, seen["error"]
    assert seen.get("closed"), "no close frame from the server"
    (view,) = views
    assert _port_is_free(view.port), "the server's port is still bound after close()"

    # every channel of the log was advertised, JSON with its JSON Schema
    recs = list(logread.iter_records(path))
    topics = {t for t, _, _ in recs} | {"/run/error"}
    chans = seen["channels"]
    assert topics <= set(chans)
    for ch in chans.values():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema", ch
        assert json.loads(ch["schema"]) == SCHEMAS[ch["schemaName"]]

    # exactly the log's /formation records, in order, with virtual time as log time
    want = [(ts, rec) for t, ts, rec in recs if t == "/formation"]
    assert len(want) == 21  # 0, 1, ..., 20 ms
    assert [(ts, rec) for _, ts, rec in seen["data"]] == want
    assert {sub for sub, _, _ in seen["data"]} == {7}

    # the server's time is virtual time: non-decreasing, ending at the last record's time
    times = seen["times"]
    assert times and times == sorted(times)
    assert times[-1] == max(ts for _, ts, _ in recs) == round(sc.horizon * 1e9)
    assert res.total_triggers > 0
    assert time.monotonic() - t0 < 15


def test_nobody_watching_costs_nothing_but_the_server() -> None:
    """A LiveView without clients: records are not handed to the SDK; close frees the port."""
    _need_foxglove()
    with live.LiveView(0) as view:
        view.channel("/formation", "formation_cosim.Formation",
                     json.dumps(SCHEMAS["formation_cosim.Formation"]).encode())
        for k in range(1000):
            view.message("/formation", k * 1000, b'{"t": 0, "t_ns": 0, "D": 1.0}')
        assert view.subscribers("/formation") == 0
        port = view.port
        assert port > 0 and view.url == f"ws://127.0.0.1:{port}"
    assert _port_is_free(port)
    view.close()  # twice is fine


def test_a_taken_port_is_a_clear_error() -> None:
    _need_foxglove()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(LiveError, match=f"127.0.0.1:{port}.*another port"):
            live.LiveView(port)


def test_without_foxglove_sdk_the_error_names_the_extra(paper, tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove raises ImportError
    with pytest.raises(LiveError, match=r"formation-cosim\[live\]") as err:
        live.LiveView(0)
    assert isinstance(err.value, OrchestratorError)
    sc, dz = paper
    with pytest.raises(LiveError):
        simulation.run(sc.with_overrides(horizon=0.002), dz, "st",
                       simulation.make_swarm("inprocess", sc.n_agents),
                       RunOptions(path=tmp_path / "y.mcap", live=0, progress=False))
