"""The compiled build's guard: run the mypyc-compiled modules only when they match their source.

``pip install [-e] .`` may compile the hot simulation/station modules (:data:`COMPILED`)
with mypyc into one shared library, ``vehicles_sim/_tandem_native__mypyc*.so``, plus one small
extension per module beside its ``.py`` (setup.py). The build writes a manifest beside
the library, ``vehicles_sim/_native_manifest.json``, with the sha256 of every compiled
source. Python prefers an extension to the ``.py`` beside it, so after an edit of a
compiled module an editable install would go on running the old native code.

:func:`install` (the first thing ``gcs/__init__.py`` and ``vehicles_sim/__init__.py``
do) decides once per process, before any compiled module is imported:

- ``"compiled"``: the library is there and every compiled source hashes as in the
  manifest: the extensions load as usual;
- ``"pure: TANDEM_PURE"`` (``TANDEM_PURE=1`` set), ``"pure: not built"`` (no library or
  no manifest) or ``"pure: stale (<file>)"`` (a compiled source changed since the build;
  a warning names it and the rebuild command once, on stderr): a ``sys.meta_path``
  finder loads EVERY compiled module from its ``.py``.

All or nothing: compiled modules call each other through bindings made at build time,
so one fresh ``.py`` among stale native modules would run a mixture of old and new code.
:func:`mode` says which one this process runs (``tandem bench --json`` records it).

Standard library only, and cheap (hashing ~0.4 MB of source, about a millisecond).
This module itself is never compiled.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Mapping

# The modules setup.py compiles (paths relative to the folder holding gcs/ and
# vehicles_sim/). The single list: setup.py reads it from here.
COMPILED: tuple[str, ...] = (
    # vehicles: the RK4 plant and its airframe, wind, sensors, the car, the autopilot
    "vehicles_sim/models/airframe.py",
    "vehicles_sim/models/quadrotor.py",
    "vehicles_sim/models/wind.py",
    "vehicles_sim/models/noise.py",
    "vehicles_sim/models/mocap.py",
    "vehicles_sim/models/bicycle.py",
    "vehicles_sim/uav.py",
    "vehicles_sim/ugv.py",
    "vehicles_sim/autopilot/state.py",
    "vehicles_sim/autopilot/ardupilot.py",
    "vehicles_sim/autopilot/estimate.py",
    "vehicles_sim/autopilot/control.py",
    "vehicles_sim/autopilot/commander.py",
    "vehicles_sim/autopilot/types.py",
    "vehicles_sim/autopilot/px4_params.py",
    "vehicles_sim/autopilot/ardupilot_params.py",
    "vehicles_sim/inprocess.py",
    # station: estimation, the controllers, the mission, the score, one cycle
    "gcs/core/estimation.py",
    "gcs/core/station.py",
    "gcs/core/frames.py",
    "gcs/core/metrics.py",
    "gcs/core/mission.py",
    "gcs/core/control/position.py",
    "gcs/core/control/path.py",
    "gcs/core/control/speed_profile.py",
    "gcs/core/control/pure_pursuit.py",
    "gcs/core/control/speed.py",
    "gcs/core/control/formation.py",
    "gcs/core/control/steering.py",
    "gcs/core/control/fuzzy_model.py",
    "gcs/core/control/fuzzy_pdc.py",
    "gcs/processes/driver.py",
)

GROUP = "vehicles_sim._tandem_native"
"""setup.py's mypyc group_name: the shared library is this plus ``__mypyc``."""
LIBRARY = GROUP + "__mypyc"
"""The shared library's module name (``vehicles_sim/_tandem_native__mypyc*.so``)."""
MANIFEST = "vehicles_sim/_native_manifest.json"
"""Written by setup.py after a successful compile; gitignored."""
REBUILD = "pip install -e . --no-deps"
"""What rebuilds the library in place after an edit (setup.py); TANDEM_PURE=1 silences."""
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
"""The folder holding gcs/ and vehicles_sim/ (the checkout, or site-packages)."""

_mode: str | None = None


def module_name(path: str) -> str:
    """``"gcs/core/frames.py"`` -> ``"gcs.core.frames"``."""
    return path[: -len(".py")].replace("/", ".")


def sha256_of(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def library_present(root: str) -> bool:
    folder, stem = os.path.join(root, "vehicles_sim"), LIBRARY.rsplit(".", 1)[1]
    return any(os.path.exists(os.path.join(folder, stem + suffix)) for suffix in importlib.machinery.EXTENSION_SUFFIXES)


def decide(root: str, environ: Mapping[str, str]) -> str:
    """The mode for the tree at ``root``: ``"compiled"`` or ``"pure: <why>"`` (see the module docstring)."""
    if environ.get("TANDEM_PURE", "") not in ("", "0"):
        return "pure: TANDEM_PURE"
    try:
        with open(os.path.join(root, MANIFEST)) as f:
            sources = json.load(f)["sources"]
    except (OSError, ValueError, KeyError, TypeError):
        return "pure: not built"
    if not library_present(root):
        return "pure: not built"
    for rel in COMPILED:  # the list this source tree compiles, in its order
        try:
            fresh = sources.get(rel) == sha256_of(os.path.join(root, rel))
        except OSError:
            fresh = False
        if not fresh:
            return f"pure: stale ({rel})"
    return "compiled"


class _SourceFinder:
    """Finds every compiled module as its ``.py`` (ahead of the extension beside it)."""

    def __init__(self, root: str) -> None:
        self.paths = {module_name(rel): os.path.join(root, rel) for rel in COMPILED}

    def find_spec(self, fullname, path=None, target=None):
        file = self.paths.get(fullname)
        if file is None:
            return None
        return importlib.util.spec_from_file_location(
            fullname, file, loader=importlib.machinery.SourceFileLoader(fullname, file)
        )


def install(root: str = ROOT, environ: Mapping[str, str] = os.environ) -> str:
    """Decide this process's mode once and, unless compiled, put :class:`_SourceFinder` first."""
    global _mode
    if _mode is not None:
        return _mode
    _mode = decide(root, environ)
    if _mode != "compiled":
        sys.meta_path.insert(0, _SourceFinder(root))
        if _mode.startswith("pure: stale"):
            changed = _mode[len("pure: stale (") : -1]
            print(
                f"tandem: {changed} changed since the compiled build; running every compiled "
                f"module as pure Python (slower). Rebuild: `{sys.executable} -m {REBUILD}` in {root} "
                f"(or set TANDEM_PURE=1 to run pure Python without this warning).",
                file=sys.stderr,
            )
    return _mode


def mode() -> str:
    """``"compiled"`` | ``"pure: TANDEM_PURE"`` | ``"pure: stale (<file>)"`` | ``"pure: not built"``."""
    return install()
