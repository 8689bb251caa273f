"""A NaN where a signal crosses into the controllers is a data fault, named as such (vehicle,
signal, source, time), never "the law diverged" (issue 21: a SUMO-driven leader's NaN command
went out over V2V and Ploeg/PATH followers were reported as diverging)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import platoon.runner as runner
from platoon import datafault
from platoon.cli import main
from platoon.comms import V2VLink
from platoon.comms import build as comms_build
from platoon.config import experiment_from_dict, to_dict
from platoon.rundir import write_toml
from platoon.runner import simulate

IDEAL = {"name": "fault", "plant": "ideal", "duration_s": 4.0, "step_s": 0.1,
         "platoon": {"size": 4}, "ideal": {"integrator": "zoh"},
         "leader": {"profile": "sinusoid", "speed_mps": 20.0, "amplitude_mps": 0.5},
         "controller": {"protocol": "ploeg-cacc"},
         "comms": {"enabled": True, "beacon_interval_s": 0.1, "delay_s": 0.1},
         "output": {"report": False}}


def nan_in(signal: str, vehicle: int, at_k: int):
    """A hook handing the run a snapshot with NaN in one reading of one vehicle at step k."""
    def hook(k, snap):
        if k != at_k:
            return None
        if signal in ("radar_speed_mps", "radar_gap_m"):
            extra = dict(snap.extra)
            cut = np.zeros(snap.position_m.size, dtype=bool)
            cut[vehicle] = True
            extra["cut_in"] = cut
            extra[signal] = np.array(extra[signal], float)
            extra[signal][vehicle] = np.nan
            return dataclasses.replace(snap, extra=extra)
        values = np.array(getattr(snap, signal), float)
        values[vehicle] = np.nan
        return dataclasses.replace(snap, **{signal: values})
    return hook


def _check_fault(res, vehicle: str, signal: str, source: str, time_s: float) -> None:
    assert res.status == "data-fault", res.status
    ev = res.events
    assert "diverged" not in set(ev.kind)
    row = ev[ev.kind == "data-fault"].iloc[0]
    assert row.vehicle == vehicle and signal in row.detail and source in row.detail
    assert row.time_s == pytest.approx(time_s)
    text = (res.path / "metrics.json").read_text()
    m = json.loads(text)  # strict JSON: the NaN is written as text
    assert "NaN" not in text
    fault = m["data_fault"]
    assert (fault["vehicle"], fault["signal"], fault["source"]) == (vehicle, signal, source)
    assert fault["value"] == "nan" and m.get("diverged") is None
    assert m["outcome"]["reason"] == "data-fault" and "not the law" in m["outcome"]["text"]


@pytest.mark.parametrize(("signal", "name"), [("position_m", "position"),
                                              ("speed_mps", "speed"),
                                              ("accel_mps2", "acceleration")])
def test_a_nan_read_from_the_plant_is_a_data_fault(tmp_path, signal, name):
    exp = experiment_from_dict(IDEAL)
    res = simulate(exp, tmp_path / "run", hook=nan_in(signal, 2, 15))
    _check_fault(res, "platoon.2", name, datafault.PLANT_READ, 1.5)


def test_a_nan_received_over_v2v_is_a_data_fault_not_divergence(tmp_path, monkeypatch):
    """A packet that arrives with NaN in it (as the traffic leader's command did): the law's
    command turns NaN, and the run names the sender's signal, not the law."""

    class Corrupt(V2VLink):
        def _deliver(self, p):
            if p.step == 20:
                p.state = np.array(p.state, float)
                p.state[3, 1] = np.nan  # platoon.1's command, which Ploeg's platoon.2 reads
            super()._deliver(p)

    monkeypatch.setattr(comms_build, "V2VLink", Corrupt)
    res = simulate(experiment_from_dict(IDEAL), tmp_path / "run")
    # sent at 2.0 s, received 0.1 s later, read by the law of the step from 2.1 s
    _check_fault(res, "platoon.1", "command", datafault.RECEIVED, 2.1)


def test_the_same_nan_from_the_law_itself_is_divergence(tmp_path, monkeypatch):
    """The control: a law that returns NaN from finite inputs diverged."""
    from controllers import peers

    real = peers.PloegCACC.accel

    def accel(self, t, x, v, link=None, **kw):
        u = real(self, t, x, v, link=link, **kw)
        if t >= 2.0:
            u = np.array(u, float)
            u[3] = np.nan
        return u

    monkeypatch.setattr(peers.PloegCACC, "accel", accel)
    res = simulate(experiment_from_dict(IDEAL), tmp_path / "run")
    assert res.status == "diverged" and "data-fault" not in set(res.events.kind)


def test_the_cli_fails_loudly_on_a_data_fault(tmp_path, capsys, monkeypatch):
    f = tmp_path / "fault.toml"
    write_toml(f, to_dict(experiment_from_dict(IDEAL)))
    original = runner.simulate
    monkeypatch.setattr(runner, "simulate", lambda *a, **kw: original(
        *a, **kw, hook=nan_in("speed_mps", 3, 5)))
    assert main(["run", str(f), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("platoon: data fault: speed of platoon.3 "
                                               "read from the plant is nan")


@pytest.mark.parametrize(("signal", "name"), [
    ("speed_mps", "speed"), ("radar_speed_mps", "radar speed of the vehicle ahead"),
    ("radar_gap_m", "radar gap to the vehicle ahead")])
def test_on_sumo_a_nan_reading_is_a_data_fault(tmp_path, signal, name):
    exp = experiment_from_dict({**IDEAL, "plant": "sumo", "duration_s": 2.0,
                                "sumo": {"scenario": "highway"}})
    res = simulate(exp, tmp_path / "run", hook=nan_in(signal, 1, 5))
    source = datafault.RADAR if signal.startswith("radar") else datafault.SUMO_READ
    _check_fault(res, "platoon.1", name, source, 0.5)


def test_a_traffic_leaders_beacons_carry_its_realised_acceleration(tmp_path, monkeypatch):
    """SUMO drives the leader (no command): its packets carry the acceleration it realised
    over the last step, so Ploeg and PATH run instead of reading NaN (issue 21)."""
    seen = []

    class Spy(V2VLink):
        def begin_step(self, k, t, x, v, a, u=None):
            if u is not None:
                seen.append((float(u[0]), float(a[0])))
            super().begin_step(k, t, x, v, a, u)

    monkeypatch.setattr(runner, "V2VLink", Spy)  # the peers' ideal link
    monkeypatch.setattr(comms_build, "V2VLink", Spy)  # [comms] enabled
    exp = experiment_from_dict({**IDEAL, "plant": "sumo", "duration_s": 6.0,
                                "controller": {"protocol": "path-cacc"},
                                "leader": {"profile": "traffic", "speed_mps": 20.0},
                                "sumo": {"scenario": "highway"}})
    res = simulate(exp, tmp_path / "run")
    assert res.status == "ok", res.events
    assert res.metrics["comms"]["leader_beacon"].startswith("realised acceleration")
    # each packet's leader command is the acceleration of the step before it was sent: the
    # plant's realised acceleration, read again at the next step
    u0, a0 = np.array(seen).T
    assert np.isfinite(u0).all() and np.ptp(a0) > 0.1  # SUMO's Krauss leader accelerates
    np.testing.assert_array_equal(u0, a0)
