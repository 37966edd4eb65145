"""The harness's layering rules (DESIGN §1), checked on the source: every import of every
module, at any depth of the file (inside functions and ``TYPE_CHECKING`` blocks too).

- The dataset layer (``benchmark/data``) imports only the contract, the errors, the
  utilities, the pose backends and itself: nothing from results, compare, leaderboard,
  report, runner, checkpoints, experiments or the command line.
- ``benchmark/pose`` imports only the contract, the errors and itself, so pose and data
  depend on each other one way (data calls pose).
- ``results`` reads one thing from the dataset layer: the evaluation-set names of
  :mod:`benchmark.data.sets`.
- The fact modules that any layer reads import nothing of pedbench and nothing heavy, and
  importing ``results`` or building the CLI's parser does not load the dataset format.

The predictors' rule (they import only the protocol) is in
``tests/predictors/test_layering.py``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARK = ROOT / "benchmark"
DATA_MODULES = sorted((BENCHMARK / "data").rglob("*.py"))
POSE_MODULES = sorted((BENCHMARK / "pose").rglob("*.py"))
UTILITIES = ("fileio", "paths", "locking", "replacing", "scaleout")
#: What each layer may import of pedbench: these modules and everything below them.
DATA_MAY_IMPORT = ("benchmark.protocol", "benchmark.errors",
                   *(f"benchmark.{u}" for u in UTILITIES), "benchmark.pose", "benchmark.data")
POSE_MAY_IMPORT = ("benchmark.protocol", "benchmark.errors", "benchmark.pose")
#: Modules of facts that any layer reads, so they import nothing but the standard library.
FACT_MODULES = ("benchmark/data/sets.py", "benchmark/data/eth_ucy/folds.py")
STANDARD = ("__future__", "collections", "typing")


def imports(path: Path, root: Path = ROOT) -> set[str]:
    """Every module ``path`` (a file under ``root``) imports, at any depth of the file, with
    relative imports resolved; ``from a import b`` gives ``a`` and ``a.b`` (b may be a
    module)."""
    package = list(path.relative_to(root).parent.parts)
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[:len(package) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def pedbench_imports(path: Path, root: Path = ROOT) -> set[str]:
    return {m for m in imports(path, root) if m.split(".")[0] in ("benchmark", "predictors")}


def outside(names: set[str], allowed: tuple[str, ...]) -> list[str]:
    """The names that are none of ``allowed`` nor inside one of them."""
    return sorted(n for n in names if not any(n == a or n.startswith(f"{a}.") for a in allowed)
                  and n != "benchmark")


def test_the_check_sees_every_form(tmp_path: Path) -> None:
    folder = tmp_path / "benchmark" / "data"
    folder.mkdir(parents=True)
    source = folder / "m.py"
    source.write_text("from benchmark import results\nimport benchmark.runner\n"
                      "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                      "    from benchmark.compare import RunGroup\n"
                      "def f():\n    from ..leaderboard import x\n    from . import sets\n")
    found = pedbench_imports(source, tmp_path)
    assert outside(found, DATA_MAY_IMPORT) == [
        "benchmark.compare", "benchmark.compare.RunGroup", "benchmark.leaderboard",
        "benchmark.leaderboard.x", "benchmark.results", "benchmark.runner"]
    assert "benchmark.data.sets" in found


@pytest.mark.parametrize("path", DATA_MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_dataset_layer_imports_nothing_above_it(path: Path) -> None:
    assert outside(pedbench_imports(path), DATA_MAY_IMPORT) == []


@pytest.mark.parametrize("path", POSE_MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_pose_imports_nothing_from_the_dataset_layer(path: Path) -> None:
    assert outside(pedbench_imports(path), POSE_MAY_IMPORT) == []


def test_results_reads_only_the_set_names_from_the_dataset_layer() -> None:
    from_data = {m for m in pedbench_imports(BENCHMARK / "results.py")
                 if m.startswith("benchmark.data")}
    assert outside(from_data, ("benchmark.data.sets",)) == []


@pytest.mark.parametrize("relative", FACT_MODULES)
def test_fact_modules_import_only_the_standard_library(relative: str) -> None:
    assert outside(imports(ROOT / relative), STANDARD) == []


def test_results_and_the_cli_parser_do_not_load_the_dataset_format() -> None:
    code = ("import sys\nimport benchmark.results\nfrom benchmark.cli import build_parser\n"
            "build_parser()\nprint(sorted(m for m in ('benchmark.data.format', "
            "'benchmark.data.eth_ucy.builder', 'pandas') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "[]"
