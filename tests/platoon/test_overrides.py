"""--set KEY=VALUE overrides on run, compare and check."""


import pytest

from platoon.cli import main
from platoon.scenarios import find_scenarios_dir

IDEAL = find_scenarios_dir() / "experiments" / "ideal-sinusoid.toml"


def test_set_overrides_reach_the_resolved_config(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(IDEAL), "--out", str(out), "--quiet", "--set", "duration_s=2.0",
                 "--set", "controller.topology=leader-predecessor",
                 "--set", "actuation.lag_s=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]",
                 "--set", "output.report=false"]) == 0
    import tomllib

    cfg = tomllib.loads((out / "config.toml").read_text())
    assert cfg["duration_s"] == 2.0 and cfg["controller"]["topology"] == "leader-predecessor"
    assert cfg["actuation"]["lag_s"][3] == 0.3


@pytest.mark.parametrize(("item", "message"), [
    ("duration_s", "--set: 'duration_s' is not KEY=VALUE"),
    ("controller..topology=x", "is not KEY=VALUE"),
    ("controller.topolgy=ring", "controller.topolgy: unknown key (did you mean 'topology'?)"),
    ("duration_s=long", "duration_s: expected a number, got 'long'"),
])
def test_bad_overrides_exit_2(tmp_path, capsys, item, message):
    assert main(["run", str(IDEAL), "--out", str(tmp_path / "o"), "--set", item]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
