"""Helpers of the hostile suite: drive the real CLI, check the one-line refusal, and check
that nothing was lost or left half-written."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from platoon.cli import main

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sumo_scenarios"

#: The smallest experiment that runs (ideal plant, 10 steps, no report).
TINY = 'name = "tiny"\nduration_s = 1.0\nstep_s = 0.1\n[platoon]\nsize = 3\n' \
       '[output]\nreport = false\n'


def tiny(**tables: str) -> str:
    """TINY with extra lines appended to its tables (``top=`` for top-level keys)."""
    top = tables.pop("top", "")
    text = TINY.replace('[platoon]\n', f'{top}\n[platoon]\n' if top else '[platoon]\n')
    for table, lines in tables.items():
        if f"[{table}]\n" in text:
            text = text.replace(f"[{table}]\n", f"[{table}]\n{lines}\n")
        else:
            text += f"[{table}]\n{lines}\n"
    return text


def write(path: Path, text: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


def snapshot(root: Path) -> dict[str, str]:
    """Every file under ``root`` with a digest of its bytes (to prove nothing changed)."""
    if not root.exists():
        return {}
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def half_written(root: Path) -> list[str]:
    """Temporary or partial files left under ``root`` (there must be none)."""
    if not root.exists():
        return []
    return [str(p.relative_to(root)) for p in root.rglob("*")
            if p.name.endswith((".tmp", ".partial")) or ".new-" in p.name
            or ".old-" in p.name]


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """``platoon ARGV`` in-process: (exit status, stdout, stderr)."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "Traceback" not in out
    return code, out, err


def assert_refused(code: int, err: str, *fragments: str) -> str:
    """Exit 2 and one line ``platoon: error: ...`` holding every fragment (anything after it,
    SUMO's own text, is an indented block); returns that line."""
    assert code == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines, "no message"
    assert lines[0].startswith("platoon: error: "), err
    assert all(ln.startswith("    ") for ln in lines[1:]), f"more than one line:\n{err}"
    for frag in fragments:
        assert frag in lines[0], f"{frag!r} not in {lines[0]!r}"
    return lines[0]


@pytest.fixture
def user_net(tmp_path) -> Path:
    """A copy of the shipped highway network as a user network; returns its sumocfg."""
    d = tmp_path / "net"
    d.mkdir()
    for name in ("highway.net.xml", "highway.rou.xml", "highway.sumocfg"):
        shutil.copy(SCENARIOS / "highway" / name, d / name)
    return d / "highway.sumocfg"


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def sumo_tmp(tmp: Path) -> list[str]:
    """SUMO's temporary directories (``platoon-sumo-*``) left in ``tmp``."""
    return [p.name for p in tmp.iterdir() if p.name.startswith("platoon-sumo-")]


@pytest.fixture
def tmpdir_env(tmp_path) -> Path:
    """A directory for a child's ``TMPDIR``, to see what it leaves behind."""
    d = tmp_path / "tmpdir"
    d.mkdir()
    return d


def _default_sigint() -> None:
    # a suite started in the background (``pytest &``) inherits SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler in its children: give them the default
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_cli(args: list, tmp: Path) -> subprocess.Popen:
    """``python -m platoon.cli ARGS`` in a child process with ``TMPDIR=tmp`` and SIGINT at its
    default, as from a terminal."""
    env = dict(os.environ, TMPDIR=str(tmp), PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "platoon.cli", *map(str, args)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_default_sigint)
