"""Sweeps and the CLI as issue 21 found them: ``base = "file"`` with fields set over it, a
sweep over ``controller.protocol`` giving each protocol its own spacing policy, SIGINT during
the report step after every run finished, ``--timeout-per-run 1e300``, a one-step run, and
``platoon report`` saying what it wrote."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from platoon.cli import main
from platoon.schema import tomllib

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "sumo_scenarios" / "experiments" / "ideal-sinusoid.toml"


def _sweep(tmp_path: Path, body: str) -> Path:
    f = tmp_path / "sweep.toml"
    f.write_text(f'name = "s21"\nbase = "{BASE}"\n{body}')
    return f


def test_a_base_file_with_fields_set_over_it_and_sigint_during_the_report(tmp_path, capsys,
                                                                         monkeypatch):
    """One sweep: ``base = "file"`` with ``[set]`` over it, each protocol its own spacing
    policy, and Ctrl-C while the report is drawn, after every run finished."""
    import platoon.sweep.report as report

    f = _sweep(tmp_path, '[set]\nduration_s = 3.0\n"controller.topology" = "bidirectional"\n'
                         'output = { report = false }\n[grid]\n"controller.protocol" = '
                         '["compositional", "ploeg-cacc"]\n')

    def interrupted(out):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_sweep_report", interrupted)
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--quiet", "--workers", "1"]) == 130
    err = capsys.readouterr().err
    assert "all 2 runs are finished and saved" in err and f"platoon report {out}" in err
    frame = pd.read_parquet(out / "results.parquet")
    assert list(frame["status"]) == ["ok", "ok"]
    cfg = [tomllib.loads((run / "config.toml").read_text())
           for run in sorted((out / "runs").iterdir())]
    comp, ploeg = cfg
    assert comp["duration_s"] == ploeg["duration_s"] == 3.0
    assert comp["controller"]["topology"] == "bidirectional"
    assert comp["platoon"]["spacing_policy"] == "constant"
    assert ploeg["platoon"]["spacing_policy"] == "time-headway"
    assert set(ploeg["platoon"]["headway_s"][1:]) == {0.5}  # Ploeg's own, as compare gives
    monkeypatch.undo()
    assert main(["report", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out / 'report.html'}"


def test_a_misspelt_field_in_set_is_refused(tmp_path, capsys):
    f = _sweep(tmp_path, '[set]\n"controller.topolgy" = "x"\n[grid]\n"platoon.size" = [3]\n')
    assert main(["sweep", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "set.controller.topolgy: unknown experiment field (did you " \
        "mean 'controller.topology'?)" in err[0]


@pytest.mark.parametrize("value", ["1e300", "inf", "0"])
def test_an_absurd_timeout_is_refused_in_one_line(tmp_path, capsys, value):
    f = _sweep(tmp_path, '[grid]\n"platoon.size" = [3]\n')
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--timeout-per-run",
                 value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("platoon: error: --timeout-per-run: ")
    assert "Traceback" not in capsys.readouterr().err


def test_platoon_report_says_what_it_wrote(tmp_path, capsys):
    run = tmp_path / "run"
    text = 'name = "one"\nduration_s = 0.1\nstep_s = 0.1\n[platoon]\nsize = 3\n[comms]\n' \
           'enabled = true\n'
    (tmp_path / "one.toml").write_text(text)
    # a one-step run with V2V on: not refused for a beacon interval nobody wrote
    assert main(["run", str(tmp_path / "one.toml"), "--out", str(run), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["report", str(run)]) == 0
    out = capsys.readouterr().out.strip()
    assert out == f"wrote {run / 'report.html'} (and metrics.csv beside it)"
