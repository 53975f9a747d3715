"""How the processes reach each other: Zenoh (endpoints, hub, security and TLS:
``[zenoh]``, ``[zenoh.security]``, ``[zenoh.security.tls]``), MAVLink to the autopilots
(``[mavlink]``: ids, signing, timeouts, setpoint mode) and the viewer's web server
(``[viewer]``).

Apart from the vehicles: the same vehicles are reached over other endpoints by config
alone; the file checks here (credentials, certificates, signing keys) run when it loads.
"""

from __future__ import annotations

import pathlib
from typing import Annotated, Literal

import msgspec

# Pure helper (no pymavlink): signing-key files.
from gcs.adapters.links.keys import signing_key
from gcs.config._base import _S, Pos


class ZenohTls(_S):
    """zenoh's own TLS (``transport/link/tls``), used on ``tls/`` endpoints. Paths to PEM
    files; "" = not set."""

    enabled: bool
    root_ca_certificate: str
    listen_certificate: str
    listen_private_key: str
    connect_certificate: str
    connect_private_key: str
    enable_mtls: bool

    def __post_init__(self) -> None:
        if not self.enabled:
            return
        if not self.root_ca_certificate:
            raise ValueError("root_ca_certificate is required when enabled")
        for a, b in (("listen_certificate", "listen_private_key"), ("connect_certificate", "connect_private_key")):
            if bool(getattr(self, a)) != bool(getattr(self, b)):
                raise ValueError(f"{a} and {b} go together (both set or both empty)")
        if self.enable_mtls and not self.connect_certificate:
            raise ValueError("enable_mtls needs connect_certificate/connect_private_key (the client's identity)")
        for name in ("root_ca_certificate", "listen_certificate", "listen_private_key",
                     "connect_certificate", "connect_private_key"):
            _check_file(name, getattr(self, name))


def _check_file(key: str, path: str) -> None:
    if path and not pathlib.Path(path).is_file():
        raise ValueError(f"{key}: no such file {path!r}")


class ZenohSecurity(_S):
    """Who may join the Zenoh network and what each may publish (zenoh's own usrpwd
    authentication and access control; see docs/security.md)."""

    mode: Literal["per_run", "usrpwd", "none"]
    """per_run: ``tandem run``/``tandem sim`` generate fresh credentials into the run
    folder (the GCS is the hub router that checks them); usrpwd: the files named here;
    none: no authentication."""
    credentials_dir: str
    """usrpwd: folder of ``<user>.password`` files, one per role; each process reads
    only its own (gcs, ugv, mocap, uav-<name>, viewer)."""
    dictionary_file: str
    """usrpwd: ``user:password`` lines the hub checks connections against; only the
    GCS reads it. "" when an outside router does the checking."""
    access_control: bool
    """The hub enforces the standard rules (who may put on which key), by username."""
    direct_dictionary_file: str
    """usrpwd with ``zenoh.direct_endpoints``: the ``user:password`` lines (mocap, ugv)
    the GCS checks on its direct endpoints; "" otherwise."""
    tls: ZenohTls

    def __post_init__(self) -> None:
        if self.mode == "usrpwd":
            if not self.credentials_dir:
                raise ValueError("credentials_dir is required with mode = \"usrpwd\"")
            if not pathlib.Path(self.credentials_dir).is_dir():
                raise ValueError(f"credentials_dir: no such folder {self.credentials_dir!r}")
            _check_file("dictionary_file", self.dictionary_file)
            _check_file("direct_dictionary_file", self.direct_dictionary_file)
            if self.access_control and not self.dictionary_file:
                raise ValueError("access_control needs dictionary_file (rules match the "
                                 "usernames the hub has authenticated)")
        elif self.mode == "none" and self.access_control:
            raise ValueError("access_control needs authentication (mode \"usrpwd\" or \"per_run\")")


class Zenoh(_S):
    """Zenoh endpoints. The GCS listens on ``gcs_listen``; every other node listens on
    ``node_listen`` and connects to ``connect`` (peers then mesh through gossip). With
    per-run credentials every process is a router without listeners except the GCS, the
    hub, so all traffic crosses the hub's authentication and access control."""

    mode: Literal["peer", "client", "router"]
    hub: Literal["gcs", "supervisor", "router"]
    """The process that listens on ``gcs_listen`` (and, with security, holds the
    dictionary and the rules): the GCS, or ``tandem run``'s own watcher, which outlives
    the GCS so the vehicles stay connected while they settle after it has gone; or
    "router": an outside router (``tandem router``, a lab's zenohd) at ``connect``,
    every tandem process its node."""
    gcs_listen: list[str]
    node_listen: list[str]
    connect: list[str]
    direct_endpoints: list[str]
    """``unixsock-stream/PATH`` endpoints where the GCS, when it is not the hub, also
    listens and the mocap and the UGV also connect: their poses and the drive commands
    take one hop instead of two through the hub (tandem run sets one; [] = off)."""
    multicast_scouting: bool
    security: ZenohSecurity

    def __post_init__(self) -> None:
        for ep in self.direct_endpoints:
            # The GCS's access rules tell the hub's link from a direct one by its protocol.
            if not ep.startswith("unixsock-stream/"):
                raise ValueError(f"direct_endpoints: {ep!r}: only unixsock-stream/PATH (same host)")
        if self.direct_endpoints and self.security.mode == "usrpwd" and not self.security.direct_dictionary_file:
            raise ValueError("direct_endpoints with security usrpwd needs security.direct_dictionary_file")
        # ... so the GCS must have no other listener, and its link to the hub must not be
        # a unixsock-stream one (zenoh_security.direct_access_control).
        if self.direct_endpoints and self.node_listen:
            raise ValueError("`node_listen`: must be [] with direct_endpoints (the GCS's access rules would take "
                             "a session on a node_listen endpoint for its link to the hub)")
        if self.direct_endpoints and any(ep.startswith("unixsock-stream/") for ep in self.connect):
            raise ValueError("`connect`: no unixsock-stream endpoint with direct_endpoints (the GCS tells its "
                             "link to the hub from the direct ones by protocol)")
        # hub = "router" with security per_run: `tandem router --config F` writes the
        # credentials and the config its clients use (tandem run refuses to make its own:
        # the router would not know them).
        if self.hub == "router" and not self.connect:
            raise ValueError("`connect`: hub = \"router\" needs the router's endpoint")


class Mavlink(_S):
    gcs_sysid: Annotated[int, msgspec.Meta(ge=1, le=255)]
    gcs_compid: Annotated[int, msgspec.Meta(ge=1, le=255)]
    signing_key_hex: Annotated[str, msgspec.Meta(pattern=r"^([0-9a-fA-F]{64})?$")]
    """32-byte MAVLink 2 signing key as hex; empty: unsigned (unless signing_key_file)."""
    signing_key_file: str
    """A file holding the key (64 hex digits, or 32 raw bytes); a relative path is taken
    from the current working directory. Empty: none. Exclusive with signing_key_hex."""
    heartbeat_timeout_s: Pos
    command_timeout_s: Pos
    command_retries: Annotated[int, msgspec.Meta(ge=0, le=10)]
    setpoint_mode: Literal["attitude", "position"]
    """attitude: SET_ATTITUDE_TARGET from the GCS's position PID (the paper's split);
    position: SET_POSITION_TARGET_LOCAL_NED for stock autopilots' own position loop."""
    vision_hz: Annotated[float, msgspec.Meta(ge=1, le=200)]
    """Rate of VISION_POSITION_ESTIMATE forwarded to each autopilot."""
    vision_path: Literal["gcs", "direct"]
    """gcs: the GCS forwards the poses it fuses; direct: the mocap source sends each UAV
    its pose itself (a dead GCS then leaves the UAV with position)."""
    flavour: Literal["auto", "px4", "ardupilot"]
    """The autopilots' MAVLink flavour as the GCS drives them: auto detects it from each
    HEARTBEAT's autopilot field; px4 / ardupilot forces it (for an autopilot that says
    MAV_AUTOPILOT_GENERIC); a heartbeat naming the other flavour is refused."""

    def __post_init__(self) -> None:
        if self.signing_key_hex and self.signing_key_file:
            raise ValueError("`signing_key_file`: set signing_key_hex or signing_key_file, not both")
        if self.signing_key_file:
            try:
                signing_key("", self.signing_key_file)
            except ValueError as exc:
                raise ValueError(f"`signing_key_file`: {exc}") from None


class Viewer(_S):
    enabled: bool
    host: str
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)]
    controls: Literal["auto", "on", "off"]
    """Start/Land/Stop buttons; auto: on only when bound to loopback."""

