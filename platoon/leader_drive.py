"""How the leader is commanded: its profile's acceleration, or the controllers Plexe's demos
give their leader.

The leader is a vehicle like the others (its actuator lag is ``actuation.leader_lag_s``);
what it is *commanded* is ``leader.drive``:

``profile`` (default)
    The profile's acceleration as written (:func:`platoon.runner._leader_command`): the
    disturbance the file describes, whatever the leader's own state.
``fixed-acceleration``
    Plexe's ``set_fixed_acceleration(leader, True, -decel)`` (plexe-pyapi
    ``examples/brakedemo.py``): from ``start_s`` the leader is commanded ``-decel_mps2``
    until it stands still.  Through a lag this differs from ``profile``, which stops
    commanding the deceleration when the *profile* reaches 0 and lets a lagged leader creep
    to a halt: here the leader brakes at the full command until it really stops, as a CC car
    whose controller acceleration is floored at ``-v / dt`` (``MSCFModel_CC::_v``).
``cruise-control``
    The cruise controller of SUMO's CC model, ``MSCFModel_CC::_cc`` (Rajamani, *Vehicle
    Dynamics and Control*, eq. 5.5 without the integral term),
    ``u = clip(kp (v_des - v), -decel_mps2, accel_mps2)``, tracking the profile's speed as
    the desired speed, refreshed every ``[leader.cruise] update_s`` from ``start_s``: Plexe's
    ``SinusoidalScenario`` (``src/plexe/scenarios/SinusoidalScenario.cc``), whose leader's
    ACC, with nobody ahead, is its cruise controller, and whose desired speed is set every
    0.1 s to ``leaderSpeed + A sin(2 pi f (t - startOscillating))``.  With a 2.78 m/s, 0.2 Hz
    sinusoid (3.5 m/s^2 at its steepest) the 1.5 m/s^2 bounds clip it: the leader's speed is
    not the profile's, as in Plexe.

Both closed-loop drives read the leader's measured speed, so the leader's command is a
function ``(t, v_0) -> u_0``; with ``profile`` the speed does not enter.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from platoon.errors import InputError

if TYPE_CHECKING:
    from platoon.config import Experiment
    from platoon.leader import LeaderProfile

__all__ = ["DRIVES", "check_drive", "leader_drive", "vehicles_text"]

#: ``leader.drive`` values.
DRIVES = ("profile", "fixed-acceleration", "cruise-control")


def check_drive(exp: Experiment, file: str) -> None:
    """Refuse a ``leader.drive`` (and ``[leader.cruise]``) the profile cannot carry."""
    lead = exp.leader
    if lead.cruise is not None and lead.drive != "cruise-control":
        raise InputError(f"[leader.cruise] is read only with leader.drive = 'cruise-control', "
                         f"not {lead.drive!r}", file=file, field="leader.cruise")
    if lead.drive == "profile":
        return
    if lead.profile == "traffic":
        raise InputError(f"drive {lead.drive!r} commands the leader; profile 'traffic' leaves "
                         "it to SUMO (use drive = 'profile')", file=file, field="leader.drive")
    if lead.drive == "fixed-acceleration":
        if lead.profile != "braking" or (lead.step_to_mps or 0.0) != 0.0:
            raise InputError("drive 'fixed-acceleration' (Plexe's set_fixed_acceleration) "
                             "brakes the leader at decel_mps2 until it stands still: it needs "
                             "profile = 'braking' with step_to_mps = 0", file=file,
                             field="leader.drive")
        return
    c = lead.cruise
    if c is None:
        return
    for name in ("kp", "accel_mps2", "decel_mps2"):
        value = getattr(c, name)
        if not value > 0:
            raise InputError(f"{value!r} is not allowed; must be > 0", file=file,
                             field=f"leader.cruise.{name}")
    k = c.update_s / exp.step_s
    if not c.update_s > 0 or abs(k - round(k)) > 1e-9 * max(1.0, k):
        raise InputError(f"{c.update_s!r} is not allowed; a positive multiple of step_s = "
                         f"{exp.step_s!r} (the desired speed is refreshed on steps; step_s: "
                         "every step)", file=file, field="leader.cruise.update_s")


def leader_drive(exp: Experiment,
                 profile: LeaderProfile) -> Callable[[float, float], float] | None:
    """The leader's command ``u_0 = drive(t, v_0)`` of ``leader.drive``, or ``None`` for
    ``profile`` (the runner's profile command).

    Parameters
    ----------
    exp : Experiment
    profile : LeaderProfile
        The leader's profile (its speed is the cruise controller's desired speed).
    """
    lead = exp.leader
    if lead.drive == "fixed-acceleration":
        start, decel = lead.start_s, lead.decel_mps2

        def fixed(t: float, v0: float) -> float:
            # a standing leader asks for nothing (the CC model's u >= -v/dt at v = 0)
            return -decel if t >= start - 1e-9 and v0 > 0.0 else 0.0

        return fixed
    if lead.drive == "cruise-control":
        from platoon.config import CruiseSpec

        c = lead.cruise or CruiseSpec()
        start, every = lead.start_s, c.update_s
        lo, hi, kp = -c.decel_mps2, c.accel_mps2, c.kp

        def desired(t: float) -> float:
            if t < start - 1e-9:
                return profile.speed(t)
            k = math.floor((t - start) / every + 1e-9)  # the last refresh at or before t
            return profile.speed(start + k * every)

        def cruise(t: float, v0: float) -> float:
            return min(hi, max(lo, kp * (desired(t) - v0)))

        return cruise
    return None


def vehicles_text(exp: Experiment, command_source: str | None = None) -> str:
    """One paragraph of the run report: the actuators (the leader's said apart), how the
    leader is commanded, what the beacons' acceleration is and what ``command_mps2`` holds.
    """
    import numpy as np

    from platoon.analysis.metrics import COMMAND_SOURCES

    lag = np.atleast_1d(np.asarray(exp.actuation.lag_s, float))
    follow = lag[1:] if lag.size > 1 else lag
    lead_lag = float(exp.actuation.leader_lag_s)
    engine = ("the CC model's backward-Euler engine, output clamped to the limits"
              if exp.actuation.lag_model == "plexe" else "exact discretisation")
    if exp.controller.protocol in ("sumo-acc", "sumo-cacc"):
        act = ("Followers: SUMO's own car-following model, which takes no actuator lag "
               "(actuation.lag_s does not reach it); ")
    elif (follow > 0).any():
        lo, hi = float(follow.min()), float(follow.max())
        span = f"{lo:g} s" if lo == hi else f"{lo:g}-{hi:g} s"
        act = f"Followers: first-order actuator lag {span} ({engine}); "
    else:
        act = "Followers: no actuator lag; "
    if lead_lag > 0:
        same = (follow == lead_lag).all() and exp.controller.protocol not in (
            "sumo-acc", "sumo-cacc")
        act += f"the leader: lag {lead_lag:g} s" + (" (as the followers)." if same else ".")
    else:
        act += "the leader: no actuator (it realises its command at once)."
    lead = exp.leader
    drive = {"profile": f"its {lead.profile} profile's acceleration as written",
             "fixed-acceleration": f"a fixed {-lead.decel_mps2:g} m/s² from {lead.start_s:g} s "
                                   "until it stands still (Plexe's set_fixed_acceleration)",
             "cruise-control": f"a cruise controller tracking its {lead.profile} profile's "
                               "speed (Plexe's CC)"}[lead.drive]
    text = f"{act} The leader is commanded {drive}."
    if exp.comms.enabled or exp.controller.protocol.startswith(("cc-", "path", "ploeg")):
        text += (f" Beacons carry the {exp.comms.beacon_acceleration} acceleration as the one "
                 "the laws read.")
    if command_source is not None:
        text += f" command_mps2: {COMMAND_SOURCES.get(command_source, command_source)}."
    return text
