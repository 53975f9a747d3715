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

import contextlib
import json
import os
import pathlib
import secrets
import shutil
import tempfile
from typing import Any

from gcs.config import Config, ConfigError, config_from_dict, config_to_dict

ROLES = ("gcs", "ugv", "mocap", "uav", "viewer", "supervisor")
ROUTER = "router"
"""The role of ``tandem router``'s session: always the hub of its network, never a user."""

# Reading: subscriptions and liveliness subscriptions (with their history query).
# Allowed for every known user in both directions, on the deployment's keys only.
# Queryables, queries and replies are allowed to nobody: no tandem process declares a
# queryable, and a reply is a way to answer for another node.
_READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
# A liveliness token says "this node is up" (a UGV counts alive while its token exists,
# gcs/adapters/zenoh_links.py): each user may declare only its own nodes' tokens
# (alive_nodes), and the hub hands every token it accepted to every user.
_TOKEN_MESSAGES = ["liveliness_token"]
_META_MESSAGES = _READ_MESSAGES + _TOKEN_MESSAGES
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


# The Bus node names each user's processes open (Bus(..., node=...)): the keys
# ``tandem/<dep>/alive/<node>`` whose liveliness token that user may declare.
# tests/unit/test_zenoh_config.py checks every Bus in gcs/ and vehicles_sim/ against it.
_FIXED_NODES = {
    "gcs": ("gcs", "check"),  # `tandem check` in the GCS's place (hub = "gcs") is the gcs user
    "mocap": ("mocap", "mocap-bridge", "mocap-faulty"),  # mocap_node, mocap_bridge, --inject's faulty mocap
    "viewer": ("check",),  # `tandem check` as a read-only node
    "supervisor": ("supervisor",),
}


def alive_nodes(cfg: Config, user: str) -> tuple[str, ...]:
    """The nodes whose liveliness token a user may declare: the UGV's name for ``ugv``,
    the follower's name for ``uav-<name>``, the fixed node names of the other roles."""
    if user == "ugv":
        return (cfg.ugv.name,)
    if user.startswith("uav-"):
        return (user[len("uav-"):],)
    return _FIXED_NODES.get(user, ())


def _token_rule(cfg: Config, user: str) -> dict[str, Any]:
    root = f"tandem/{cfg.deployment.name}"
    return {"id": f"{user}-alive", "permission": "allow", "flows": ["ingress"], "messages": _TOKEN_MESSAGES,
            "key_exprs": [f"{root}/alive/{node}" for node in alive_nodes(cfg, user)]}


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
    allows them for the sender's username; subscriptions are allowed on the deployment's
    keys for every user; a liveliness token only on ``alive/<node>`` of the sender's own
    nodes (:func:`alive_nodes`); everything outside ``tandem/<dep>/**`` is denied."""
    root = f"tandem/{cfg.deployment.name}"
    ugv = cfg.ugv.name
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": _READ_MESSAGES,
         "key_exprs": [f"{root}/**"]},
        # The hub hands every sample and token it accepted to whoever subscribed: reading
        # is not what is protected here, injecting is.
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _DATA_MESSAGES + _TOKEN_MESSAGES,
         "key_exprs": [f"{root}/**"]},
        {"id": "gcs-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/*/cmd/**", f"{root}/gcs/**"]},
        {"id": "mocap-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/mocap/**"]},
        {"id": "ugv-put", "permission": "allow", "flows": ["ingress"], "messages": _DATA_MESSAGES,
         "key_exprs": [f"{root}/{ugv}/state", f"{root}/sim/{ugv}/**"]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "everyone", "usernames": usernames(cfg)}]
    policies: list[dict[str, Any]] = [{"rules": ["read", "deliver"], "subjects": ["everyone"]}]
    for f in cfg.team.followers:
        rules.append({"id": f"{username('uav', f.name)}-put", "permission": "allow", "flows": ["ingress"],
                      "messages": _DATA_MESSAGES, "key_exprs": [f"{root}/sim/{f.name}/**"]})
    put_rules = {r["id"] for r in rules}
    for user in usernames(cfg):
        rules.append(_token_rule(cfg, user))
        subjects.append({"id": user, "usernames": [user]})
        own = [f"{user}-alive"] + ([f"{user}-put"] if f"{user}-put" in put_rules else [])
        policies.append({"rules": own, "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


DIRECT_USERS = ("mocap", "ugv")
"""Who may connect to the GCS's ``zenoh.direct_endpoints`` (its poses, its drive commands)."""


def direct_access_control(cfg: Config) -> dict[str, Any]:
    """zenoh's ``access_control`` block of a GCS with ``direct_endpoints``: the mocap and
    the UGV, authenticated there, may put and declare liveliness tokens as the hub lets
    them, and read what the hub delivers (the hub's own rules, for those two users); the
    link to the hub carries everything, judged already by the hub. Anything else is
    denied, so a direct user cannot have the GCS relay, under the GCS's name, what the
    hub refuses it.

    The hub's link is told apart by its protocol (the GCS cannot authenticate the hub:
    usrpwd checks only who opens a link). That is sound because the GCS then listens
    only on its unixsock-stream direct endpoints (:func:`gcs.adapters.bus.zenoh_settings`)
    and the config refuses ``node_listen``, multicast scouting or a unixsock-stream
    ``connect`` beside ``direct_endpoints`` (``gcs.config.Zenoh``): every link of another
    protocol is one the GCS opened itself, to ``connect``, the hub."""
    root = f"tandem/{cfg.deployment.name}"
    hub_acl = access_control(cfg)
    keep = {"read", "deliver", *(f"{u}-put" for u in DIRECT_USERS), *(f"{u}-alive" for u in DIRECT_USERS)}
    rules = [r for r in hub_acl["rules"] if r["id"] in keep]
    rules.append({"id": "hub-link", "permission": "allow", "flows": ["ingress", "egress"],
                  "messages": _META_MESSAGES + _DATA_MESSAGES, "key_exprs": [f"{root}/**"]})
    protocols = sorted({ep.split("/", 1)[0] for ep in cfg.zenoh.connect} or {"tcp"})
    subjects = [{"id": "direct", "usernames": list(DIRECT_USERS)},
                *({"id": u, "usernames": [u]} for u in DIRECT_USERS),
                {"id": "hub-link", "link_protocols": protocols}]
    policies = [{"rules": ["read", "deliver"], "subjects": ["direct"]},
                *({"rules": [f"{u}-put", f"{u}-alive"], "subjects": [u]} for u in DIRECT_USERS),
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


_SOCKET_FOLDER_PREFIX = "tandem-zenoh-"


def _socket_path(zdir: pathlib.Path) -> str:
    """The GCS's direct socket in the run's zenoh/ folder (0700), or, when that path is
    longer than a Unix socket's sun_path allows (108 bytes), in a fresh private folder
    (``tempfile.mkdtemp``: 0700, whatever the umask gives the socket itself) that
    :func:`remove_socket_folder` removes at the end of the run."""
    p = zdir / "gcs.sock"
    if len(str(p)) < 100:
        return str(p)
    return str(pathlib.Path(tempfile.mkdtemp(prefix=_SOCKET_FOLDER_PREFIX)) / "gcs.sock")


def socket_folder(cfg: Config) -> pathlib.Path | None:
    """The private temporary folder :func:`provision_run_credentials` made for the direct
    socket, or None (no direct endpoint, or its socket is in the run's zenoh/ folder)."""
    for ep in cfg.zenoh.direct_endpoints:
        folder = pathlib.Path(ep.split("/", 1)[1]).parent
        if folder.name.startswith(_SOCKET_FOLDER_PREFIX) and folder.parent == pathlib.Path(tempfile.gettempdir()):
            return folder
    return None


def remove_socket_folder(cfg: Config) -> None:
    """Remove the socket's temporary folder, if the run has one (whoever provisioned the
    run calls this when it ends; the GCS's zenoh has removed the socket by then)."""
    folder = socket_folder(cfg)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def socket_folder_removed(cfg: Config):
    """``with socket_folder_removed(run_cfg):`` around a run: its socket folder, if any,
    is removed when the block ends, however it ends (put it outermost, so the GCS that
    listened there has closed first)."""
    try:
        yield
    finally:
        remove_socket_folder(cfg)
