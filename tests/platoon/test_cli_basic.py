import subprocess
import sys

from platoon import __version__
from platoon.cli import main


def test_version_flag(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out


def test_console_module_runs():
    out = subprocess.run(
        [sys.executable, "-m", "platoon.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "platoon" in out.stdout
