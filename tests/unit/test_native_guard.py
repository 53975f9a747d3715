"""The compiled build's guard (gcs/native.py): compiled only with a library and
a manifest that every compiled source still matches; pure Python otherwise, all or nothing."""

from __future__ import annotations

import importlib.machinery
import json
import pathlib
import sys

import pytest

from gcs import native

SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def build_tree(root: pathlib.Path, *, library: bool = True, manifest: bool = True) -> None:
    """A fake install: every compiled source, the shared library, the manifest."""
    for rel in native.COMPILED:
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"# {rel}\nVALUE = {rel!r}\n")
    if library:
        (root / "vehicles_sim" / (native.LIBRARY.rsplit(".", 1)[1] + SUFFIX)).write_bytes(b"\x7fELF")
    if manifest:
        sources = {rel: native.sha256_of(str(root / rel)) for rel in native.COMPILED}
        (root / native.MANIFEST).write_text(json.dumps({"sources": sources}))


def test_fresh_build_is_compiled(tmp_path):
    build_tree(tmp_path)
    assert native.decide(str(tmp_path), {}) == "compiled"
    assert native.decide(str(tmp_path), {"TANDEM_PURE": "0"}) == "compiled"


def test_tandem_pure_wins_over_a_fresh_build(tmp_path):
    build_tree(tmp_path)
    assert native.decide(str(tmp_path), {"TANDEM_PURE": "1"}) == "pure: TANDEM_PURE"


@pytest.mark.parametrize("missing", ["library", "manifest"])
def test_no_library_or_no_manifest_is_not_built(tmp_path, missing):
    build_tree(tmp_path, **{missing: False})
    assert native.decide(str(tmp_path), {}) == "pure: not built"


def test_a_corrupt_manifest_is_not_built(tmp_path):
    build_tree(tmp_path)
    (tmp_path / native.MANIFEST).write_text("{not json")
    assert native.decide(str(tmp_path), {}) == "pure: not built"


def test_an_edited_source_is_stale_and_names_the_first_changed_file(tmp_path):
    build_tree(tmp_path)
    first, later = native.COMPILED[3], native.COMPILED[-1]
    for rel in (later, first):
        with open(tmp_path / rel, "a") as f:
            f.write("# edited\n")
    assert native.decide(str(tmp_path), {}) == f"pure: stale ({first})"


def test_a_module_added_to_the_list_after_the_build_is_stale(tmp_path):
    build_tree(tmp_path)
    doc = json.loads((tmp_path / native.MANIFEST).read_text())
    del doc["sources"][native.COMPILED[-1]]
    (tmp_path / native.MANIFEST).write_text(json.dumps(doc))
    assert native.decide(str(tmp_path), {}) == f"pure: stale ({native.COMPILED[-1]})"


def test_the_source_finder_loads_every_compiled_module_from_its_py(tmp_path):
    build_tree(tmp_path)
    finder = native._SourceFinder(str(tmp_path))
    assert set(finder.paths) == {native.module_name(rel) for rel in native.COMPILED}
    for rel in native.COMPILED:
        spec = finder.find_spec(native.module_name(rel))
        assert spec.origin == str(tmp_path / rel)
        assert isinstance(spec.loader, importlib.machinery.SourceFileLoader)
    assert finder.find_spec("gcs.cli") is None  # not compiled: the usual finders
    assert finder.find_spec("gcs.native") is None


def test_the_list_matches_the_tree():
    root = pathlib.Path(native.ROOT)
    assert all((root / rel).is_file() for rel in native.COMPILED)
    assert "gcs/native.py" not in native.COMPILED  # the guard itself stays Python


def test_this_process_has_decided_and_reports_one_mode():
    m = native.mode()
    assert m == "compiled" or m.startswith(("pure: TANDEM_PURE", "pure: not built", "pure: stale ("))
    import vehicles_sim.uav

    compiled_file = not vehicles_sim.uav.__file__.endswith(".py")
    assert compiled_file == (m == "compiled")
    if m != "compiled":
        assert isinstance(sys.meta_path[0], native._SourceFinder) or any(
            isinstance(f, native._SourceFinder) for f in sys.meta_path
        )
