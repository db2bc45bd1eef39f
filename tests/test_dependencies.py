"""pyproject.toml declares exactly what the code imports, per extra.

* ``[project] dependencies``: every third-party module that the package (antishuffle/,
  ecu/, plant_sim/) and the Docker image's scripts (docker/*.py) import unconditionally;
  and nothing else: each one is imported somewhere.
* every other extra but ``test`` is a feature: its distributions are imported by the
  package only where a feature needs them (inside a function, behind a ``try: ...
  except ImportError`` or an ``importlib.util.find_spec`` probe), never at the top of a
  module, so the package works without them; and each is imported so.
* ``test``: what the tests and the tools (tests/, scripts/) import beyond the runtime
  dependencies, and the feature extras' distributions, so that CI tests every feature.

A distribution the code uses without importing it (a command line tool, a database driver
loaded by URL) is listed with its reason in ``[tool.antishuffle.dependencies-not-imported]``.
The names are compared through the installed distributions' metadata (python-can provides
``can``); run with ``pip install -e '.[test]'``.
"""

from __future__ import annotations

import ast
import importlib.metadata
import sys
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
OWN = {"antishuffle", "ecu", "plant_sim"}
TEST_EXTRA = "test"


@dataclass(frozen=True)
class Import:
    file: Path
    line: int
    module: str           # the top-level name: ``can`` for ``from can.io import ...``
    top_level: bool       # executed when the file is imported (not inside a function)
    guarded: bool         # behind try/except ImportError, or a find_spec probe

    def __str__(self) -> str:
        return f"{self.file.relative_to(REPO)}:{self.line} imports {self.module}"


def _python_files(*folders: str) -> Iterator[Path]:
    for folder in folders:
        for path in sorted((REPO / folder).rglob("*")):
            if not path.is_file() or ".venv" in path.parts or "__pycache__" in path.parts:
                continue
            if path.suffix == ".py" or (not path.suffix and path.read_bytes()[:64].startswith(b"#!")
                                         and b"python" in path.read_bytes()[:64]):
                yield path


def _catches_import_error(handler: ast.ExceptHandler) -> bool:
    names = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
    return handler.type is None or any(isinstance(n, ast.Name) and n.id in ("ImportError", "ModuleNotFoundError",
                                                                            "Exception") for n in names)


def _imports(path: Path) -> Iterator[Import]:
    tree = ast.parse(path.read_text(), filename=str(path))

    def visit(node: ast.AST, in_function: bool, guarded: bool) -> Iterator[Import]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                for alias in child.names:
                    yield Import(path, child.lineno, alias.name.split(".")[0], not in_function, guarded)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                yield Import(path, child.lineno, child.module.split(".")[0], not in_function, guarded)
            elif (isinstance(child, ast.Call) and isinstance(child.func, ast.Attribute)
                  and child.func.attr == "find_spec" and child.args and isinstance(child.args[0], ast.Constant)
                  and isinstance(child.args[0].value, str)):
                yield Import(path, child.lineno, child.args[0].value.split(".")[0], not in_function, True)
            inner_function = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Try) and any(_catches_import_error(h) for h in child.handlers):
                for part in child.body:
                    yield from visit(ast.Module(body=[part], type_ignores=[]), inner_function, True)
                for part in (*child.handlers, *child.orelse, *child.finalbody):
                    yield from visit(part, inner_function, guarded)
            else:
                yield from visit(child, inner_function, guarded)

    yield from visit(tree, False, False)


def _local_names() -> set[str]:
    """Modules of the repository itself (test helpers, scripts): not distributions."""
    return OWN | {p.stem for p in _python_files("tests", "scripts", "docker")} | {"conftest"}


def third_party_imports(*folders: str) -> list[Import]:
    skip = set(sys.stdlib_module_names) | _local_names() | {"__future__"}
    return [imp for path in _python_files(*folders) for imp in _imports(path) if imp.module not in skip]


PROVIDERS = importlib.metadata.packages_distributions()


def distributions_of(module: str) -> set[str]:
    return {canonicalize_name(d) for d in PROVIDERS.get(module, ())}


def _provided(requirements: list[str]) -> set[str]:
    """The distributions ``requirements`` install by name, with those of the extras they ask
    for (``dask[distributed]`` provides ``distributed`` too)."""
    provided = set()
    for text in requirements:
        req = Requirement(text)
        provided.add(canonicalize_name(req.name))
        for extra in req.extras:
            for dependency in importlib.metadata.requires(req.name) or ():
                sub = Requirement(dependency)
                if sub.marker is not None and sub.marker.evaluate({"extra": extra}):
                    provided.add(canonicalize_name(sub.name))
    return provided


def _named(requirements: list[str]) -> set[str]:
    return {canonicalize_name(Requirement(text).name) for text in requirements}


RUNTIME = PYPROJECT["project"]["dependencies"]
EXTRAS = PYPROJECT["project"].get("optional-dependencies", {})
FEATURES = {name: reqs for name, reqs in EXTRAS.items() if name != TEST_EXTRA}
NOT_IMPORTED = {canonicalize_name(name): why for name, why in
                PYPROJECT.get("tool", {}).get("antishuffle", {}).get("dependencies-not-imported", {}).items()}
PACKAGE = ("antishuffle", "ecu", "plant_sim")


def test_every_import_is_an_installed_distribution():
    """The package's imports, optional ones too (each feature extra is installed with
    ``test``); of the tests and tools, those without a fallback."""
    imports = [*third_party_imports(*PACKAGE, "docker"),
               *(imp for imp in third_party_imports("tests", "scripts") if not imp.guarded)]
    problems = [f"{imp}, which no installed distribution provides (declare it, then pip install -e '.[test]')"
                for imp in imports if not distributions_of(imp.module)]
    assert not problems, "\n".join(problems)


def test_the_runtime_dependencies_are_what_the_package_imports_unconditionally():
    imports = third_party_imports(*PACKAGE, "docker")
    runtime = _provided(RUNTIME)
    features = set().union(*map(_provided, FEATURES.values())) if FEATURES else set()
    problems = []
    for imp in imports:
        dists = distributions_of(imp.module)
        if not dists or dists & runtime:
            continue
        if dists & features:
            if imp.top_level and not imp.guarded:
                problems.append(f"{imp} at the top of the module, but {', '.join(sorted(dists))} is only in a "
                                f"feature extra: import it where the feature needs it, or declare it a dependency")
        else:
            problems.append(f"{imp} ({', '.join(sorted(dists))}), which [project] dependencies do not declare")
    used = set().union(*(distributions_of(imp.module) for imp in imports))
    for text in RUNTIME:   # a requirement is used if it or an extra it asks for is imported (dask[distributed])
        name = canonicalize_name(Requirement(text).name)
        if name not in NOT_IMPORTED and not _provided([text]) & used:
            problems.append(f"[project] dependencies declare {name}, which nothing in {', '.join(PACKAGE)} imports")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("extra", sorted(FEATURES) or [pytest.param(None, marks=pytest.mark.skip("no feature extra"))])
def test_each_feature_extra_is_imported_by_its_feature(extra):
    used = set().union(*(distributions_of(imp.module) for imp in third_party_imports(*PACKAGE)))
    unused = sorted(_named(FEATURES[extra]) - used - set(NOT_IMPORTED))
    assert not unused, f"extra '{extra}' declares {unused}, which nothing in {', '.join(PACKAGE)} imports"


def test_the_test_extra_is_what_tests_and_tools_import_and_every_feature():
    """Imports with a fallback (``try: import yaml`` ... ``except ImportError``) need no
    declaration; the others do."""
    imports = [imp for imp in third_party_imports("tests", "scripts") if not imp.guarded]
    available = _provided(RUNTIME) | _provided(EXTRAS.get(TEST_EXTRA, []))
    problems = [f"{imp} ({', '.join(sorted(distributions_of(imp.module)))}), which neither [project] dependencies "
                f"nor the '{TEST_EXTRA}' extra declares"
                for imp in imports if distributions_of(imp.module) and not distributions_of(imp.module) & available]
    features = set().union(*map(_named, FEATURES.values())) if FEATURES else set()
    for name in sorted(features - _provided(EXTRAS.get(TEST_EXTRA, []))):
        problems.append(f"feature extra dependency {name} is not in '{TEST_EXTRA}': CI would not test its feature")
    used = set().union(*(distributions_of(imp.module) for imp in imports))
    for name in sorted(_named(EXTRAS.get(TEST_EXTRA, [])) - used - features - set(NOT_IMPORTED)):
        problems.append(f"the '{TEST_EXTRA}' extra declares {name}, which no test or tool imports")
    assert not problems, "\n".join(problems)


def test_every_dependency_not_imported_is_declared_and_says_why():
    declared = _named(RUNTIME) | set().union(*map(_named, EXTRAS.values()))
    stale = sorted(set(NOT_IMPORTED) - declared)
    assert not stale, f"[tool.antishuffle.dependencies-not-imported] lists {stale}, which pyproject does not declare"
    imported = set().union(*(distributions_of(imp.module) for imp in
                             third_party_imports(*PACKAGE, "docker", "tests", "scripts")))
    assert not set(NOT_IMPORTED) & imported, f"imported after all: {sorted(set(NOT_IMPORTED) & imported)}"
    assert all(isinstance(why, str) and len(why.split()) >= 3 for why in NOT_IMPORTED.values()), NOT_IMPORTED


def test_the_scanner_sees_every_kind_of_import(tmp_path):
    """The classification the checks rely on, on a known file."""
    sample = tmp_path / "sample.py"
    sample.write_text(
        "import numpy\n"
        "from can.io import BLFWriter\n"
        "try:\n    import asammdf\nexcept ImportError:\n    asammdf = None\n"
        "def plot():\n    import matplotlib.pyplot as plt\n"
        "def probe():\n    return importlib.util.find_spec('rerun') is not None\n"
        "from . import sibling\n")
    found = [(i.module, i.top_level, i.guarded) for i in _imports(sample)]
    assert found == [("numpy", True, False), ("can", True, False), ("asammdf", True, True),
                     ("matplotlib", False, False), ("rerun", False, True)]
