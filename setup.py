"""Optional compiled build of the hot simulation / station modules (issue 12).

Why: ``tandem simulate`` (and every sweep, bench and sim test) spends its time in the
500 Hz loop of the plant, the simulated autopilot and the station: pure-Python float
code, which mypyc compiles to C. Measured: ~4x the real-time factor (default scenario
~50x -> ~200x real time; README "Compiled build"), with bit-identical results
(tests/sim/test_golden_metrics.py pins them).

``pip install [-e] .`` compiles the modules in ``gcs.native.COMPILED`` with
mypyc into one shared library plus a small extension beside each ``.py`` (the ``.py``
files stay: they are the pure-Python fallback). No compiler, a mypyc error or
``TANDEM_PURE=1`` at build time gives the same package, pure Python. A successful build
writes ``vehicles_sim/_native_manifest.json`` (the sha256 of every compiled source)
beside the library; at run time ``gcs.native`` loads the compiled modules only
if every source still matches it, else all of them from their ``.py``.
Everything else is in pyproject.toml.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys

from setuptools import setup
from setuptools.command.build_ext import build_ext

HERE = os.path.dirname(os.path.abspath(__file__))


def _native():
    """gcs/native.py by path (importing the package would run its guard)."""
    spec = importlib.util.spec_from_file_location("_tandem_native_build", os.path.join(HERE, "gcs", "native.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


NATIVE = _native()
COMPILED = list(NATIVE.COMPILED)
SOURCES: dict[str, str] = {}
"""sha256 of every compiled source as mypyc read it: the manifest's content."""


class OptionalBuildExt(build_ext):
    """A failed compile is a warning and a pure-Python install, not a failed install.

    All or nothing: the per-module extensions are stubs that import the one shared
    library, so after any failure every extension already built is removed again
    (a stub without its library would break the import of its module). A success
    writes the manifest the run-time guard checks (gcs/native.py)."""

    def _manifest_path(self) -> str:
        lib = self.get_ext_fullpath(NATIVE.LIBRARY)
        return os.path.join(os.path.dirname(lib), os.path.basename(NATIVE.MANIFEST))

    def run(self) -> None:
        if not self.extensions:
            return
        inplace = self.inplace
        try:
            super().run()
        except Exception as exc:  # no compiler (CCompilerError, PlatformError, ...)
            # The build folder and, for an editable (in-place) build, the source tree.
            for where in (False, True) if inplace else (False,):
                self.inplace = where
                for path in [self.get_ext_fullpath(ext.name) for ext in self.extensions] + [self._manifest_path()]:
                    if os.path.exists(path):
                        os.remove(path)
            self.inplace = inplace
            self.extensions = []
            print(f"tandem: compiled modules not built ({exc}); installing pure Python", file=sys.stderr)
            return
        import mypy.version

        doc = {
            "mypy": mypy.version.__version__,
            "python": sys.version.split()[0],
            "sources": SOURCES,
        }
        with open(self._manifest_path(), "w") as f:
            json.dump(doc, f, indent=1, sort_keys=True)
            f.write("\n")

    def get_outputs(self) -> list[str]:
        # The manifest ships with the library (wheels, non-editable installs).
        outputs = super().get_outputs()
        return [*outputs, self._manifest_path()] if self.extensions else outputs


def ext_modules() -> list:
    if os.environ.get("TANDEM_PURE", "") not in ("", "0"):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        return []
    # Hashed before mypyc reads them: an edit made while the build runs leaves it stale.
    SOURCES.update({rel: NATIVE.sha256_of(os.path.join(HERE, rel)) for rel in COMPILED})
    try:
        # One shared library (calls between the modules stay native), inside the
        # vehicles_sim package rather than a top-level <hash>__mypyc module.
        exts = mypycify(COMPILED, opt_level="3", group_name=NATIVE.GROUP)
    except BaseException as exc:  # a mypy/mypyc error (mypyc exits via SystemExit): stay pure
        print(f"tandem: mypyc failed ({exc!r}); installing pure Python", file=sys.stderr)
        return []
    for ext in exts:
        # Bit-identical results to the interpreter (the golden metrics): no fused
        # multiply-add contraction (GCC contracts by default where FMA exists, e.g.
        # aarch64 or -march=native), no -ffast-math style reassociation.
        ext.extra_compile_args = [*(ext.extra_compile_args or []), "-ffp-contract=off"]
    return exts


setup(ext_modules=ext_modules(), cmdclass={"build_ext": OptionalBuildExt})
