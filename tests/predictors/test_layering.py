"""The layering rule for the built-in predictors: like a third party's, they import nothing
from pedbench but :mod:`benchmark.protocol` (and their own package), and their errors derive
from :class:`benchmark.protocol.PredictorError`, which the command line prints as one
sentence. Across all of ``benchmark`` and ``predictors``, no module imports another's
private (underscored) name: what a second module needs is public where it lives.

Inside ``predictors`` the top level holds the entry-point modules only, and what they are
built from lives in ``predictors.models``, which imports no entry-point module but the
constant-velocity baseline; an entry-point module imports another only where it builds on
it (:data:`BUILDS_ON`)."""

from __future__ import annotations

import ast
import importlib
import inspect
import tomllib
from pathlib import Path

import pytest

from benchmark.cli import main
from benchmark.protocol import PredictorError

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "predictors"
MODULES = sorted(PACKAGE.rglob("*.py"))
SOURCES = sorted([*PACKAGE.rglob("*.py"), *(ROOT / "benchmark").rglob("*.py")])


def _pedbench_imports(path: Path) -> set[str]:
    """Every module of ``benchmark`` that ``path`` imports, at any depth of the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "benchmark":  # from benchmark import x
                found.update(f"benchmark.{alias.name}" for alias in node.names)
            else:
                found.add(node.module)
    return {m for m in found if m.split(".")[0] == "benchmark"}


def _ids(path: Path) -> str:
    return str(path.relative_to(PACKAGE))


#: The entry-point modules each entry-point module may import: ``da`` extends constant
#: velocity, ``app_net`` warm-starts from the ``dipa`` predictor it requires.
BUILDS_ON = {"cv": set(), "da": {"predictors.cv"}, "dipa": set(), "app_pose": set(),
             "app_net": {"predictors.dipa"}}
#: The entry-point modules ``predictors.models`` may import: the mean-mode gain is measured
#: against the constant-velocity path.
MODELS_USE = {"predictors.cv"}


def _entry_points() -> dict[str, str]:
    """name -> ``module:attribute`` of pedbench's own ``pedbench.predictors`` entry points."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    return dict(project["entry-points"]["pedbench.predictors"])


def _predictor_imports(path: Path) -> set[str]:
    """Every module of ``predictors`` that ``path`` imports, at any depth of the file
    (``from predictors.models import frames`` counts as ``predictors.models.frames``)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module in ("predictors", "predictors.models"):
                found.update(f"{node.module}.{alias.name}" for alias in node.names)
            else:
                found.add(node.module)
    return {m for m in found if m.split(".")[0] == "predictors"}


def test_the_top_level_holds_the_entry_point_modules_only() -> None:
    modules = {value.split(":")[0] for value in _entry_points().values()}
    top = {f"predictors.{p.stem}" for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    assert top == modules == {f"predictors.{name}" for name in BUILDS_ON}


@pytest.mark.parametrize("path", sorted(PACKAGE.glob("*.py")), ids=_ids)
def test_entry_point_modules_import_the_models_and_what_they_build_on(path: Path) -> None:
    allowed = BUILDS_ON.get(path.stem, set())
    others = {m for m in _predictor_imports(path) if not m.startswith("predictors.models")}
    assert others <= allowed


@pytest.mark.parametrize("path", sorted((PACKAGE / "models").glob("*.py")), ids=_ids)
def test_the_models_import_no_predictor_but_the_baseline(path: Path) -> None:
    others = {m for m in _predictor_imports(path) if not m.startswith("predictors.models")}
    assert others <= MODELS_USE


@pytest.mark.parametrize("path", [PACKAGE / "__init__.py", PACKAGE / "models" / "__init__.py"],
                         ids=_ids)
def test_package_files_import_nothing(path: Path) -> None:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]


def test_the_predictor_check_sees_each_form(tmp_path: Path) -> None:
    source = tmp_path / "p.py"
    source.write_text("from predictors.models import frames\nfrom predictors import cv\n"
                      "def f():\n    from predictors.dipa import DiPA\n    import numpy\n")
    assert _predictor_imports(source) == {"predictors.models.frames", "predictors.cv",
                                          "predictors.dipa"}


def _module_name(path: Path) -> str:
    """``predictors.models.layers`` for ``predictors/models/layers.py``."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@pytest.mark.parametrize("path", MODULES, ids=_ids)
def test_predictors_import_only_the_protocol(path: Path) -> None:
    assert _pedbench_imports(path) <= {"benchmark.protocol"}


def test_the_check_sees_imports_inside_functions(tmp_path: Path) -> None:
    source = tmp_path / "p.py"
    source.write_text("from benchmark.protocol import History\n"
                      "def f():\n    from benchmark import errors\n    import benchmark.data\n")
    assert _pedbench_imports(source) == {"benchmark.protocol", "benchmark.errors",
                                         "benchmark.data"}


def _private_imports(path: Path) -> list[str]:
    """``module.name`` of every private name ``path`` imports, at any depth of the file:
    a name, or a module path part, starting with "_" that is not a dunder."""
    def private(name: str) -> bool:
        return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))

    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names
                      if any(private(part) for part in alias.name.split("."))]
        elif isinstance(node, ast.ImportFrom):
            module = "." * node.level + (f"{node.module}." if node.module else "")
            inside = any(private(part) for part in (node.module or "").split("."))
            found += [module + alias.name for alias in node.names
                      if inside or private(alias.name)]
    return found


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_module_imports_a_private_name(path: Path) -> None:
    assert _private_imports(path) == []


def test_the_private_check_sees_every_form(tmp_path: Path) -> None:
    source = tmp_path / "p.py"
    source.write_text("from benchmark import __version__\nfrom a.b import c, _d\n"
                      "def f():\n    from . import _e\n    import a._f\n"
                      "    from a._g import h\n")
    assert sorted(_private_imports(source)) == ["._e", "a._f", "a._g.h", "a.b._d"]


@pytest.mark.parametrize("path", MODULES, ids=_ids)
def test_predictor_errors_derive_from_the_protocol_base(path: Path) -> None:
    module = importlib.import_module(_module_name(path))
    errors = [cls for _, cls in inspect.getmembers(module, inspect.isclass)
              if issubclass(cls, Exception) and cls.__module__ == module.__name__]
    for cls in errors:
        assert issubclass(cls, PredictorError), cls


def test_a_predictor_error_is_printed_as_one_sentence(capsys, tiny_dataset: Path) -> None:
    code = main(["--no-progress", "train", "--predictor", "dipa", "--dataset",
                 str(tiny_dataset), "--config", "no_such_option=1"])
    err = capsys.readouterr().err
    assert code == 1
    assert "no_such_option" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
