"""``python -m vehicles_sim {uav,ugv,mocap} --config F``: one simulated vehicle process."""

from __future__ import annotations

import importlib
import sys

NODES = {
    "uav": "vehicles_sim.nodes.uav_node",
    "ugv": "vehicles_sim.nodes.ugv_node",
    "mocap": "vehicles_sim.nodes.mocap_node",
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in NODES:
        print(f"usage: python -m vehicles_sim {{{','.join(NODES)}}} --config F [options]", file=sys.stderr)
        return 2
    module = importlib.import_module(NODES[argv[0]])
    return module.main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
