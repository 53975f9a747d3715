"""MAVLink 2 signing with replay protection, and the parser set-up, shared by the GCS
link and the simulated autopilot's multi-peer server.

The rules (https://mavlink.io/en/guide/message_signing.html, "Timestamp Handling"):

- a signature is sha256(secret_key + header + payload + CRC + link id + timestamp)[:6];
- timestamps count 10 us since 2015-01-01 UTC and must strictly increase per stream,
  a stream being (link id, system id, component id);
- the first frame of a stream not seen before is accepted only if its timestamp is at
  most one minute behind the local timestamp (the local clock, or the newest timestamp
  accepted, whichever is later).

Why not pymavlink's own check: it keeps the stream table inside each ``MAVLink`` object,
so a server with one parser per UDP peer had one table per peer and a signed frame
captured from one peer and replayed from a new source port started a "new stream"
(accepted for a minute). It also records a frame's timestamp before verifying its
signature, so a forged frame with a future timestamp could freeze a genuine stream.
:class:`ReplayGuard` is one table per receiving endpoint, shared by every parser of that
endpoint, and it verifies the signature before it believes the timestamp.

Known gap, from pymavlink: a frame whose message id is outside the dialect is returned
as ``MAVLink_unknown`` before any signature check; both users ignore such frames.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs.adapters.links.keys import KEY_LEN, signing_key

SIGNING_EPOCH_S = 1420070400
"""2015-01-01 00:00:00 UTC, the epoch of MAVLink 2 signing timestamps."""
NEW_STREAM_WINDOW = 60 * 100_000
"""One minute in signing-timestamp units (10 us): how far behind the local timestamp
the first frame of a new stream may be."""
_SIG_BLOCK = mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN  # link id (1) + timestamp (6) + signature (6)


def signing_timestamp_now() -> int:
    """The MAVLink 2 signing timestamp of the wall clock now (10 us since 2015-01-01)."""
    return int((max(time.time(), SIGNING_EPOCH_S) - SIGNING_EPOCH_S) * 100_000)


@dataclass
class SigningCounters:
    accepted: int = 0
    bad_signature: int = 0
    """Signed with another key, or altered on the way."""
    replayed: int = 0
    """Timestamp not newer than the stream's last one: a replay or a reordered frame."""
    stale_new_stream: int = 0
    """First frame of a stream more than a minute behind the local timestamp."""
    unsigned: int = 0
    """Unsigned frames refused because a key is set."""

    @property
    def rejected(self) -> int:
        return self.bad_signature + self.replayed + self.stale_new_stream + self.unsigned


class ReplayGuard:
    """Verifies signed frames for one receiving endpoint, whatever peer they came from.

    Not thread-safe by itself: each user calls it from its single reader.
    """

    def __init__(self, key: bytes, *, clock: Callable[[], int] = signing_timestamp_now) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a MAVLink 2 signing key has {KEY_LEN} bytes, got {len(key)}")
        self.key = bytes(key)
        self._clock = clock
        self.streams: dict[tuple[int, int, int], int] = {}
        """(link id, system id, component id) -> newest accepted timestamp."""
        self.newest = 0
        """Newest timestamp accepted on any stream."""
        self.counters = SigningCounters()
        self.last_reason = ""
        self._failed = False

    def local_timestamp(self) -> int:
        return max(self._clock(), self.newest)

    def check(self, msgbuf: bytes | bytearray, src_system: int, src_component: int) -> bool:
        """pymavlink's ``check_signature`` contract: True accepts the signed frame."""
        self._failed = True
        if len(msgbuf) < _SIG_BLOCK + 12:
            return self._reject("bad_signature", "frame too short for a signature")
        digest = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return self._reject("bad_signature", "signature mismatch")
        link_id = msgbuf[-_SIG_BLOCK]
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return self._reject("replayed", f"stream {stream}: timestamp {timestamp} not after {last}")
        elif timestamp + NEW_STREAM_WINDOW < self.local_timestamp():
            return self._reject("stale_new_stream", f"new stream {stream}: timestamp over a minute old")
        self.streams[stream] = timestamp
        self.newest = max(self.newest, timestamp)
        self._failed = False
        self.counters.accepted += 1
        return True

    def allow_unsigned(self, _mav: Any, _msg_id: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: refuses every unsigned frame. pymavlink
        also asks it after a failed signature check; that frame is counted already."""
        if self._failed:
            self._failed = False
        else:
            self.counters.unsigned += 1
            self.last_reason = "unsigned frame"
        return False

    def _reject(self, counter: str, reason: str) -> bool:
        setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        self.last_reason = reason
        return False


def new_parser(src_system: int, src_component: int, file: Any = None, *, dialect: Any = mavlink2) -> Any:
    """A MAVLink 2 encoder/parser of ``dialect`` (a pymavlink v20 dialect module,
    ardupilotmega by default) that turns bad bytes into BAD_DATA instead of raising."""
    mav = dialect.MAVLink(file, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav


def enable_signing(mav: Any, guard: ReplayGuard, *, link_id: int, sign_outgoing: bool = True) -> None:
    """Sign what ``mav`` sends (link id, timestamps from the wall clock) and verify what
    it parses through ``guard`` (shared by every parser of one endpoint)."""
    s = mav.signing
    s.secret_key = guard.key
    s.link_id = link_id & 0xFF
    s.timestamp = signing_timestamp_now()
    s.sign_outgoing = sign_outgoing
    s.allow_unsigned_callback = guard.allow_unsigned
    # pymavlink calls self.check_signature(...): the instance attribute takes the place
    # of its per-object stream table.
    mav.check_signature = guard.check  # type: ignore[method-assign]


def stamp_outgoing(mav: Any) -> None:
    """Before a signed send: keep the signing timestamp on the wall clock (pymavlink only
    adds one per frame), so a receiver that restarts and sees a new stream does not find
    it over a minute old."""
    s = mav.signing
    if s.sign_outgoing:
        now = signing_timestamp_now()
        s.timestamp = max(s.timestamp, now)


def reset_parser(mav: Any) -> int:
    """Forget a partial frame (a UDP datagram holds whole frames, so what is left at its
    end is a truncated frame that must not swallow the next datagram). Returns the
    number of bytes dropped."""
    left = len(mav.buf) - mav.buf_index
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2  # the same in every dialect
    mav.have_prefix_error = False
    return left


def signing_key_from_config(cfg_mavlink: Any, base_dir: str | pathlib.Path | None = None) -> bytes | None:
    """The ``[mavlink]`` section's key: ``signing_key_hex``, or ``signing_key_file``
    (relative to ``base_dir``, else to the current working directory); None: unsigned.
    Raises ValueError with a one-line reason (both set, unreadable file, bad content)."""
    return signing_key(
        getattr(cfg_mavlink, "signing_key_hex", ""), getattr(cfg_mavlink, "signing_key_file", ""), base_dir
    )
