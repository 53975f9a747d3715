"""``tandem router [--config F] [--listen ENDPOINT] [--out DIR]``: a Zenoh router for a
lab without zenohd.

It is zenoh's own router mode (``zenoh.open`` with ``mode = "router"``), not a relay of
ours: the router routes between its clients. It listens on ``--listen`` (default: the
config's ``gcs_listen``), connects nowhere, scouts nothing, and stays up until Ctrl-C or
SIGTERM.

It is the hub of its network (:mod:`gcs.adapters.zenoh_security`): with ``[zenoh.security]
mode = "per_run"`` it writes fresh credentials into ``DIR/zenoh/`` and checks every
client against them, enforcing the same put rules by username as ``tandem run``'s hub;
with ``usrpwd`` it uses the lab's files; with ``none`` it checks nothing, so it refuses
(exit 2, one line) to listen anywhere but loopback unless ``--insecure`` is given: an
unauthenticated router on the lab's network lets anyone publish drive commands. So does
``access_control = false`` (with per_run or usrpwd): every user could then put anything. Either way it
writes ``DIR/config.toml``, the config every tandem process then uses: ``hub =
"router"``, ``mode = "client"``, ``connect`` at this router (a wildcard listen address
is written as 127.0.0.1: on another host, put the router's address there).
"""

from __future__ import annotations

import ipaddress
import pathlib
import sys
import threading

from gcs.config import Config, config_from_dict, config_to_dict, save_config
from gcs.processes.runtime import Realtime, realtime


def _connect_endpoint(listen: str) -> str:
    """Where a client on this host reaches an endpoint the router listens on."""
    proto, _, addr = listen.partition("/")
    host, _, port = addr.rpartition(":")
    if host in ("0.0.0.0", "[::]", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when a Zenoh endpoint (``tcp/127.0.0.1:7447``, ``udp/[::1]:7447``) listens on
    loopback only; a wildcard, a hostname other than localhost, or an interface address
    is not."""
    _, _, addr = endpoint.partition("/")
    addr = addr.split("#", 1)[0]  # zenoh endpoint options (#iface=...) are not the host
    host = addr.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def client_config(cfg: Config, listen: list[str], out_dir: pathlib.Path) -> Config:
    """The config of this router's clients: every process a client of the router, with
    its credentials (fresh ones written into ``out_dir/zenoh`` for per_run). A config
    that already names the router (``hub = "router"``) keeps its ``connect`` (the
    router's address as the other hosts reach it); else the clients connect to
    ``listen``."""
    from gcs.adapters.zenoh_security import ROUTER, provision_run_credentials

    d = config_to_dict(cfg)
    z = d["zenoh"]
    if cfg.zenoh.hub != ROUTER:
        z["connect"] = [_connect_endpoint(e) for e in listen]
    z["gcs_listen"] = list(listen)
    z["node_listen"] = []
    z["hub"] = ROUTER
    z["mode"] = "client"
    return provision_run_credentials(config_from_dict(d, source="<router config>"), out_dir, hub=ROUTER)


def serve(cfg: Config, *, listen: list[str], out_dir: pathlib.Path, stop: threading.Event,
          on_ready=None, insecure: bool = False) -> int:
    """Run the router until ``stop`` is set; returns the exit status (2: refused to
    listen unauthenticated beyond loopback without ``insecure``, or cannot listen)."""
    exposed = [e for e in listen if not is_loopback_endpoint(e)]
    sec = cfg.zenoh.security
    if sec.mode == "none" and exposed and not insecure:
        print(f"tandem router: refusing to listen on {', '.join(exposed)} with [zenoh.security] mode = \"none\" "
              "(anyone on that network could command the vehicles): listen on 127.0.0.1, use mode = "
              "\"per_run\" or \"usrpwd\", or pass --insecure", file=sys.stderr, flush=True)
        return 2
    # Authentication without access rules lets every user put anything: the read-only
    # viewer's credentials would drive the UGV.
    if sec.mode != "none" and not sec.access_control and exposed and not insecure:
        print(f"tandem router: refusing to listen on {', '.join(exposed)} with [zenoh.security] access_control = "
              "false (any user, the read-only viewer too, could command the vehicles): listen on 127.0.0.1, set "
              "access_control = true, or pass --insecure", file=sys.stderr, flush=True)
        return 2
    out_dir.mkdir(parents=True, exist_ok=True)
    clients = client_config(cfg, listen, out_dir)
    path = save_config(clients, out_dir / "config.toml")
    with realtime(cfg.realtime.priority, prog="tandem router") as rt:
        return _serve(clients, listen, path, stop, on_ready, rt)


def _serve(clients: Config, listen: list[str], path: pathlib.Path, stop: threading.Event, on_ready,
           rt: Realtime) -> int:
    import zenoh

    from gcs.adapters.bus import router_settings

    try:
        session = zenoh.open(router_settings(clients, listen=tuple(listen)).to_zenoh())
    except zenoh.ZError as exc:
        # An endpoint that cannot be opened (a port in use) is a configuration error.
        print(f"tandem router: cannot listen on {', '.join(listen)}: {exc}", file=sys.stderr, flush=True)
        return 2
    with session:
        sec = clients.zenoh.security
        auth = "no authentication" if sec.mode == "none" else f"users checked against {sec.dictionary_file}"
        print(f"router up: listening on {', '.join(listen)} ({auth}); every process joins with --config {path}",
              flush=True)
        if on_ready is not None:
            on_ready(clients, path)
        rt.start()  # Zenoh's threads route under it; the waiting thread only waits
        stop.wait()
    print("router: stopped", flush=True)
    return 0


def cmd_router(args) -> int:
    from gcs.adapters.recorder import default_run_dir
    from gcs.config import load_config
    from gcs.processes.runtime import install_stop_signals

    cfg = load_config(args.config)
    listen = [args.listen] if args.listen else list(cfg.zenoh.gcs_listen)
    out = args.out or default_run_dir("runs/router")
    return serve(cfg, listen=listen, out_dir=out, stop=install_stop_signals(),
                 insecure=getattr(args, "insecure", False))
