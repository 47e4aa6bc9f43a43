"""The instructor's controls over a served session: expert takeover, pause and resume the agent, tighten ε,
end the session; each authenticated by a token and logged with the session as it happens.

The controls act on the server's decisions, so a control's effect reaches the station with the next window's
decision (within one window of the press), and the station's own layers bound it as they bound any decision:

* **takeover**: every later decision targets ω = 0; the station ramps ω down as fast as the command-continuity
  contract allows (never a step);
* **pause** / **resume**: while paused, each decision repeats the last target sent (the current authority held);
* **tighten ε**: the server's filter and the agent's observation use the smaller ε for the rest of the session
  (the station's budget guard keeps the HELLO's ε, which is larger: the tighter one is the binding one);
  loosening back towards the HELLO's ε needs ``confirm``, and never goes past it;
* **end**: the last decision targets 0 and the server stops; the station goes expert-only to its end.
"""

from __future__ import annotations

import csv
import hmac
import secrets
import threading
import time
from dataclasses import dataclass

__all__ = ["ACTIONS", "ControlError", "ControlResult", "InstructorControls", "new_token"]

ACTIONS = ("takeover", "pause", "resume", "tighten", "end")
"""What an instructor can do."""

CONTROL_COLUMNS = ("wall_time", "action", "value", "accepted", "reason", "mode", "rmse_limit")
"""The columns of ``controls.csv``."""
STRANGER_ROWS_PER_S = 10.0
"""Refused controls without the secret logged per second at most; the rest are counted (:attr:`unlogged`) and the
count is the log's last row."""


def _printable(value, limit: int) -> str:
    """``value`` as text of at most ``limit`` characters, every control character (a line end among them) as '?',
    and a leading ``= + - @`` quoted (a spreadsheet would take the field for a formula)."""
    text = "".join(c if c.isprintable() else "?" for c in str(value)[:limit])
    return "'" + text if text[:1] in ("=", "+", "-", "@") else text


class ControlError(ValueError):
    """A control that is refused (its reason is the message)."""


def new_token() -> str:
    """A new random control token (32 hex digits), printed when the dashboard starts."""
    return secrets.token_hex(16)


@dataclass(frozen=True)
class ControlResult:
    """What a control did: accepted or not, why, and the session's mode and ε after it."""

    accepted: bool
    reason: str
    mode: str
    rmse_limit: float | None


class InstructorControls:
    """The session's control state, shared by the dashboard (writes) and the server (reads per decision).

    Parameters
    ----------
    token : str
        The secret a control must carry.
    log : path, optional
        ``controls.csv``: one row per control (accepted or refused), flushed as it happens.
    """

    def __init__(self, token: str, log=None) -> None:
        if not isinstance(token, str) or len(token) < 16:
            raise ValueError("InstructorControls.token must be a string of at least 16 characters")
        self._token = token.encode()
        self._lock = threading.Lock()
        self.mode = "agent"  # agent | paused | takeover | ended
        self.rmse_limit: float | None = None  # the tightened ε (m); None: the HELLO's
        self.hello_limit: float | None = None
        self._last: float | None = None  # the last target sent
        self.unlogged = 0  # refused controls without the secret beyond the log's rate
        self._allowance, self._last_check = 2.0 * STRANGER_ROWS_PER_S, time.monotonic()
        self._log = None
        if log is not None:
            self._log = open(log, "x", newline="")
            self._csv = csv.writer(self._log)
            self._csv.writerow(CONTROL_COLUMNS)
            self._log.flush()

    @property
    def token(self) -> str:
        """The token a control must carry (what the dashboard's address hands the instructor)."""
        return self._token.decode()

    def close(self) -> None:
        """Close the log (its last row counts the refused controls it did not log, if any)."""
        if self._log is not None and self.unlogged:
            self._csv.writerow([f"{time.time():.3f}", "unlogged", self.unlogged, 0,
                                f"{self.unlogged} refused controls without the secret beyond {STRANGER_ROWS_PER_S:g}/s",
                                self.mode, ""])
        if self._log is not None:
            self._log.close()
            self._log = None

    def authentic(self, token) -> bool:
        """Whether ``token`` is the session's (a constant-time comparison)."""
        return isinstance(token, str) and hmac.compare_digest(token.encode(), self._token)

    def start(self, hello_limit: float) -> None:
        """A session began with this ε (m), from the station's HELLO."""
        with self._lock:
            self.hello_limit = float(hello_limit)

    def apply(self, token, action: str, value: float | None = None, confirm: bool = False) -> ControlResult:
        """Authenticate and apply one control; refused controls change nothing (and are logged too)."""
        with self._lock:
            known = self.authentic(token)
            try:
                if not known:
                    raise ControlError("the control token is missing or wrong")
                self._apply(action, value, confirm)
                res = ControlResult(True, "", self.mode, self.rmse_limit)
            except ControlError as exc:
                res = ControlResult(False, str(exc), self.mode, self.rmse_limit)
            if known or self._may_log_stranger():
                self._write(action, value, res)
            else:
                self.unlogged += 1
            return res

    def _may_log_stranger(self) -> bool:
        """Whether a control without the secret may be logged now: at most :data:`STRANGER_ROWS_PER_S` a second
        (a burst of twice that), so that anyone who can connect cannot grow the log without bound."""
        now = time.monotonic()
        rate = STRANGER_ROWS_PER_S
        self._allowance = min(2.0 * rate, self._allowance + (now - self._last_check) * rate)
        self._last_check = now
        if self._allowance < 1.0:
            return False
        self._allowance -= 1.0
        return True

    def _apply(self, action: str, value, confirm: bool) -> None:
        if action not in ACTIONS:
            raise ControlError(f"unknown action {action!r}; one of {', '.join(ACTIONS)}")
        if self.mode == "ended":
            raise ControlError("the session has ended")
        if action == "takeover" or action == "end":
            self.mode = "takeover" if action == "takeover" else "ended"
        elif action == "pause":
            if self.mode == "takeover":
                raise ControlError("the expert has taken over; resume first")
            self.mode = "paused"
        elif action == "resume":
            self.mode = "agent"
        else:  # tighten
            current = self.rmse_limit or self.hello_limit
            if current is None:
                raise ControlError("no session yet: ε comes with the station's HELLO")
            try:
                eps = float(value)
            except (TypeError, ValueError):
                raise ControlError(f"tighten needs ε in m, got {value!r}") from None
            if not (0 < eps <= self.hello_limit):
                raise ControlError(f"ε must lie in (0, {self.hello_limit:.6g}] m (the station's), got {eps:.6g}")
            if eps > current and not confirm:
                raise ControlError(f"loosening ε from {current:.6g} to {eps:.6g} m needs confirmation")
            self.rmse_limit = eps

    def _write(self, action, value, res: ControlResult) -> None:
        if self._log is None:
            return
        eps = "" if res.rmse_limit is None else f"{res.rmse_limit:.6g}"
        # what a client sent is quoted by the csv module, its control characters replaced and its length capped:
        # a refused control's value can never become a row of its own
        shown = "" if value is None else _printable(value, 40)
        self._csv.writerow([f"{time.time():.3f}", _printable(action, 20), shown, int(res.accepted),
                            _printable(res.reason, 200), res.mode, eps])
        self._log.flush()

    def target(self, proposed: float) -> float:
        """The target the server sends instead of ``proposed`` (the filter's), in the current mode."""
        with self._lock:
            if self.mode in ("takeover", "ended"):
                out = 0.0
            elif self.mode == "paused" and self._last is not None:
                out = self._last  # the current authority, held
            else:
                out = proposed
            self._last = out
            return out

    @property
    def ended(self) -> bool:
        """Whether the instructor ended the session."""
        return self.mode == "ended"

    @property
    def overriding(self) -> bool:
        """Whether the instructor's controls override the agent's decision (a takeover, a pause, an end, or an ε
        tighter than the station's): the station must then not raise the authority above the target sent, so the
        server sends it as the decision's proposal too (the station's in-window re-projection never exceeds it)."""
        tighter = self.rmse_limit is not None and self.hello_limit is not None and self.rmse_limit < self.hello_limit
        return self.mode != "agent" or tighter
