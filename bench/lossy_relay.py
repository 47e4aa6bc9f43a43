"""A lossy, jittery UDP relay between a station and its server, for the fault and load tests (loopback only).

The station sends to the relay's address; the relay forwards each datagram to the server and the
server's replies back to the station, dropping each with probability ``loss`` and delaying it by a
uniform ``[0, jitter]`` (so datagrams may also arrive reordered).  Seeded, each way on its own stream: the
n-th datagram up (or down) meets the same fate in every run.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time

__all__ = ["LossyRelay"]


class LossyRelay:
    """Relay UDP datagrams station ⇄ server with loss and jitter, in a background thread.

    Parameters
    ----------
    server : (host, port)
        Where the server listens.
    loss : float
        Probability that a datagram is dropped, each way, in [0, 1).
    jitter : float
        Largest extra delay of a datagram (s).
    seed : int
        Seed of the drops and delays.
    record : int
        Keep the first ``record`` datagrams the station sent (:attr:`recorded`), as an eavesdropper would.
    """

    def __init__(self, server, loss: float = 0.0, jitter: float = 0.0, seed: int = 0, record: int = 0) -> None:
        if not (0.0 <= loss < 1.0) or not (0.0 <= jitter <= 1.0):
            raise ValueError(f"loss must lie in [0, 1) and jitter in [0, 1] s, got {loss}, {jitter}")
        self.server, self.loss, self.jitter = tuple(server), float(loss), float(jitter)
        self._rng = {"up": random.Random(2 * seed), "down": random.Random(2 * seed + 1)}
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the station talks to this one
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # and the server sees this one
        self.back.bind(("127.0.0.1", 0))
        self.address = self.front.getsockname()
        self.forwarded = {"up": 0, "down": 0}
        self.dropped = {"up": 0, "down": 0}
        self._station = None
        self._record, self.recorded = int(record), []
        self._queue: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> LossyRelay:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.front.close()
        self.back.close()

    def _schedule(self, data: bytes, sock, to, way: str) -> None:
        rng = self._rng[way]
        if rng.random() < self.loss:
            self.dropped[way] += 1
            return
        due = time.monotonic() + rng.uniform(0.0, self.jitter)
        heapq.heappush(self._queue, (due, rng.random(), data, sock, to, way))

    def _run(self) -> None:
        drained = False
        while not (self._stop.is_set() and drained):  # stopped: forward what is queued or unread first (a BYE)
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, data, sock, to, way = heapq.heappop(self._queue)
                try:
                    sock.sendto(data, to)
                    self.forwarded[way] += 1
                except OSError:
                    self.dropped[way] += 1
            wait = 0.0005 if self._queue else 0.01
            ready, _, _ = select.select([self.front, self.back], [], [], wait)
            drained = not ready and not self._queue
            for s in ready:
                try:
                    data, addr = s.recvfrom(4096)
                except OSError:
                    continue
                if s is self.front:
                    self._station = addr
                    if len(self.recorded) < self._record:
                        self.recorded.append(data)
                    self._schedule(data, self.back, self.server, "up")
                elif self._station is not None:
                    self._schedule(data, self.front, self._station, "down")
