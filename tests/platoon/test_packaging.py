"""Every package of the source tree is installed (a non-editable install ships only the
packages pyproject.toml lists)."""

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[2]


def test_every_python_package_is_listed_in_pyproject():
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts)
             for top in ("controllers", "platoon")
             for p in (REPO / top).rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)
