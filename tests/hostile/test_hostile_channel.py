"""Hostile channel and fallback settings: refused with one line and exit 2, nothing run."""

from __future__ import annotations

import pytest
from hostile_helpers import SCENARIOS, assert_refused, run_cli, tiny, write

ON = "enabled = true\nbeacon_interval_s = 0.1\n"
CH = "comms.channel"


def _channel(models: str, **tables: str) -> str:
    extra = {f"{CH}.{k}" if not k.startswith("[") else k: v for k, v in tables.items()}
    return tiny(comms=ON, **{CH: f"models = {models}"}, **extra)


def _outage(start: float, end: float, vehicles: str = '"all"') -> str:
    return tiny(comms=ON, **{CH: 'models = ["outages"]'}) + \
        f"[[{CH}.outages]]\nstart_s = {start}\nend_s = {end}\nvehicles = {vehicles}\n"


def _fallback(lines: str, protocol: str = "compositional", comms: str = ON) -> str:
    text = tiny(comms=comms, **{"controller.fallback": lines})
    if protocol != "compositional":
        text = text.replace("[platoon]\n", "[platoon]\nspacing_policy = \"time-headway\"\n")
        text += f"[controller]\nprotocol = \"{protocol}\"\n"
    return text


REFUSED = [
    ("ge-negative-probability",
     _channel('["gilbert-elliott"]', gilbert_elliott="p_good_bad = -0.1\np_bad_good = 0.5"),
     f"{CH}.gilbert_elliott.p_good_bad", "probability in [0, 1]"),
    ("ge-probability-above-one",
     _channel('["gilbert-elliott"]', gilbert_elliott="p_good_bad = 0.1\np_bad_good = 1.5"),
     f"{CH}.gilbert_elliott.p_bad_good", "probability in [0, 1]"),
    ("ge-loss-negative",
     _channel('["gilbert-elliott"]', gilbert_elliott="loss_rate = -0.2\nmean_burst = 3.0"),
     f"{CH}.gilbert_elliott.loss_rate", "probability in [0, 1)"),
    ("ge-unreachable-loss",
     _channel('["gilbert-elliott"]', gilbert_elliott="loss_rate = 0.9\nmean_burst = 2.0"),
     f"{CH}.gilbert_elliott.loss_rate", "not reachable"),
    ("ge-burst-below-one",
     _channel('["gilbert-elliott"]', gilbert_elliott="loss_rate = 0.1\nmean_burst = 0.5"),
     f"{CH}.gilbert_elliott.mean_burst", ">= 1 packet"),
    ("ge-missing-table", _channel('["gilbert-elliott"]'), f"{CH}.gilbert_elliott",
     "needs [comms.channel.gilbert_elliott]"),
    ("per-table-not-sorted",
     _channel('["distance"]', distance="per_table = [[0.0, 0.0], [300.0, 0.5], [100.0, 0.2]]"),
     f"{CH}.distance.per_table[2]", "sorted by distance"),
    ("per-table-negative-per",
     _channel('["distance"]', distance="per_table = [[0.0, -0.1], [300.0, 0.5]]"),
     f"{CH}.distance.per_table[0]", "probability in [0, 1]"),
    ("per-table-with-path-loss",
     _channel('["distance"]', distance="per_table = [[0.0, 0.0]]\ntx_power_dbm = 20.0"),
     f"{CH}.distance.tx_power_dbm", "per_table replaces"),
    ("nakagami-table-not-sorted",
     _channel('["distance"]', distance="nakagami_m = [[0.0, 2.0], [50.0, 1.0], [20.0, 0.7]]"),
     f"{CH}.distance.nakagami_m[2]", "sorted by distance"),
    ("table-without-model",
     _channel('["bernoulli"]', distance="per_table = [[0.0, 0.1]]"), f"{CH}.distance",
     "'distance' is not in comms.channel.models"),
    ("loss-without-bernoulli",
     tiny(comms=ON + "loss = 0.1", **{CH: 'models = ["distance"]'}), "comms.loss",
     "leaves out"),
    ("unknown-model", _channel('["rayleigh"]'), f"{CH}.models[0]", "is not allowed"),
    ("outage-ends-before-start", _outage(5.0, 3.0), f"{CH}.outages[0].end_s",
     "ends before the outage starts"),
    ("outage-empty", _outage(5.0, 5.0), f"{CH}.outages[0].end_s", "end_s must be > start_s"),
    ("outage-unknown-vehicle", _outage(0.1, 0.5, "[1, 7]"), f"{CH}.outages[0].vehicles",
     "0..2"),
    ("outages-missing", _channel('["outages"]'), f"{CH}.outages", "at least one"),
    ("fallback-estimated-compositional", _fallback('mode = "estimated"'),
     "controller.fallback.mode", "cannot be used by protocol 'compositional'"),
    ("fallback-drop-edges-ploeg", _fallback('mode = "drop-edges"', "ploeg-cacc"),
     "controller.fallback.mode", "cannot be used by protocol 'ploeg-cacc'"),
    ("fallback-without-comms", _fallback('mode = "acc"', comms="enabled = false"),
     "controller.fallback.mode", "comms.enabled = false"),
    ("fallback-without-radar", _fallback('mode = "acc"', comms=ON + "radar = false"),
     "controller.fallback.mode", "comms.radar = false"),
    ("fallback-age-below-beacon",
     _fallback('mode = "acc"\nmax_age_s = 0.3', comms="enabled = true\nbeacon_interval_s = 0.5"),
     "controller.fallback.max_age_s", "perfect link"),
    ("fallback-parameter-of-other-mode", _fallback('mode = "drop-edges"\nheadway_s = 1.0'),
     "controller.fallback.headway_s", "parameter of mode 'acc'"),
    ("fallback-negative-rate", _fallback('mode = "acc"\ngap_rate_mps = -1.0'),
     "controller.fallback.gap_rate_mps", "> 0"),
    ("fallback-unknown-mode", _fallback('mode = "cruise"'), "controller.fallback.mode",
     "is not allowed"),
]


@pytest.mark.parametrize(("text", "field", "words"), [r[1:] for r in REFUSED],
                         ids=[r[0] for r in REFUSED])
def test_bad_channel_or_fallback_is_refused(tmp_path, capsys, text, field, words):
    exp = write(tmp_path / "e.toml", text)
    out = tmp_path / "run"
    code, _, err = run_cli(["run", exp, "--out", out], capsys)
    assert_refused(code, err, str(exp), f"{field}: ", words)
    assert not out.exists()


def test_compare_refuses_a_mode_one_of_its_controllers_cannot_use(tmp_path, capsys):
    """`platoon compare` checks every controller's run before the first starts."""
    brake = SCENARIOS / "experiments" / "brake-peers.toml"
    out = tmp_path / "cmp"
    code, _, err = run_cli(["compare", brake, "--controllers", "ploeg-cacc,compositional",
                            "--set", 'controller.fallback.mode="estimated"', "--out", out],
                           capsys)
    assert_refused(code, err, "controller.fallback.mode: ", "'compositional'")
    assert not out.exists()


def test_fallback_with_manoeuvres_is_refused(tmp_path, capsys):
    leave = SCENARIOS / "experiments" / "leave-highway.toml"
    out = tmp_path / "run"
    code, _, err = run_cli(["run", leave, "--set", 'controller.fallback.mode="acc"', "--out",
                            out], capsys)
    assert_refused(code, err, "controller.fallback.mode: ", "[[maneuvers]] is not supported")
    assert not out.exists()


def test_a_lossy_channel_is_refused_for_sumos_own_controllers(tmp_path, capsys):
    """SUMO's C++ controllers are fed by the plant, not through the link: the outage would
    not reach them, so it is refused rather than silently not applied."""
    outage = SCENARIOS / "experiments" / "brake-outage.toml"
    out = tmp_path / "cmp"
    code, _, err = run_cli(["compare", outage, "--controllers", "cc-acc", "--out", out],
                           capsys)
    assert_refused(code, err, "comms.channel.models: ", "would not reach it")
    assert not out.exists()


def test_sumos_acc_takes_a_lossy_channel_and_its_cacc_is_shown_not_comparable(tmp_path):
    """SUMO's ACC model reads the radar only (as the Python acc does): a lossy channel has
    nothing to reach, so it runs. SUMO's CACC model reads its predecessor through SUMO: the
    losses do not reach it, which the run warns of and a comparison shows (issue 21's
    rule for what a controller cannot honour), instead of refusing the whole comparison."""
    from platoon.config import load_experiment
    from platoon.control import CHANNEL_NOT_REACHING, check_fallback_user
    from platoon.fairness import not_comparable
    from platoon.runner import with_protocol

    merge = SCENARIOS / "experiments" / "merge-traffic.toml"
    exp = load_experiment(merge)
    assert exp.comms.enabled and exp.comms.loss > 0
    acc, cacc = with_protocol(exp, "sumo-acc"), with_protocol(exp, "sumo-cacc")
    check_fallback_user(acc)  # no warning, no refusal
    assert CHANNEL_NOT_REACHING not in not_comparable(acc)
    with pytest.warns(UserWarning, match="losses do not reach it"):
        check_fallback_user(cacc)
    assert CHANNEL_NOT_REACHING in not_comparable(cacc)
    lossless = with_protocol(load_experiment(merge, {"comms": {"loss": 0.0}}), "sumo-cacc")
    assert CHANNEL_NOT_REACHING not in not_comparable(lossless)
