"""One source of defaults: ``platoon run``, ``platoon sweep`` and ``platoon compare`` resolve the
same spacing policy, headway and standstill gap for every protocol (issue 21: compare gave ACC
1.5 s and Ploeg 0.5 s where run and sweep silently gave both 1.0 s)."""

from __future__ import annotations

from pathlib import Path

import pytest

from platoon.config import (
    CONTROLLER_NAMES,
    PROTOCOL_NAMES,
    experiment_from_dict,
    load_experiment,
    read_experiment_data,
    to_dict,
    variant_data,
)
from platoon.errors import InputError
from platoon.sweep.spec import load_sweep

ROOT = Path(__file__).resolve().parents[2]
BRAKE = ROOT / "sumo_scenarios" / "experiments" / "brake-peers.toml"

#: What the README says each controller regulates (its own policy and defaults), restated
#: here independently of the code: (policy, headway at every follower, standstill).
EXPECTED = {
    "acc": ("time-headway", 1.5, 2.0), "cc-acc": ("time-headway", 1.5, 2.0),
    "ploeg-cacc": ("time-headway", 0.5, 2.0), "cc-ploeg-cacc": ("time-headway", 0.5, 2.0),
    "consensus": ("time-headway", 0.8, 15.0), "cc-consensus": ("time-headway", 0.8, 15.0),
    "sumo-acc": ("time-headway", 1.0, 2.0), "sumo-cacc": ("time-headway", 1.0, 2.0),
}


def _spacing(exp) -> tuple:
    p = exp.platoon
    return (p.spacing_policy, p.spacing_m, p.headway_s, p.standstill_m)


def _run_override(protocol: str) -> dict:
    over = {"controller": {"protocol": protocol}}
    if protocol.startswith("cc-"):  # what the CC model's engine needs, said in the file
        over["actuation"] = {"lag_model": "plexe"}
    return over


def _sweep(tmp_path: Path, protocols: tuple[str, ...]) -> dict:
    lag = ", ".join('"plexe"' if p.startswith("cc-") else '"exact"' for p in protocols)
    names = ", ".join(f'"{p}"' for p in protocols)
    f = tmp_path / "sweep.toml"
    f.write_text(f'name = "defaults"\nbase = "{BRAKE}"\n[zip]\n"controller.protocol" = '
                 f"[{names}]\n\"actuation.lag_model\" = [{lag}]\n")
    sweep = load_sweep(f, preflight=False)
    return {r.params["controller.protocol"]: experiment_from_dict(r.experiment)
            for r in sweep.runs}


def test_run_sweep_and_compare_resolve_the_same_spacing_defaults(tmp_path):
    data = read_experiment_data(BRAKE)
    swept = _sweep(tmp_path, PROTOCOL_NAMES)
    for protocol in PROTOCOL_NAMES:
        run = load_experiment(BRAKE, _run_override(protocol))
        cmp = experiment_from_dict(variant_data(data, protocol), file=str(BRAKE))
        assert _spacing(run) == _spacing(swept[protocol]) == _spacing(cmp), protocol
        want = EXPECTED.get(protocol)
        policy, spacing_m, headway, standstill = _spacing(run)
        if want is None:  # the paper's laws and PATH: the file's constant 5 m gaps
            assert policy == "constant" and set(spacing_m[1:]) == {5.0}, protocol
        else:
            assert policy == want[0] and set(headway[1:]) == {want[1]}, protocol
            assert set(standstill[1:]) == {want[2]}, protocol


def test_what_a_file_sets_is_kept_and_a_policy_it_cannot_honour_is_refused_by_run(tmp_path):
    over = {"controller": {"protocol": "ploeg-cacc"},
            "platoon": {"spacing_policy": "time-headway", "headway_s": 0.7}}
    assert set(load_experiment(BRAKE, over).platoon.headway_s[1:]) == {0.7}
    f = tmp_path / "constant.toml"
    f.write_text(BRAKE.read_text().replace("spacing_m = 5.0", 'spacing_m = 5.0\n'
                                           'spacing_policy = "constant"'))
    with pytest.raises(InputError, match="designed for spacing_policy = 'time-headway'"):
        load_experiment(f, {"controller": {"protocol": "acc"}})
    # compare gives such a controller its own policy instead (and says so in its report)
    data = read_experiment_data(f)
    acc = experiment_from_dict(variant_data(data, "acc"), file=str(f))
    assert acc.platoon.spacing_policy == "time-headway" and acc.platoon.headway_s[1] == 1.5


def test_a_rerun_of_config_toml_resolves_identically():
    for protocol in CONTROLLER_NAMES:
        exp = experiment_from_dict(variant_data(read_experiment_data(BRAKE), protocol))
        assert experiment_from_dict(to_dict(exp)) == exp, protocol
