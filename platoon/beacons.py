"""What a vehicle's beacon carries: the one definition the Python laws' V2V link
(:class:`platoon.comms.V2VLink`) and the feed of SUMO's CC model
(:mod:`platoon.sumo.ccfeed`) both follow.

A packet of sender ``j`` sent at ``t_b`` holds, as Plexe's beacons do (plexe-pyapi
``get_vehicle_data``: the CC model's ``carFollowModel.ccsa``): ``t_b``, position, speed,
the *measured* acceleration (realised over the step that ended at ``t_b``: SUMO's
``getAcceleration``) and the *controller* acceleration (the command ``j`` applied over that
step).  The controller acceleration is the command as the vehicle can realise it
(:func:`controller_accelerations`): within its limits and, where speeds stop at 0 (SUMO),
not below ``-v / dt``, which is what the CC model stores (its ``_v`` returns
``max(0, v + u dt)`` and ``finalizeSpeed`` keeps ``(v_next - v) / dt``).  The leader's is its
command before its actuator lag, whatever drives it.

Which of the two accelerations the laws read as the sender's acceleration is the experiment's
``comms.beacon_acceleration`` (:func:`acceleration_signal`): the CC model's
``useControllerAcceleration`` (``carFollowModel.ccca``), read the same way by every law,
Python or CC.  Receivers predict positions and speeds with the measured one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from platoon.errors import InputError

if TYPE_CHECKING:
    from platoon.config import Experiment

__all__ = ["BEACON_ACCELERATIONS", "acceleration_signal", "check_cc_feed",
           "controller_accelerations"]

#: ``comms.beacon_acceleration`` values.
BEACON_ACCELERATIONS = ("controller", "measured")


def acceleration_signal(beacon_acceleration: str) -> str:
    """The packet field a law reads as its neighbour's acceleration: ``"command"`` (the
    controller acceleration) or ``"acceleration"`` (the measured one)."""
    if beacon_acceleration not in BEACON_ACCELERATIONS:
        raise ValueError(f"beacon_acceleration: {beacon_acceleration!r} is not one of "
                         f"{BEACON_ACCELERATIONS}")
    return "command" if beacon_acceleration == "controller" else "acceleration"


def controller_accelerations(u: np.ndarray, v: np.ndarray, step_s: float, stops: bool,
                             out: np.ndarray | None = None) -> np.ndarray:
    """The controller accelerations packets carry, from the commands ``u`` applied over a
    step (already within the vehicles' limits) and the speeds ``v`` at its start.

    ``stops``: speeds stop at 0 (SUMO): ``max(u, -v / dt)``, the CC model's bound (a car at
    rest asking to brake has a controller acceleration of 0).  NaN (a vehicle nobody
    commands) stays NaN.
    """
    if out is None:
        out = np.array(u, dtype=float)
    else:
        np.copyto(out, u)
    if stops:
        np.maximum(out, -np.asarray(v, dtype=float) / step_s, out=out)
    return out


def check_cc_feed(exp: Experiment, file: str) -> None:
    """Refuse, for a ``cc-`` controller, what SUMO's CC model cannot be fed identically to its
    Python twin (one line naming the field)."""
    name = exp.controller.protocol
    models = tuple(exp.comms.channel.models)
    if exp.comms.enabled and models != ("bernoulli",):
        raise InputError(f"{name!r}: the CC model's feed (platoon.sumo.ccfeed) draws only the "
                         f"bernoulli channel's losses; {', '.join(models)} would not reach it "
                         "as they reach its Python twin; use channel.models = [\"bernoulli\"] "
                         "(comms.loss) for a cc- controller", file=file,
                         field="comms.channel.models")
    if exp.comms.enabled and not exp.comms.radar:
        raise InputError(f"{name!r}: SUMO's CC model measures the gap (and, for Ploeg and ACC, "
                         "the predecessor's speed) with its own radar every step, so its "
                         "Python twin must too; set comms.radar = true", file=file,
                         field="comms.radar")
    s = exp.sensing
    if s.position_noise_m > 0 or s.speed_noise_mps > 0:
        field = "sensing.position_noise_m" if s.position_noise_m > 0 else \
            "sensing.speed_noise_mps"
        raise InputError(f"{name!r}: SUMO's CC model reads SUMO's exact radar and the data it "
                         "is fed, so the tool's sensor noise would reach only its Python twin; "
                         "set it to 0 for the CC model", file=file, field=field)
