"""The signal layer's logic without SUMO: programmes, the obeying leader, the record, the
settings (platoon.signals; the same code runs on SUMO in tests/sumo/test_signals.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from platoon.analysis.signals import time_lost
from platoon.config import experiment_from_dict
from platoon.errors import InputError
from platoon.leader import leader_profile
from platoon.signals import (
    RED_STATES,
    ObeyingLeader,
    Programme,
    SignalObserver,
    StopLine,
    ideal_note,
)

#: netgenerate's 4-phase programme: link 0 green 42 s, yellow 3, red 45 (link 1 opposite).
STATES = ("GrGr", "yryr", "rGrG", "ryry")
DURS = (42.0, 3.0, 42.0, 3.0)


def brute_state(prog: Programme, link: int, t: float) -> str:
    """An independent reading: walk the programme step by step from its anchor."""
    d, p, s = prog.durations, prog.phase, prog.start_s
    while t > s + d[p] + 1e-9:  # a phase switched in at s shows on (s, s + d]
        s += d[p]
        p = (p + 1) % len(d)
    return prog.states[p][link]


@pytest.mark.parametrize("phase,start", [(0, 0.0), (2, -23.3), (1, -0.3), (3, -2.9)])
def test_programme_state_matches_a_step_by_step_walk(phase, start):
    prog = Programme("J", "static", DURS, STATES, phase, start)
    for t in np.round(np.arange(0.0, 400.0, 0.1), 9):
        for link in range(4):
            assert prog.state_at(link, t)[0] == brute_state(prog, link, t), (t, link)
    assert prog.cycle_s == 90.0
    assert prog.split(0) == {"green_s": 42.0, "yellow_s": 3.0, "red_s": 45.0}


def test_red_since_and_red_intervals():
    prog = Programme("J", "static", DURS, STATES, 0, 0.0)
    # link 0 is red from 45 (after its yellow) to 90: the red phase and the other yellow
    assert prog.red_since(0, 50.0) == pytest.approx(45.0)
    assert prog.red_since(0, 89.9) == pytest.approx(45.0)  # across the other yellow
    assert prog.red_since(0, 30.0) is None
    assert prog.red_intervals(0, 0.0, 200.0) == [(45.0, 90.0), (135.0, 180.0)]
    # link 1: red through phases 0 and 1, then again from 90 + 42 + 3 ... as a merged run
    assert prog.red_intervals(1, 0.0, 100.0) == [(0.0, 45.0), (90.0, 100.0)]
    assert prog.state_at(0, 42.0) == ("G", 42.0)  # read at the switch: the old phase
    assert prog.state_at(0, 42.1)[0] == "y"


class Integrator:
    """The leader as the SUMO plant realises it: the command held over the step, speeds
    floored at 0 (ballistic update)."""

    def __init__(self, x: float, v: float, h: float):
        self.x, self.v, self.h = x, v, h

    def step(self, u: float) -> None:
        v1 = max(self.v + u * self.h, 0.0)
        self.x += (self.v + v1) / 2 * self.h
        self.v = v1


def drive(lead: ObeyingLeader, profile, x0: float, h: float, steps: int, lo=-6.0, hi=2.5,
          lag_s: float = 0.0):
    """The leader on the sampled plant, with the plant's discrete lag when ``lag_s``."""
    from platoon.plant import DiscreteLag

    car = Integrator(x0, profile.speed(0.0), h)
    lag = DiscreteLag(np.array([lag_s]), h)
    rows = []
    for k in range(steps):
        t = k * h
        base = (profile.speed(t + h) - profile.speed(t)) / h
        u = min(max(lead.command(t, car.x, car.v, base), lo), hi)
        a = float(lag(np.array([u]))[0])
        if car.v + a * h < 0:  # the car stops (the plant's rule), the lag goes on from there
            lag.a[:] = a = -car.v / h
        rows.append((t, car.x, car.v, u))
        car.step(a)
    return np.array(rows)


@pytest.mark.parametrize("b", [3.0, 4.5])
@pytest.mark.parametrize("lag", [0.2, 0.5, 1.0])
def test_a_leader_with_its_own_lag_still_stops_before_the_line(b, lag):
    """Its deceleration builds up over its lag: the braking curve is taken v tau early, so
    it stops before the line (it overshot it at red, 0.9 m/s, at tau = 0.5 s, b = 4.5) and
    returns to its profile's speed at green."""
    h, line = 0.05, 300.0
    prof = _profile(12.0)
    lead = ObeyingLeader([StopLine(line, "J", 0)], red_until(60.0), prof, h, b, 6.0, 2.5,
                         lag_s=lag)
    rows = drive(lead, prof, 0.0, h, 2400, lag_s=lag)
    t, x, v, _ = rows.T
    red = t <= 60.0
    assert x[red].max() < line
    stopped = red & (v < 0.1)
    assert stopped.any() and x[stopped].min() >= line - 5.0
    assert v[-1] == pytest.approx(12.0, abs=1e-4)  # settled back on its profile


def _profile(speed=12.0, **leader):
    exp = experiment_from_dict({"plant": "ideal", "duration_s": 200.0, "step_s": 0.1,
                                "platoon": {"size": 2},
                                "leader": {"profile": "constant", "speed_mps": speed,
                                           **leader}})
    return leader_profile(exp)


def red_until(t_green: float):
    return lambda j, t: ("r", t_green) if t <= t_green else ("G", 1e9)


@pytest.mark.parametrize("b", [1.5, 3.0, 4.5])
@pytest.mark.parametrize("speed", [8.0, 12.0, 13.8])
def test_the_leader_stops_at_a_red_comfortably_and_resumes_its_profile(b, speed):
    """From far away: braking starts where the braking curve says, never harder than a
    step's discretisation above b, the stop is 1 m before the line (< 0.1 m/s in the last
    5 m), the line is never crossed at red, and at green the leader returns to its
    profile's speed at accel_max and stays on it."""
    h, line = 0.1, 300.0
    prof = _profile(speed)
    lead = ObeyingLeader([StopLine(line, "J", 0)], red_until(60.0), prof, h, b, 6.0, 2.5)
    rows = drive(lead, prof, 0.0, h, 1200)
    t, x, v, u = rows.T
    red = t <= 60.0
    assert x[red].max() < line  # never past the line while red
    stopped = red & (v < 0.1)
    assert stopped.any() and line - 5.0 <= x[stopped].min() and x[stopped].max() < line
    assert abs(x[stopped].max() - (line - 1.0)) < 0.02
    braking = u < -1e-9
    assert u[braking & red].min() >= -b * 1.05  # comfortable: b (sampled), not decel_max
    # braking starts where the stop at b from speed v begins: x = line - 1 - v^2 / (2 b)
    x_start = x[np.argmax(braking)]
    assert abs(x_start - (line - 1.0 - speed**2 / (2 * b))) < speed * h + 0.5
    after = t > 60.0
    assert u[after].max() == pytest.approx(2.5)  # back at accel_max
    back = after & (t > 60.0 + speed / 2.5 + 1.0)
    np.testing.assert_allclose(v[back], speed, atol=1e-9)  # on its profile again
    assert not lead.off


def test_a_yellow_is_cleared_or_stopped_for_as_a_driver_decides():
    """Yellow for 3 s then red: at 12 m/s a leader 30 m away reaches the line within the
    yellow (clears it); 60 m away it cannot, and stops; 10 m away, needing more than
    decel_max, it drives on (and would be recorded crossing at red if it came to that)."""
    h = 0.1
    prof = _profile(12.0)

    def state(j, t):
        return ("y", 3.0) if t <= 3.0 else ("r", 1e9)

    def run(gap):
        lead = ObeyingLeader([StopLine(100.0, "J", 0)], state, prof, h, 3.0, 6.0, 2.5)
        return drive(lead, prof, 100.0 - gap, h, 200)

    cleared = run(30.0)
    assert cleared[:, 1].max() > 110.0 and cleared[:, 3].min() == pytest.approx(0.0)
    assert cleared[np.argmax(cleared[:, 1] >= 100.0), 0] <= 3.0  # crossed within the yellow
    stopped = run(60.0)
    assert stopped[:, 1].max() < 100.0 and stopped[-1, 2] < 0.1
    late = run(10.0)  # v^2 / (2 * 10 m) = 7.2 m/s^2 > decel_max 6: cannot stop
    assert late[:, 1].max() > 100.0 and late[:, 3].min() == pytest.approx(0.0)


def test_a_red_that_turns_green_before_arrival_only_slows_the_leader():
    h = 0.1
    prof = _profile(12.0)
    line = 200.0
    # green when the leader is ~10 m into its braking distance
    t_green = (line - 1.0 - 144 / 6) / 12 + 1.5
    lead = ObeyingLeader([StopLine(line, "J", 0)], red_until(t_green), prof, h, 3.0, 6.0, 2.5)
    rows = drive(lead, prof, 0.0, h, 400)
    assert rows[:, 2].min() > 3.0  # never stopped
    assert rows[:, 1].max() > line + 100.0


def test_time_lost_against_the_free_run_matches_the_stop_in_theory():
    """One stop from speed v at b, a wait W, back at a: the time lost is
    W + v/(2b) + v/(2a) (the distance not driven while braking and accelerating, at v)."""
    h, v, b, a = 0.1, 12.0, 3.0, 2.5
    prof = _profile(v)
    lead = ObeyingLeader([StopLine(300.0, "J", 0)], red_until(60.0), prof, h, b, 6.0, a)
    rows = drive(lead, prof, 0.0, h, 1500)
    t, x, speed, _ = rows.T
    k = len(t) - 1
    wait = h * np.count_nonzero(speed < 1e-9)
    lost = time_lost(prof, np.array([x[k] - 0.0]), float(t[k]))[0]
    assert lost == pytest.approx(wait + v / (2 * b) + v / (2 * a), abs=3 * h)
    # a leader that never stopped lost nothing
    assert time_lost(prof, np.array([v * 50.0]), 50.0)[0] == pytest.approx(0.0, abs=1e-9)


def test_the_observer_records_crossings_at_red_and_stops_in_a_queue():
    """Three members, one stop line at 50 m: red from t = 2 s. The first crosses at green,
    the second 0.5 s into red; the third stops 10 m behind the second, stopped at the line."""
    lines = [StopLine(50.0, "J", 0, "a", "b")]
    events: list = []

    def state(j, t):
        return ("G", 2.0) if t <= 2.0 else ("r", 1e9)

    obs = SignalObserver(lines, ("p0", "p1", "p2"), state, lambda j, t: 2.0 if t > 2 else None,
                         events, np.array([45.0, 30.0, 20.0]), np.array([10.0, 10.0, 10.0]),
                         step_s=1.5)  # the longest step below: no step is skipped
    obs.after_step(0.0, np.array([45.0, 30.0, 20.0]), 1.0, np.array([55.0, 40.0, 30.0]),
                   np.array([10.0, 10.0, 10.0]))
    obs.after_step(1.0, np.array([55.0, 40.0, 30.0]), 2.5, np.array([65.0, 51.0, 38.0]),
                   np.array([10.0, 5.0, 5.0]))
    obs.after_step(2.5, np.array([65.0, 51.0, 38.0]), 3.0, np.array([70.0, 53.0, 39.0]),
                   np.array([10.0, 5.0, 0.05]))
    kinds = [(e.kind, e.vehicle) for e in events]
    assert ("red-crossing", "p0") not in kinds
    assert ("red-crossing", "p1") in kinds
    crossing = next(c for c in obs.crossings if c.vehicle == 1)
    assert crossing.state in RED_STATES
    # crossing time interpolated in the step 1.0 -> 2.5 (40 -> 51 m): 1 + 10/11 * 1.5
    assert crossing.time_s == pytest.approx(1.0 + 10 / 11 * 1.5)
    assert crossing.seconds_into_red == pytest.approx(crossing.time_s - 2.0)
    assert kinds[-1] == ("signal-stop", "p2") and obs.stops[0].distance_m == pytest.approx(11)
    # it does not count again until it has moved
    obs.after_step(3.0, np.array([70.0, 53.0, 39.0]), 3.5, np.array([75.0, 55.0, 39.0]),
                   np.array([10.0, 5.0, 0.0]))
    assert len(obs.stops) == 1


def test_the_ideal_plant_says_it_has_no_signals_in_one_line():
    exp = experiment_from_dict({"plant": "ideal", "platoon": {"size": 3},
                                "leader": {"signals": "obey"}})
    note = ideal_note(exp)
    assert note and "\n" not in note and "leader.signals = 'obey'" in note
    assert ideal_note(experiment_from_dict({"plant": "ideal", "platoon": {"size": 3}})) is None


def test_defaults_on_sumo_are_written_out():
    exp = experiment_from_dict({"plant": "sumo", "platoon": {"size": 3, "decel_max_mps2": 2.0}})
    assert exp.leader.signals == "obey" and exp.platoon.at_signal == "as-unit"
    assert exp.platoon.stop_decel_mps2 == 2.0  # min(3, decel_max)
    exp = experiment_from_dict({"plant": "sumo", "platoon": {"size": 3}})
    assert exp.platoon.stop_decel_mps2 == 3.0


@pytest.mark.parametrize("table,value,field", [
    ({"leader": {"signals": "stop"}}, None, "leader.signals"),
    ({"platoon": {"size": 3, "at_signal": "scatter"}}, None, "platoon.at_signal"),
    ({"platoon": {"size": 3, "stop_decel_mps2": 7.0}}, None, "platoon.stop_decel_mps2"),
    ({"platoon": {"size": 3, "stop_decel_mps2": 0.0}}, None, "platoon.stop_decel_mps2"),
    ({"leader": {"profile": "traffic", "signals": "ignore"}}, None, "leader.signals"),
    ({"platoon": {"size": 3, "at_signal": "split", "spacing_policy": "time-headway"},
      "controller": {"protocol": "sumo-acc"}}, "use its Python twin", "controller.protocol"),
    ({"platoon": {"size": 3, "at_signal": "split"},
      "controller": {"topology": "custom", "edges": [[1, 0, 1.0], [2, 1, 1.0]]}},
     "'custom' edges", "controller.topology"),
    ({"platoon": {"size": 3, "at_signal": "split"},
      "controller": {"L2": {"kind": "delayed", "delay_s": 0.1}}}, "keeps a history",
     "controller.L2.kind"),
    ({"platoon": {"size": 3, "at_signal": "split"},
      "leader": {"profile": "traffic"}}, "'traffic' leader", "platoon.at_signal"),
])
def test_bad_signal_settings_are_refused(table, value, field):
    d = {"plant": "sumo", "platoon": {"size": 3}, **table}
    with pytest.raises(InputError) as err:
        experiment_from_dict(d, file="e.toml")
    assert err.value.field == field
    if value:
        assert value in str(err.value)
    assert "\n" not in str(err.value)


def test_braking_curve_is_the_closed_form_of_the_sampled_stop():
    """The cap's next speed v1 solves v1^2 = 2 b (D - (v + v1) h / 2): from (x1, v1) a stop
    at b ends exactly at the stop point."""
    h, b = 0.1, 3.0
    lead = ObeyingLeader([StopLine(100.0, "J", 0)], lambda j, t: ("r", 1e9), _profile(), h,
                         b, 6.0, 2.5)
    for x, v in [(80.0, 10.0), (92.0, 6.0), (98.0, 2.0)]:  # all within b
        u = lead._cap(0.0, x, v, 100.0)
        v1 = v + u * h
        d = 100.0 - 1.0 - x
        assert v1 * v1 == pytest.approx(2 * b * (d - (v + v1) * h / 2), rel=1e-9)
        assert math.isfinite(u)


@pytest.mark.parametrize("lag", [0.0, 0.5])
def test_a_comfortable_stop_is_the_one_a_split_asks_for(lag):
    """comfortable_stop: v^2 <= 2 b (line - 1 m - x - v lag), the same room the braking
    curve stops in (its last point 1 m before the line, v lag earlier with a lag)."""
    from platoon.signals import braking_cap, comfortable_stop

    b, v, line = 3.0, 12.0, 100.0
    edge = line - 1.0 - v * lag - v * v / (2 * b)  # where the stop needs exactly b
    assert comfortable_stop(edge - 1e-6, v, line, b, lag)
    assert not comfortable_stop(edge + 1e-3, v, line, b, lag)
    assert not comfortable_stop(line - 0.5, 0.0, line, b, lag)  # past the stop point
    if lag:
        return  # the lagged curve on a lagged car: test_a_leader_with_its_own_lag_...
    # from that edge the braking curve needs no more than b (sampled), and stops in time
    h, x, u_min = 0.1, edge - 1e-6, 0.0
    for _ in range(400):
        u = braking_cap(x, v, line, b, 6.0, h)
        u_min = min(u_min, u)
        v1 = max(v + u * h, 0.0)
        x += (v + v1) / 2 * h
        v = v1
    assert x < line and v == 0.0 and u_min >= -b * 1.1
