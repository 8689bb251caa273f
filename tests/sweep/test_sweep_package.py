"""The sweep package's shape: each module imports on its own, none imports the CLI."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import platoon.sweep

PACKAGE = Path(platoon.sweep.__file__).parent
MODULES = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem not in ("__init__", "__main__"))


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


@pytest.mark.parametrize("module", MODULES)
def test_no_sweep_module_imports_the_cli(module):
    assert not any(n == "platoon.cli" or n.startswith("platoon.cli.")
                   for n in _imports(PACKAGE / f"{module}.py"))


@pytest.mark.parametrize("module", MODULES)
def test_each_module_imports_first_without_cli_or_libsumo(module):
    """Imported first in a fresh interpreter (so an import cycle would fail here), a module
    pulls in neither the CLI nor libsumo (the driver never imports libsumo)."""
    code = (f"import sys, platoon.sweep.{module}; "
            "bad = [m for m in ('platoon.cli', 'libsumo') if m in sys.modules]; "
            "sys.exit(', '.join(bad) or None)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_public_api_is_reexported():
    from platoon.sweep import comparable, load_results, load_sweep, run_sweep  # noqa: F401

    assert set(platoon.sweep.__all__) <= set(dir(platoon.sweep))
