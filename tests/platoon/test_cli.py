"""The command line: real runs, and every bad input ends in one message and exit status 2."""

import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from platoon.cli import main

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "sumo_scenarios" / "experiments"


def write(tmp_path, text, name="e.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_run_writes_a_run_directory(tmp_path, capsys):
    exp = write(tmp_path, 'name = "cli"\nduration_s = 3.0\nstep_s = 0.1\n[platoon]\nsize = 4\n'
                '[output]\nreport = false\n')
    assert main(["run", str(exp), "--out", str(tmp_path / "run")]) == 0
    traj = pd.read_parquet(tmp_path / "run" / "trajectories.parquet")
    assert traj.vehicle.nunique() == 4
    assert "status ok" in capsys.readouterr().out
    # the same output directory again is refused: nothing already written is lost
    before = (tmp_path / "run" / "trajectories.parquet").read_bytes()
    assert main(["run", str(exp), "--out", str(tmp_path / "run")]) == 2
    assert "output directory exists and is not empty" in capsys.readouterr().err
    assert (tmp_path / "run" / "trajectories.parquet").read_bytes() == before
    assert main(["run", str(exp), "--out", str(tmp_path / "run"), "--overwrite",
                 "--quiet"]) == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("durration_s = 3\n", "durration_s: unknown key (did you mean 'duration_s'?)"),
        ("[platoon]\nsize = 1\n", "platoon.size: 1 is not allowed; a platoon needs >= 2"),
        ("duration_s = -2.0\n", "duration_s: -2.0 is not allowed; must be > 0"),
        ("[platoon]\nsize = 3\nlength_m = [4.0, 5.0]\n",
         "platoon.length_m: has 2 entries but the platoon has 3 vehicles"),
        ("step_s = 0.1\n[controller.L2]\nkind = \"delayed\"\ndelay_s = 0.05\n",
         "the step must not be larger than the delay resolution"),
        ("[platoon]\nsize = \"ten\"\n", "platoon.size: expected an integer, got 'ten'"),
        ("[controller]\ntopology = \"custom\"\nedges = [[1, 0, 1.0]]\n[platoon]\nsize = 3\n",
         "no directed spanning tree rooted at the leader"),
        ("[controller.L1]\nkind = \"delayed\"\ndelay_s = 0.5\n",
         "may only be the outermost operator"),
    ],
)
def test_bad_experiment_exits_2_with_one_message(tmp_path, capsys, text, message):
    exp = write(tmp_path, text)
    assert main(["run", str(exp), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and str(exp) in err
    assert "Traceback" not in err
    assert not (tmp_path / "o" / "trajectories.parquet").exists()


def test_missing_file_exits_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml: file not found" in capsys.readouterr().err


def test_console_script_exit_status(tmp_path):
    exp = write(tmp_path, "[platoon]\nsize = 1\n")
    out = subprocess.run([sys.executable, "-m", "platoon.cli", "run", str(exp)],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr


def test_paper_command_writes_figure_and_table(tmp_path):
    out = tmp_path / "paper"
    assert main(["paper", "saturated", "--duration", "4", "--out", str(out), "--quiet"]) == 0
    png = (out / "figure.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    table = pd.read_csv(out / "metrics.csv")
    assert list(table.variant) == ["compositional", "conventional", "naive"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(table.variant)


def test_paper_help_documents_the_chosen_values(capsys):
    with pytest.raises(SystemExit):
        main(["paper", "--help"])
    text = capsys.readouterr().out
    for case in ("time-varying", "saturated", "gps-delay"):
        assert case in text
    assert "Poisson" in text and "limit 1" in text


def test_shipped_paper_examples_match_the_paper_command():
    from platoon.config import experiment_from_dict, load_experiment
    from platoon.paper import VARIANTS, experiment_dict

    for case, variants in VARIANTS.items():
        shipped = load_experiment(EXAMPLES / f"paper-{case}.toml")
        d = experiment_dict(case, variants[0])
        d["name"] = f"paper-{case}"
        built = experiment_from_dict(d)
        assert shipped.controller == built.controller and shipped.initial == built.initial
        assert (shipped.duration_s, shipped.step_s) == (built.duration_s, built.step_s)


def test_compare_writes_one_report_with_every_controller(tmp_path):
    from html.parser import HTMLParser

    exp = write(tmp_path, 'name = "cmp"\nduration_s = 20.0\nstep_s = 0.05\n'
                '[platoon]\nsize = 5\n[leader]\nprofile = "sinusoid"\nfrequency_hz = 0.13\n'
                'start_s = 0.0\n')
    out = tmp_path / "cmp"
    assert main(["compare", str(exp), "--controllers", "compositional,conventional,naive",
                 "--out", str(out), "--quiet"]) == 0
    table = pd.read_csv(out / "metrics.csv")
    assert sorted(table["protocol"]) == ["compositional", "conventional", "naive"]
    growth = dict(zip(table["protocol"], table["growth_class"], strict=True))
    assert growth["conventional"] == "geometric"
    cells = []

    class Cells(HTMLParser):
        def handle_data(self, data):
            cells.append(data.strip())

    Cells().feed((out / "report.html").read_text())
    for p in ("compositional", "conventional", "naive"):
        assert p in cells
    # rebuilt from the files alone, without rerunning
    (out / "report.html").unlink()
    assert main(["report", str(out), "--quiet"]) == 0
    assert (out / "report.html").is_file()


@pytest.mark.parametrize("controllers", ["compositional,pid", "", "naive,naive"])
def test_compare_refuses_unknown_controllers(tmp_path, capsys, controllers):
    exp = write(tmp_path, "[platoon]\nsize = 3\n")
    assert main(["compare", str(exp), "--controllers", controllers,
                 "--out", str(tmp_path / "o")]) == 2
    assert "--controllers" in capsys.readouterr().err


def test_report_on_bad_directories_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "not a directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "empty" in err and "Traceback" not in err
