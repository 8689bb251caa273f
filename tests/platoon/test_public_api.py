"""The public API is small, curated and cheap to import."""

import subprocess
import sys

import platoon


def test_every_public_name_resolves_and_nothing_else_is_promised():
    assert set(platoon.__all__) == set(platoon._API) | {"__version__"}
    for name in platoon.__all__:
        assert getattr(platoon, name) is not None


def test_import_platoon_loads_no_heavy_module():
    code = ("import sys, platoon; heavy = [m for m in ('numpy', 'pandas', 'libsumo', "
            "'matplotlib', 'scipy') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


def test_libsumo_is_imported_only_by_the_sumo_package():
    from pathlib import Path

    root = Path(platoon.__file__).parent
    users = sorted(str(p.relative_to(root)) for p in root.rglob("*.py")
                   if "import libsumo" in p.read_text(encoding="utf-8"))
    assert users and all(u.startswith("sumo/") for u in users), users


def test_no_library_module_imports_the_cli():
    import re
    from pathlib import Path

    root = Path(platoon.__file__).parent
    pattern = re.compile(
        r"^\s*(from platoon\.cli\b|import platoon\.cli\b|from platoon import cli\b)",
        re.MULTILINE)
    offenders = sorted(str(p.relative_to(root)) for p in root.rglob("*.py")
                       if p.name != "cli.py" and pattern.search(p.read_text(encoding="utf-8")))
    assert offenders == [], offenders
