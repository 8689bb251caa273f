"""Fixtures of the sweep tests: tiny ideal-plant sweeps (N = 3-4, 1 s, step 0.05 s)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from platoon.sweep import run_sweep

BASE = """
[base]
duration_s = 1.0
step_s = 0.05
initial.spacing_error_m = 2.0
output.report = false
"""

#: Four runs: two protocols x two sizes.
STANDARD = f"""
name = "tiny"
{BASE}
[grid]
"controller.protocol" = ["compositional", "naive"]
"platoon.size" = [3, 4]
"""

#: Four runs, for fault injection.
FOUR = f"""
name = "four"
{BASE}
[grid]
"controller.protocol" = ["compositional", "conventional"]
"platoon.size" = [3, 4]
"""


#: Fault injection lives in the tests: ``faults/sitecustomize.py`` on the run children's
#: ``PYTHONPATH`` wraps ``platoon.runner.simulate`` for the runs ``PLATOON_TEST_FAULT`` names.
FAULTS_DIR = Path(__file__).resolve().parent / "faults"
FAULT_ENV = "PLATOON_TEST_FAULT"


def inject_faults(monkeypatch: pytest.MonkeyPatch, spec: str) -> None:
    """Make the sweep's run children meet ``spec`` (``KIND:RUN_ID,...``)."""
    monkeypatch.setenv(FAULT_ENV, spec)
    rest = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", str(FAULTS_DIR) + (os.pathsep + rest if rest else ""))


def write(tmp: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp / name
    path.write_text(text)
    return path


@pytest.fixture(scope="session")
def standard_sweep(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("standard"), STANDARD)


@pytest.fixture(scope="session")
def reference(standard_sweep, tmp_path_factory):
    """The standard sweep, uninterrupted, on two local workers."""
    out = tmp_path_factory.mktemp("reference") / "out"
    return run_sweep(standard_sweep, out, workers=2, quiet=True, report=False)
