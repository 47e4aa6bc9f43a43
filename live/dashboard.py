"""The instructor's live dashboard: one page in the browser, fed over a websocket while a session is served.

The server's thread feeds a :class:`DashboardHub` (telemetry, decisions, acknowledgements, its statistics);
the hub decimates the 1 kHz stream on the server (one sample in ``decimate``) and keeps bounded histories, so
a long session costs bounded memory here and in the page.  :class:`Dashboard` serves the page (every script
and style shipped in the package: no internet needed), pushes a frame of what is new to each open page at
``rate_hz`` (25 by default) and takes the instructor's controls (:mod:`live.controls`).

Who can see and who can press (docs/dashboard.md): the stream and the controls both need the dashboard's own
random secret (printed at start in the page's address; never the station's key); the ``Host`` header must name
the dashboard (no DNS rebinding) and a browser's ``Origin`` must be the page's own; controls are
``application/json`` bodies of at most :data:`BODY_BYTES`; at most :data:`MAX_CONNECTIONS` connections are held
and one that has not sent a whole request within :data:`IDLE_S` is closed.  Off loopback it serves only over
TLS.  The station's loop never waits for any of it: the hub is fed after a datagram is handled.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from rtcore import lib as _rt

from .controls import InstructorControls

__all__ = ["DashboardHub", "Dashboard", "STATIC", "MAX_CONNECTIONS", "IDLE_S", "BODY_BYTES", "LOOPBACK"]

MAX_CONNECTIONS = 32
"""Connections the dashboard holds at once (pages, websockets, controls); one more is closed as it opens."""
IDLE_S = 5.0
"""A connection that has not sent a whole request in this many seconds is closed."""
BODY_BYTES = 4096
"""The largest control body (a control is a few dozen bytes)."""
LOOPBACK = ("127.0.0.1", "localhost", "::1")

STATIC = Path(__file__).resolve().parent / "static"
"""The page, its script and the vendored uPlot (shipped with the package)."""

_GUARD, _DECISION_TIMEOUT, _TRAINEE_FALLBACK = _rt.DT_RT_GUARD, _rt.DT_RT_DECISION_TIMEOUT, _rt.DT_RT_TRAINEE_FALLBACK


class DashboardHub:
    """What the page shows, fed by the server's thread and read by the dashboard's.

    Parameters
    ----------
    decimate : int
        Keep one telemetry sample in this many for the traces (1 kHz → 50 Hz at 20).
    history : int
        Samples kept for the traces (the page shows the last of them); windows and markers keep 10× as many.
    """

    def __init__(self, decimate: int = 20, history: int = 3000) -> None:
        self.decimate = int(decimate)
        self._lock = threading.Lock()
        self._samples: deque = deque(maxlen=history)
        self._windows: deque = deque(maxlen=10 * history)
        self._markers: deque = deque(maxlen=10 * history)
        self._seq = {"samples": 0, "windows": 0, "markers": 0}
        self.hello = None
        self.health: dict = {}
        self._arrivals: deque = deque(maxlen=2000)
        self._sent: dict[int, float] = {}
        self._latency_ms: deque = deque(maxlen=500)
        self._err_sq = 0.0
        self._events = 0
        self.ended: dict | None = None  # the station's BYE: the page keeps the session's last state and says so

    # -- fed by the server's thread ------------------------------------------------------------
    def on_hello(self, hello) -> None:
        """A session began."""
        with self._lock:
            self.hello = hello
            self._err_sq = 0.0
            self.ended = None

    def on_bye(self, bye) -> None:
        """The station ended the session (its BYE: ticks, windows, mean ω, windows over ε)."""
        with self._lock:
            self.ended = {"ticks": bye.ticks, "windows": bye.windows, "mean_omega": round(bye.mean_omega, 4),
                          "violations": bye.violations}

    def on_telemetry(self, telemetry, now: float | None = None) -> None:
        """A batch of samples arrived (``now``: its arrival, wall-clock seconds)."""
        now = time.time() if now is None else now
        h = self.hello
        if h is None:
            return
        with self._lock:
            self._arrivals.append(now)
            M, eps2 = h.window_samples, h.rmse_limit ** 2
            for j, s in enumerate(telemetry.samples):  # plain floats: ~1 µs a sample, where numpy costs ~10
                tick = telemetry.first_tick + j
                w = s.omega
                cmd = [e + w * (t - e) for e, t in zip(s.expert, s.trainee)]  # X_R, Eq. (1)
                self._err_sq += sum((c - r) ** 2 for c, r in zip(cmd, s.reference))
                flagged = s.flags & (_GUARD | _DECISION_TIMEOUT | _TRAINEE_FALLBACK)
                if s.events != self._events or flagged:
                    kind = ("watchdog" if s.events != self._events else "guard" if s.flags & _GUARD else
                            "timeout" if s.flags & _DECISION_TIMEOUT else "fallback")
                    self._push("markers", {"t": s.t, "kind": kind, "tick": tick})
                    self._events = s.events
                if tick % self.decimate == 0:
                    self._push("samples", {"t": round(s.t, 4), "tick": tick, "omega": round(w, 5),
                                           "xe": [round(v, 6) for v in s.expert],
                                           "xt": [round(v, 6) for v in s.trainee], "xr": [round(v, 6) for v in cmd],
                                           "budget": round(self._err_sq / (M * eps2), 4),  # the window's share
                                           "arrived": now})
                if (tick + 1) % M == 0:
                    self._err_sq = 0.0

    def on_decision(self, decision, target: float, rmse_limit: float, mode: str, now: float | None = None) -> None:
        """A window's decision was sent (``target`` after the instructor's controls)."""
        now = time.time() if now is None else now
        with self._lock:
            self._sent[decision.window] = now
            if len(self._sent) > 1000:  # decisions never acknowledged: forget the oldest
                self._sent.pop(min(self._sent))
            self._push("windows", {"window": decision.window, "phi": round(decision.skill, 5),
                                   "delta_over_eps": round(decision.last_delta / rmse_limit, 5),
                                   "proposed": round(decision.proposed, 5), "target": round(target, 5),
                                   "intervened": bool(decision.intervened), "mode": mode})
            if decision.intervened:
                self._push("markers", {"t": None, "window": decision.window, "kind": "filter"})

    def on_ack(self, window: int, now: float | None = None) -> None:
        """The station acknowledged a decision: its round trip is the decision's latency."""
        now = time.time() if now is None else now
        with self._lock:
            sent = self._sent.pop(window, None)
            if sent is not None:
                self._latency_ms.append(1e3 * (now - sent))

    def on_stats(self, stats) -> None:
        """The server's statistics (drops by reason, decisions, acknowledgements)."""
        with self._lock:
            self.health = {"telemetry": stats.telemetry, "decisions_sent": stats.decisions_sent,
                           "resends": stats.resends, "acks": dict(stats.acks), "dropped": dict(stats.dropped),
                           "refused": list(stats.refused)}

    def _push(self, kind: str, item: dict) -> None:
        self._seq[kind] += 1
        item["seq"] = self._seq[kind]
        getattr(self, f"_{kind}").append(item)

    # -- read by the dashboard's thread ---------------------------------------------------------
    @staticmethod
    def _since(items: deque, seq: int) -> list[dict]:
        """The items after ``seq``, read from the newest end (a frame costs what is new, not the history)."""
        new = []
        for x in reversed(items):
            if x["seq"] <= seq:
                break
            new.append(x)
        return new[::-1]

    def frame(self, cursor: dict[str, int], controls: InstructorControls | None = None) -> tuple[dict, dict]:
        """What is new since ``cursor`` (and the health now), and the cursor after it."""
        with self._lock:
            out = {k: self._since(getattr(self, f"_{k}"), cursor.get(k, 0)) for k in self._seq}
            arr = np.diff(np.asarray(self._arrivals)) * 1e3 if len(self._arrivals) > 2 else np.zeros(1)
            lat = np.asarray(self._latency_ms) if self._latency_ms else np.zeros(1)
            h = self.hello
            health = {**self.health, "telemetry_gap_p99_ms": round(float(np.percentile(arr, 99)), 2),
                      "decision_latency_p99_ms": round(float(np.percentile(lat, 99)), 2),
                      "session": None if h is None else {"rate_hz": round(1.0 / h.dt, 3),
                                                         "window_samples": h.window_samples,
                                                         "rmse_limit": h.rmse_limit,
                                                         "max_authority": h.max_authority}}
            new_cursor = dict(self._seq)
        out["health"] = health
        out["ended"] = self.ended
        out["sent"] = time.time()
        if controls is not None:
            out["mode"], out["rmse_limit"] = controls.mode, controls.rmse_limit
        return out, new_cursor


def _bounded_http(idle_s: float):
    """uvicorn's HTTP protocol, bounded: at most MAX_CONNECTIONS connections; one that has sent no request, or whose
    request has not been answered, ``idle_s`` after it was last looked at is closed (a client that opens sockets
    and sends nothing, sends its headers byte by byte, declares a body it never sends, or never reads a response
    holds no file descriptor for long).  A finished request's keep-alive is uvicorn's own time-out."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class BoundedH11(H11Protocol):
        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._idle, self._seen = None, None
            if len(self.connections) > MAX_CONNECTIONS:
                transport.abort()  # the descriptor is freed at once
                return
            self._idle = asyncio.get_running_loop().call_later(idle_s, self._close_if_idle)

        def _close_if_idle(self) -> None:
            if self.transport.is_closing() or self.transport.get_protocol() is not self:  # closed, or a websocket
                return  # now (its own protocol holds it: pings, the stream's secret)
            cycle = self.cycle
            stuck = cycle is None or (not cycle.response_complete and cycle is self._seen)
            if stuck:
                self.transport.close()
                return
            self._seen = cycle  # looked at again after another idle_s: still unanswered -> closed
            self._idle = asyncio.get_running_loop().call_later(idle_s, self._close_if_idle)

        def connection_lost(self, exc) -> None:
            if self._idle is not None:
                self._idle.cancel()
            super().connection_lost(exc)

    return BoundedH11


class Dashboard:
    """The page and its websocket, served by uvicorn in a thread of its own.

    Parameters
    ----------
    hub : DashboardHub
    controls : InstructorControls
    host, port : str, int
        Where to listen (127.0.0.1 by default; port 0 picks a free one, see :attr:`url`).
    rate_hz : float
        Frames pushed to each page per second.
    certfile, keyfile : path, optional
        A TLS certificate and its private key (PEM; ``dualtrain keygen --tls`` makes a self-signed pair): the page,
        its stream and the controls over HTTPS.  Required on any interface but loopback.
    idle_s : float
        A connection that has not sent a whole request within this many seconds is closed.
    """

    def __init__(self, hub: DashboardHub, controls: InstructorControls, host: str = "127.0.0.1", port: int = 0,
                 rate_hz: float = 25.0, certfile=None, keyfile=None, idle_s: float = IDLE_S) -> None:
        import uvicorn

        if host not in LOOPBACK and not (certfile and keyfile):
            raise OSError(f"the dashboard serves {host} (off loopback) only over TLS: give a certificate and its key "
                          "(dualtrain keygen --tls DIR makes a self-signed pair)")
        self.hub, self.controls, self.period = hub, controls, 1.0 / float(rate_hz)
        self.scheme = "https" if certfile else "http"
        self.idle_s = float(idle_s)
        self._sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((host, port))
        self._sock.listen(16)
        self.address = self._sock.getsockname()[:2]
        self._host = host
        config = uvicorn.Config(self._app(), log_level="warning", lifespan="off", http=_bounded_http(float(idle_s)),
                                timeout_keep_alive=max(1, int(idle_s)), h11_max_incomplete_event_size=16384,
                                ssl_certfile=certfile, ssl_keyfile=keyfile, ws_max_size=BODY_BYTES,
                                ws_ping_interval=5.0, ws_ping_timeout=5.0)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self._sock]}, daemon=True)

    @property
    def url(self) -> str:
        """The page's address, with the control secret (what the instructor opens)."""
        host, port = self.address
        return f"{self.scheme}://{host}:{port}/?token={self.controls.token}"

    def _refusal(self, headers) -> str | None:
        """Why a request's ``Host`` or ``Origin`` is not the dashboard's own, or None."""
        port = self.address[1]
        names = {"localhost", "127.0.0.1", "[::1]"} if self._host in LOOPBACK else None
        host = headers.get("host", "")
        name = host.rsplit(":", 1)[0] if host.count(":") <= 1 or host.startswith("[") else host
        if not host.endswith(f":{port}") or (names is not None and name not in names):
            return f"the Host {host!r} is not this dashboard's"
        origin = headers.get("origin")
        if origin is not None and origin != f"{self.scheme}://{host}":
            return f"the Origin {origin!r} is not this dashboard's page"
        return None

    def start(self) -> Dashboard:
        """Start serving; returns once the server listens."""
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self._server.started and time.monotonic() < deadline:
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        """Stop serving, after the frames in flight (the session's end among them) have gone out; open pages keep
        what they show and see the socket close."""
        if self._thread.is_alive():
            time.sleep(3 * self.period)
        self._server.should_exit = True
        self._thread.join(5)
        self._sock.close()

    def _app(self):
        from starlette.applications import Starlette
        from starlette.middleware import Middleware
        from starlette.responses import FileResponse, JSONResponse, PlainTextResponse
        from starlette.routing import Mount, Route, WebSocketRoute
        from starlette.staticfiles import StaticFiles
        from starlette.websockets import WebSocketDisconnect

        refusal = self._refusal

        class SameOrigin:  # every route: the Host names this dashboard and a browser's Origin is its page
            def __init__(self, app) -> None:
                self.app = app

            async def __call__(self, scope, receive, send) -> None:
                if scope["type"] in ("http", "websocket"):
                    headers = {k.decode("latin-1"): v.decode("latin-1") for k, v in scope["headers"]}
                    why = refusal(headers)
                    if why is not None:
                        if scope["type"] == "websocket":
                            await send({"type": "websocket.close", "code": 1008})
                        else:
                            await PlainTextResponse(why, status_code=403)(scope, receive, send)
                        return
                await self.app(scope, receive, send)

        def denied(reason: str, status: int):
            return JSONResponse({"accepted": False, "reason": reason}, status_code=status)

        async def index(request):
            return FileResponse(STATIC / "dashboard.html", headers={"Cache-Control": "no-store"})

        async def control(request):
            if request.headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
                return denied("a control is an application/json body", 415)
            if int(request.headers.get("content-length") or 0) > BODY_BYTES:
                return denied(f"a control body is at most {BODY_BYTES} bytes", 413)
            raw = bytearray()

            async def read() -> bool:
                async for chunk in request.stream():
                    raw.extend(chunk)
                    if len(raw) > BODY_BYTES:
                        return False
                return True

            try:
                if not await asyncio.wait_for(read(), self.idle_s):  # a body declared and never sent: a deadline
                    return denied(f"a control body is at most {BODY_BYTES} bytes", 413)
            except TimeoutError:
                return denied(f"the control's body did not arrive within {self.idle_s:g} s", 408)
            try:
                body = json.loads(raw or b"{}")
            except (ValueError, RecursionError):
                return JSONResponse({"accepted": False, "reason": "the body must be JSON"}, status_code=400)
            if not isinstance(body, dict):
                return JSONResponse({"accepted": False, "reason": "the body must be a JSON object"}, status_code=400)
            res = self.controls.apply(body.get("token"), str(body.get("action", "")), body.get("value"),
                                      bool(body.get("confirm", False)))
            status = 200 if res.accepted else (403 if "token" in res.reason else 409)
            return JSONResponse({"accepted": res.accepted, "reason": res.reason, "mode": res.mode,
                                 "rmse_limit": res.rmse_limit}, status_code=status)

        async def stream(ws):
            if not self.controls.authentic(ws.query_params.get("token")):  # the stream needs the secret too
                await ws.close(code=1008)
                return
            await ws.accept()
            cursor: dict[str, int] = {}
            try:
                while True:
                    frame, cursor = self.hub.frame(cursor, self.controls)
                    await ws.send_text(json.dumps(frame))
                    await asyncio.sleep(self.period)
            except (WebSocketDisconnect, RuntimeError):
                return

        return Starlette(routes=[Route("/", index), Route("/control", control, methods=["POST"]),
                                 WebSocketRoute("/ws", stream),
                                 Mount("/static", StaticFiles(directory=STATIC), name="static")],
                         middleware=[Middleware(SameOrigin)])
