"""Who may join the team's Zenoh network and what each process may publish.

Everything here is zenoh's own machinery, configured, not re-implemented:

- ``transport/auth/usrpwd``: a session presents ``user``/``password``; the node that
  accepts the connection checks them against its ``dictionary_file`` and refuses the
  link otherwise (no credentials, a wrong password: no connection at all).
- ``access_control``: rules by authenticated username, enforced by the node that
  accepted the link, on what it receives from that link (``ingress``).
- ``transport/link/tls``: TLS / mutual TLS on ``tls/`` endpoints.

Topology with per-run credentials (``[zenoh.security] mode = "per_run"``): one process
is the hub (``zenoh.hub``: the GCS for ``tandem sim``; ``tandem run``'s watcher, the
``supervisor``, for ``tandem run``, because it outlives the GCS), a Zenoh *router*
listening on ``gcs_listen`` with the dictionary and the rules; every other process is
a router with no listener that connects to the hub. Routers
route for each other, so every sample between two vehicles crosses the hub, where its
sender's username is known and its put is judged. (Peers would mesh directly with each
other, and every peer would then need the whole dictionary to check the others.) Only
the hub reads the dictionary; each process reads only its own ``<user>.password``.

Users: ``gcs``, ``ugv``, ``mocap``, ``uav-<name>`` per follower; ``viewer`` and
``supervisor`` may only read (``tandem check`` reads as ``viewer``).

With an outside router (``zenoh.hub = "router"``: ``tandem router``, or a lab's
zenohd given the same dictionary and rules) the router is the hub and every tandem
process is its client; the router has no user of its own, it only checks the others.
Its credentials must exist before the run: ``tandem router`` writes them (per_run)
or reads the lab's files (usrpwd).
"""

from __future__ import annotations

import json
import os
import pathlib
import secrets
import tempfile
from typing import Any

from gcs.config import Config, ConfigError, config_from_dict, config_to_dict

ROLES = ("gcs", "ugv", "mocap", "uav", "viewer", "supervisor")
ROUTER = "router"
"""The role of ``tandem router``'s session: always the hub of its network, never a user."""

# Everything but data: subscriptions, queries, liveliness. Allowed for every known user
# in both directions, on the deployment's keys only.
_META_MESSAGES = [
    "declare_subscriber",
    "declare_queryable",
    "query",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]
_DATA_MESSAGES = ["put", "delete"]


def username(role: str, name: str | None = None) -> str:
    """The Zenoh username of a process: its role, or ``uav-<name>`` for a UAV."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r} (one of {', '.join(ROLES)})")
    if role == "uav":
        if not name:
            raise ValueError("role 'uav' needs the UAV's name")
        return f"uav-{name}"
    return role


def usernames(cfg: Config) -> list[str]:
    return ["gcs", "ugv", "mocap", *(username("uav", f.name) for f in cfg.team.followers), "viewer", "supervisor"]


def password_path(credentials_dir: str | pathlib.Path, user: str) -> pathlib.Path:
    return pathlib.Path(credentials_dir) / f"{user}.password"


def read_password(credentials_dir: str | pathlib.Path, user: str) -> str:
    """One user's password (the file's first line). A missing or empty file is an error
    that names it: a process must not silently fall back to no authentication."""
    p = password_path(credentials_dir, user)
    try:
        pw = p.read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise RuntimeError(f"zenoh credentials for user {user!r}: cannot read {p}: {exc}") from None
    if not pw:
        raise RuntimeError(f"zenoh credentials for user {user!r}: {p} is empty")
    return pw


def access_control(cfg: Config) -> dict[str, Any]:
    """zenoh's ``access_control`` block of the hub: puts are denied unless a rule below
    allows them for the sender's username; subscriptions and liveliness are allowed on
    the deployment's keys for every user; everything outside ``tandem/<dep>/**`` is
    denied."""
    root = f"tandem/{cfg.deployment.name}"
    ugv = cfg.ugv.name
    rules: list[dict[str, Any]] = [
        {"id": "meta", "permission": "allow", "flows": ["ingress", "egress"], "messages": _META_MESSAGES,
         "key_exprs": [f"{root}/**"]},
        # The hub hands every sample it accepted to whoever subscribed: reading is not
        # what is protected here, injecting is.
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/**"]},
        {"id": "gcs-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/*/cmd/**", f"{root}/gcs/**"]},
        {"id": "mocap-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/mocap/**"]},
        {"id": "ugv-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/{ugv}/state", f"{root}/sim/{ugv}/**"]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "everyone", "usernames": usernames(cfg)},
        {"id": "gcs", "usernames": ["gcs"]},
        {"id": "mocap", "usernames": ["mocap"]},
        {"id": "ugv", "usernames": ["ugv"]},
    ]
    policies: list[dict[str, Any]] = [
        {"rules": ["meta", "deliver"], "subjects": ["everyone"]},
        {"rules": ["gcs-put"], "subjects": ["gcs"]},
        {"rules": ["mocap-put"], "subjects": ["mocap"]},
        {"rules": ["ugv-put"], "subjects": ["ugv"]},
    ]
    for f in cfg.team.followers:
        user = username("uav", f.name)
        rules.append({"id": f"{user}-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
                      "key_exprs": [f"{root}/sim/{f.name}/**"]})
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"rules": [f"{user}-put"], "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


DIRECT_USERS = ("mocap", "ugv")
"""Who may connect to the GCS's ``zenoh.direct_endpoints`` (its poses, its drive commands)."""


def direct_access_control(cfg: Config) -> dict[str, Any]:
    """zenoh's ``access_control`` block of a GCS with ``direct_endpoints``: the mocap and
    the UGV, authenticated there, may put what the hub lets them put and read what the
    hub delivers (the hub's own rules, for those two users); the link to the hub (the
    only one of another protocol than unixsock-stream: the GCS listens on nothing else)
    carries everything, judged already by the hub. Anything else is denied, so a direct
    user cannot have the GCS relay, under the GCS's name, what the hub refuses it."""
    hub_acl = access_control(cfg)
    keep = {"meta", "deliver", *(f"{u}-put" for u in DIRECT_USERS)}
    rules = [r for r in hub_acl["rules"] if r["id"] in keep]
    rules.append({"id": "hub-link", "permission": "allow", "flows": ["ingress", "egress"],
                  "messages": _META_MESSAGES + _DATA_MESSAGES, "key_exprs": ["**"]})
    protocols = sorted({ep.split("/", 1)[0] for ep in cfg.zenoh.connect} or {"tcp"})
    subjects = [{"id": "direct", "usernames": list(DIRECT_USERS)},
                *({"id": u, "usernames": [u]} for u in DIRECT_USERS),
                {"id": "hub-link", "link_protocols": protocols}]
    policies = [{"rules": ["meta", "deliver"], "subjects": ["direct"]},
                *({"rules": [f"{u}-put"], "subjects": [u]} for u in DIRECT_USERS),
                {"rules": ["hub-link"], "subjects": ["hub-link"]}]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def security_options(cfg: Config, *, role: str, user: str, password: str) -> list[tuple[str, str]]:
    """zenoh config ``(key, JSON text)`` pairs for one process: its credentials, for the
    hub (``zenoh.hub``) also the dictionary and the rules, and TLS when enabled."""
    sec = cfg.zenoh.security
    hub = role in (cfg.zenoh.hub, ROUTER)
    out: list[tuple[str, str]] = []
    if sec.mode != "none" and (user or role == ROUTER):
        usrpwd: dict[str, str] = {"user": user, "password": password} if user else {}
        if hub and sec.dictionary_file:
            usrpwd["dictionary_file"] = str(pathlib.Path(sec.dictionary_file).resolve())
        direct = role == "gcs" and not hub and bool(cfg.zenoh.direct_endpoints) and bool(sec.direct_dictionary_file)
        if direct:  # the GCS checks who connects to its direct endpoints
            usrpwd["dictionary_file"] = str(pathlib.Path(sec.direct_dictionary_file).resolve())
        out.append(("transport/auth/usrpwd", json.dumps(usrpwd)))
        if hub and sec.dictionary_file and sec.access_control:
            out.append(("access_control", json.dumps(access_control(cfg))))
        elif direct and sec.access_control:
            out.append(("access_control", json.dumps(direct_access_control(cfg))))
    tls = sec.tls
    if tls.enabled:
        for key in ("root_ca_certificate", "listen_certificate", "listen_private_key",
                    "connect_certificate", "connect_private_key"):
            path = getattr(tls, key)
            if path:
                out.append((f"transport/link/tls/{key}", json.dumps(str(pathlib.Path(path).resolve()))))
        out.append(("transport/link/tls/enable_mtls", json.dumps(tls.enable_mtls)))
    return out


def _write_secret(path: pathlib.Path, text: str) -> None:
    # Created 0600 from the start (no window in which another user could read it).
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its old mode through O_CREAT


def provision_run_credentials(cfg: Config, out_dir: str | pathlib.Path, *, hub: str = "gcs") -> Config:
    """With ``[zenoh.security] mode = "per_run"``: write fresh random credentials into
    ``out_dir/zenoh/`` (``dictionary.txt`` for the hub, one ``<user>.password`` per
    user; folder 0700, files 0600) and return the config that uses them (mode usrpwd,
    the hub topology: every process a router, only ``hub`` listening; with ``hub =
    "router"``, ``tandem router``'s: every process a client of it). Any other mode:
    ``cfg`` itself, unchanged (a lab's own files, or no security)."""
    if cfg.zenoh.security.mode != "per_run":
        return cfg
    if cfg.zenoh.hub == ROUTER and hub != ROUTER:
        raise ConfigError("<config>", "zenoh.security.mode",
                          "per_run with hub = \"router\": the router checks the credentials it was started with; "
                          "start `tandem router --config F` and give every process the config it writes")
    zdir = pathlib.Path(out_dir).resolve() / "zenoh"
    zdir.mkdir(parents=True, exist_ok=True)
    os.chmod(zdir, 0o700)
    lines = []
    for user in usernames(cfg):
        pw = secrets.token_urlsafe(24)  # 192 bits
        _write_secret(password_path(zdir, user), pw + "\n")
        lines.append(f"{user}:{pw}\n")
    dictionary = zdir / "dictionary.txt"
    _write_secret(dictionary, "".join(lines))
    direct_dictionary = ""
    if hub == "supervisor":
        # The mocap and the UGV also connect straight to the GCS (zenoh.direct_endpoints):
        # a pose and a drive command take one hop, not two through the hub (issue 12).
        direct_dictionary = str(zdir / "direct_dictionary.txt")
        _write_secret(pathlib.Path(direct_dictionary), "".join(l for l in lines if l.split(":", 1)[0] in DIRECT_USERS))
    d = config_to_dict(cfg)
    z = d["zenoh"]
    # An outside router routes for its clients; a tandem hub needs every process to be
    # a router so that their samples cross it (module docstring).
    z["mode"] = "client" if hub == ROUTER else "router"
    z["hub"] = hub
    z["node_listen"] = []
    z["security"]["mode"] = "usrpwd"
    z["security"]["credentials_dir"] = str(zdir)
    z["security"]["dictionary_file"] = str(dictionary)
    z["security"]["direct_dictionary_file"] = direct_dictionary
    z["direct_endpoints"] = [f"unixsock-stream/{_socket_path(zdir)}"] if direct_dictionary else []
    return config_from_dict(d, source="<run config>")


def _socket_path(zdir: pathlib.Path) -> str:
    """The GCS's direct socket in the run's zenoh/ folder (0700), or in the temporary
    folder when that path is longer than a Unix socket's 108 bytes allow."""
    p = zdir / "gcs.sock"
    if len(str(p)) < 100:
        return str(p)
    return str(pathlib.Path(tempfile.gettempdir()) / f"tandem-{secrets.token_hex(6)}.sock")
