"""Commands and parameters over MAVLink: handles, acknowledgement, retries, timeouts.

:class:`Commands` keeps what is in flight. Callers never wait on the network: a request
builds and sends one frame and returns a :class:`CommandHandle`; the link's reader
thread resolves it from ``COMMAND_ACK`` / ``PARAM_VALUE`` (:meth:`Commands.on_ack`,
:meth:`Commands.on_param_value`) and resends or times it out from its own loop
(:meth:`Commands.service`). No lock is held across a send.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.mavlink.codec import finite

MAV_RESULT_NAMES: dict[int, str] = {
    0: "accepted",
    1: "temporarily_rejected",
    2: "denied",
    3: "unsupported",
    4: "failed",
    5: "in_progress",
    6: "cancelled",
    7: "command_long_only",
    8: "command_int_only",
    9: "unsupported_mav_frame",
}

IN_PROGRESS_WAIT_S = 3.0
"""After an IN_PROGRESS ack the final ack may take this long (no resends meanwhile)."""

PARAM_INT_TYPES = frozenset(
    {
        mavlink2.MAV_PARAM_TYPE_UINT8,
        mavlink2.MAV_PARAM_TYPE_INT8,
        mavlink2.MAV_PARAM_TYPE_UINT16,
        mavlink2.MAV_PARAM_TYPE_INT16,
        mavlink2.MAV_PARAM_TYPE_UINT32,
        mavlink2.MAV_PARAM_TYPE_INT32,
    }
)


class CommandHandle:
    """The outcome of one command (or parameter request), filled in by the reader thread.

    Poll ``done`` from a control loop; ``wait(timeout_s)`` is for scripts and tests.
    ``result`` is the final MAV_RESULT (None for timeouts and for parameters without
    an answer); ``error`` is None on success, else ``"timeout"``, ``"closed"``,
    ``"superseded"``, a MAV_RESULT name (``"denied"``, ``"temporarily_rejected"``...),
    or a short reason. ``value`` is the parameter value of a parameter request.
    """

    __slots__ = ("_event", "attempts", "command", "done_ns", "error", "name", "progress", "result", "sent_ns", "value")

    def __init__(self, name: str, command: int) -> None:
        self.name = name
        self.command = command
        self.result: int | None = None
        self.error: str | None = None
        self.value: float | int | None = None
        self.progress: int | None = None
        """Percent from the last IN_PROGRESS ack, if any."""
        self.attempts = 0
        self.sent_ns = 0
        """monotonic_ns of the first attempt."""
        self.done_ns = 0
        self._event = threading.Event()

    @property
    def done(self) -> bool:
        return self._event.is_set()

    @property
    def ok(self) -> bool:
        return self._event.is_set() and self.error is None

    @property
    def round_trip_s(self) -> float | None:
        """First send to final answer; None while pending or when never sent."""
        if not self._event.is_set() or not self.sent_ns:
            return None
        return (self.done_ns - self.sent_ns) * 1e-9

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until done (scripts and tests only); returns ``done``."""
        return self._event.wait(timeout_s)

    def _finish(self, *, result: int | None = None, error: str | None = None, value: float | None = None) -> None:
        if self._event.is_set():
            return
        self.result = result
        self.error = error
        if value is not None:
            self.value = value
        self.done_ns = time.monotonic_ns()
        self._event.set()

    def __repr__(self) -> str:
        state = "pending" if not self.done else ("ok" if self.ok else f"error={self.error}")
        return f"CommandHandle({self.name}, {state}, result={self.result}, attempts={self.attempts})"


def failed(name: str, command: int, error: str) -> CommandHandle:
    """A handle that is already done with ``error`` (nothing was sent)."""
    h = CommandHandle(name, command)
    h._finish(error=error)
    return h


@dataclass(slots=True)
class _PendingCommand:
    handle: CommandHandle
    params: tuple[float, ...]
    timeout_ns: int
    retries_left: int
    confirmation: int
    deadline_ns: int


@dataclass(slots=True)
class _PendingParam:
    handle: CommandHandle
    name: str
    set_value: float | int | None
    """None for a read."""
    param_type: int
    wire_value: float
    timeout_ns: int
    retries_left: int
    deadline_ns: int


def encode_param(value: float, param_type: int, *, bytewise: bool) -> float:
    """A parameter value as PARAM_SET's float: integers copied byte-wise into the float
    (PX4, PARAM_ENCODE_BYTEWISE) or cast (ArduPilot)."""
    if param_type in PARAM_INT_TYPES:
        if bytewise:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(int(value))
    return float(value)


def decode_param(wire: float, param_type: int, *, bytewise: bool) -> float | int:
    """The inverse of :func:`encode_param`."""
    if param_type in PARAM_INT_TYPES:
        if bytewise:
            return struct.unpack("<i", struct.pack("<f", wire))[0]
        return int(wire)
    return wire


class Commands:
    """COMMAND_LONG and PARAM_* in flight for one link.

    ``send(msg)`` sends one frame (returns falsy when the link is closed);
    ``bytewise()`` says whether the autopilot encodes integer parameters byte-wise
    (PX4) - asked at send and at answer time, since the flavour comes with the first
    heartbeat.
    """

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int,
        source_system: int,
        source_component: int,
        timeout_s: float,
        retries: int,
        send: Callable[[Any], Any],
        bytewise: Callable[[], bool],
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.source_system = source_system
        self.source_component = source_component
        self.timeout_s = timeout_s
        self.retries = retries
        self._send = send
        self._bytewise = bytewise
        self._lock = threading.Lock()
        self._accepting = False
        self._pending: dict[int, _PendingCommand] = {}
        self._pending_params: dict[str, _PendingParam] = {}

    def start(self) -> None:
        with self._lock:
            self._accepting = True

    def close(self) -> None:
        """Refuse new requests and fail the pending ones with ``"closed"``."""
        with self._lock:
            self._accepting = False
            pending = [p.handle for p in self._pending.values()] + [p.handle for p in self._pending_params.values()]
            self._pending.clear()
            self._pending_params.clear()
        for h in pending:
            h._finish(error="closed")

    # --- commands ------------------------------------------------------------------------

    def _command_msg(self, command: int, confirmation: int, params: Sequence[float]) -> Any:
        return mavlink2.MAVLink_command_long_message(
            self.target_system, self.target_component, command, confirmation, *params
        )

    def command_long(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
        name: str = "",
    ) -> CommandHandle:
        """Send COMMAND_LONG; returns at once with a handle the reader thread completes.

        No ACK within ``timeout_s`` resends with confirmation + 1, up to ``retries``
        times; an IN_PROGRESS ACK extends the wait (no resends). A new command with the
        same id supersedes a pending one (the protocol allows one in flight per id).
        """
        if not name:
            entry = mavlink2.enums["MAV_CMD"].get(command)
            name = entry.name if entry is not None else str(command)
        if len(params) > 7:
            raise ValueError("command_long takes at most 7 params")
        p = tuple(float(v) for v in params) + (0.0,) * (7 - len(params))
        timeout_ns = int((self.timeout_s if timeout_s is None else timeout_s) * 1e9)
        n_retries = self.retries if retries is None else retries
        h = CommandHandle(name, command)
        with self._lock:
            if not self._accepting:
                return failed(name, command, "closed")
            old = self._pending.pop(command, None)
            h.attempts = 1
            h.sent_ns = time.monotonic_ns()
            self._pending[command] = _PendingCommand(h, p, timeout_ns, n_retries, 0, h.sent_ns + timeout_ns)
        if old is not None:
            old.handle._finish(error="superseded")
        self._send(self._command_msg(command, 0, p))
        return h

    def cancel(self, handle: CommandHandle) -> bool:
        """Stop retrying ``handle``'s COMMAND_LONG (it fails with ``"cancelled"``; an ACK
        that still comes is ignored). False when it was no longer pending."""
        with self._lock:
            key = next((c for c, p in self._pending.items() if p.handle is handle), None)
            if key is None:
                return False
            del self._pending[key]
        handle._finish(error="cancelled")
        return True

    def on_ack(self, m: Any) -> None:
        tgt_sys = getattr(m, "target_system", 0)
        tgt_comp = getattr(m, "target_component", 0)
        if (tgt_sys and tgt_sys != self.source_system) or (tgt_comp and tgt_comp != self.source_component):
            return  # an answer to another GCS
        with self._lock:
            p = self._pending.get(m.command)
            if p is None:
                return
            if m.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                p.handle.progress = m.progress
                p.retries_left = 0
                p.deadline_ns = time.monotonic_ns() + max(p.timeout_ns, int(IN_PROGRESS_WAIT_S * 1e9))
                return
            del self._pending[m.command]
        error = None if m.result == mavlink2.MAV_RESULT_ACCEPTED else MAV_RESULT_NAMES.get(m.result, f"result_{m.result}")
        p.handle._finish(result=m.result, error=error)

    # --- parameters ----------------------------------------------------------------------

    def _param_msg(self, pp: _PendingParam) -> Any:
        pid = pp.name.encode("ascii")
        if pp.set_value is None:
            return mavlink2.MAVLink_param_request_read_message(self.target_system, self.target_component, pid, -1)
        return mavlink2.MAVLink_param_set_message(
            self.target_system, self.target_component, pid, pp.wire_value, pp.param_type
        )

    def param_request(self, name: str, set_value: float | None, param_type: int | None) -> CommandHandle:
        """PARAM_SET (``set_value``) or PARAM_REQUEST_READ (None), resolved by PARAM_VALUE."""
        label = f"set_param {name}" if set_value is not None else f"get_param {name}"
        if not name or len(name) > 16 or not name.isascii():
            return failed(label, -1, "parameter names are 1..16 ASCII characters")
        if param_type is None:
            param_type = (
                mavlink2.MAV_PARAM_TYPE_INT32
                if isinstance(set_value, int) and not isinstance(set_value, float)
                else mavlink2.MAV_PARAM_TYPE_REAL32
            )
        wire = 0.0
        if set_value is not None:
            if not finite(float(set_value)):
                return failed(label, -1, "non-finite value")
            wire = encode_param(set_value, param_type, bytewise=self._bytewise())
        timeout_ns = int(self.timeout_s * 1e9)
        h = CommandHandle(label, -1)
        pp = _PendingParam(h, name, set_value, param_type, wire, timeout_ns, self.retries, 0)
        with self._lock:
            if not self._accepting:
                return failed(label, -1, "closed")
            old = self._pending_params.pop(name, None)
            h.attempts = 1
            h.sent_ns = time.monotonic_ns()
            pp.deadline_ns = h.sent_ns + timeout_ns
            self._pending_params[name] = pp
        if old is not None:
            old.handle._finish(error="superseded")
        self._send(self._param_msg(pp))
        return h

    def on_param_value(self, m: Any) -> None:
        with self._lock:
            pp = self._pending_params.pop(m.param_id, None)
        if pp is None:
            return
        value = decode_param(m.param_value, m.param_type, bytewise=self._bytewise())
        if pp.set_value is None:
            pp.handle._finish(result=mavlink2.MAV_RESULT_ACCEPTED, value=value)
            return
        # Compare the float32 bytes the wire carries: 0.1 matches its echo, and PX4's
        # byte-wise integers compare exactly.
        if struct.pack("<f", pp.wire_value) == struct.pack("<f", m.param_value):
            pp.handle._finish(result=mavlink2.MAV_RESULT_ACCEPTED, value=value)
        else:
            pp.handle._finish(result=mavlink2.MAV_RESULT_DENIED, error="rejected", value=value)

    # --- the reader thread's timer -------------------------------------------------------

    def service(self, now_ns: int) -> int:
        """Resend or time out what is due; returns the next deadline (monotonic ns)."""
        resend: list[Any] = []
        expired: list[CommandHandle] = []
        next_deadline = now_ns + 10**9
        with self._lock:
            for cmd, p in list(self._pending.items()):
                if now_ns >= p.deadline_ns:
                    if p.retries_left > 0:
                        p.retries_left -= 1
                        p.confirmation = (p.confirmation + 1) & 0xFF
                        p.deadline_ns = now_ns + p.timeout_ns
                        p.handle.attempts += 1
                        resend.append(self._command_msg(cmd, p.confirmation, p.params))
                    else:
                        del self._pending[cmd]
                        expired.append(p.handle)
                        continue
                next_deadline = min(next_deadline, p.deadline_ns)
            for key, pp in list(self._pending_params.items()):
                if now_ns >= pp.deadline_ns:
                    if pp.retries_left > 0:
                        pp.retries_left -= 1
                        pp.deadline_ns = now_ns + pp.timeout_ns
                        pp.handle.attempts += 1
                        resend.append(self._param_msg(pp))
                    else:
                        del self._pending_params[key]
                        expired.append(pp.handle)
                        continue
                next_deadline = min(next_deadline, pp.deadline_ns)
        for h in expired:
            h._finish(error="timeout")
        for msg in resend:
            self._send(msg)
        return next_deadline

