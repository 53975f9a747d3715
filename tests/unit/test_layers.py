"""The layers hold: the pure core imports no adapter, process or simulator, and no
transport; the simulator's models import no transport. Read from the source (ast), so
an import inside a function counts too."""

import ast
import pathlib

import pytest

pytestmark = pytest.mark.unit

ROOT = pathlib.Path(__file__).resolve().parents[2]
TRANSPORT = {"zenoh", "pymavlink", "socket", "select", "threading", "subprocess", "viser", "asyncio", "motioncapture"}


def _imports(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def _modules(folder: str) -> list[pathlib.Path]:
    files = sorted((ROOT / folder).rglob("*.py"))
    assert files, folder
    return files


def _offending(files, forbidden_prefixes) -> list[str]:
    bad = []
    for f in files:
        for mod in _imports(f):
            if any(mod == p or mod.startswith(p + ".") for p in forbidden_prefixes):
                bad.append(f"{f.relative_to(ROOT)} imports {mod}")
    return bad


def test_core_imports_no_adapter_process_simulator_or_transport():
    bad = _offending(_modules("gcs/core"), {"gcs.adapters", "gcs.processes", "gcs.cli", "vehicles_sim", *TRANSPORT})
    assert bad == []


def test_simulator_models_and_autopilot_import_no_transport():
    files = _modules("vehicles_sim/models") + _modules("vehicles_sim/autopilot")
    files += [ROOT / "vehicles_sim" / "uav.py", ROOT / "vehicles_sim" / "ugv.py"]
    # The PX4 mode numbers come from the one flavour table (gcs/adapters/links/flavours.py:
    # tables, no sockets, outside the link's package), which both sides of the wire read.
    bad = _offending(
        files, {"gcs.processes", "gcs.adapters.bus", "gcs.adapters.links.mavlink", "vehicles_sim.nodes", *TRANSPORT}
    )
    assert bad == []


def test_gcs_imports_the_simulator_only_in_its_simulate_wiring():
    allowed = {ROOT / "gcs" / "cli.py", ROOT / "gcs" / "api.py", ROOT / "gcs" / "processes" / "bench.py"}
    files = [f for f in ROOT.joinpath("gcs").rglob("*.py") if f not in allowed]
    assert _offending(files, {"vehicles_sim"}) == []


def test_the_checker_sees_a_violation(tmp_path):
    """The walk is not vacuous: a core-like module that imports zenoh is reported."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    import zenoh\n    from gcs.adapters.bus import Bus\n")
    assert sorted(_imports(f)) == ["gcs.adapters.bus", "zenoh"]


def _module_graph() -> dict[str, set[str]]:
    mods = {}
    for f in [*ROOT.joinpath("gcs").rglob("*.py"), *ROOT.joinpath("vehicles_sim").rglob("*.py")]:
        name = ".".join(f.relative_to(ROOT).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = f
    graph: dict[str, set[str]] = {}
    for name, f in mods.items():
        deps = set()
        for node in ast.parse(f.read_text()).body:  # module level: what runs at import
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                subs = {f"{node.module}.{a.name}" for a in node.names} & mods.keys()
                # `from pkg import submodule` depends on the submodule, not on pkg's body
                deps |= subs or ({node.module} & mods.keys())
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names} & mods.keys()
        graph[name] = deps - {name}
    return graph


def test_no_import_cycles():
    graph = _module_graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(u, path):
        state[u] = 1
        path.append(u)
        for v in graph[u]:
            if state.get(v) == 1:
                cycles.append(path[path.index(v):] + [v])
            elif v not in state:
                visit(v, path)
        path.pop()
        state[u] = 2

    for m in graph:
        if m not in state:
            visit(m, [])
    assert cycles == []
