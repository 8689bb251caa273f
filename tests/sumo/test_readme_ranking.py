"""The README's ranking of ``merge-traffic.toml`` is what the command shown above it prints:
every cell and the headline (issue 21).  Nine SUMO runs (the reference with its traffic, and
eight replays) and the report: about 1.5 min on the shared VM, so in the extended suite
(``pytest -m extended``)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from platoon.cli import main

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def _block() -> tuple[str, list[str], str]:
    text = README.read_text()
    section = text[text.index("## Fair comparisons on traffic"):]
    command = re.search(r"```bash\n(platoon compare [^\n]+)\n```", section).group(1)
    body = section[section.index("<!-- ranking: merge-traffic"):
                   section.index("<!-- /ranking -->")]
    lines = [ln for ln in body.splitlines() if ln.startswith("|")]
    headline = next(ln for ln in body.splitlines() if ln.startswith("> "))[2:]
    return command, lines, headline


def test_the_readme_block_is_a_table_and_one_sentence():
    command, lines, headline = _block()
    assert "sumo_scenarios/experiments/merge-traffic.toml" in command
    assert lines[0].startswith("| controller | collisions |") and lines[-1].startswith(
        "| winner |")
    assert len(headline) <= 300 and "safest" in headline and "least amplifying" in headline


@pytest.mark.extended
def test_the_readme_ranking_is_what_the_command_prints(tmp_path, monkeypatch):
    command, lines, headline = _block()
    monkeypatch.chdir(ROOT)
    argv = shlex.split(command)[1:] + ["--out", str(tmp_path / "cmp"), "--quiet"]
    assert main(argv) == 0
    got = (tmp_path / "cmp" / "ranking.md").read_text().strip().splitlines()
    assert got[-1] == headline
    assert got[:-1] == lines
