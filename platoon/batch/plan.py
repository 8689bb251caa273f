"""Which points can share a batch, and how many fit in one.

A batch is one vectorised system (:mod:`platoon.batch.system`), so its points must share its
structure — :func:`batch_key`: the platoon size, the step and the horizon, the integrator
and the lag model, the protocol with its order and operator kinds, whether V2V is on (and
radar), the logging interval, which acceleration beacons carry
(``comms.beacon_acceleration``) and PATH's ``use_prediction``. Everything else may differ
from point to point (it becomes one value per vehicle): lengths, limits, spacings, headways,
standstill distances, lags (the leader's too), operator gains and saturation limits, the
peers' parameters, the topology and its weights, the initial state, the leader's motion and
how it is driven (``leader.drive``), the V2V delay, beacon interval, loss and seed, sensor
noise, the seed, ``discard_s``.

:func:`unsupported` says why an experiment cannot be batched at all (then it runs on its
own, through the sweep machinery): not the ideal plant, an operator whose history or
gating the batch does not model (``time-varying``, ``delayed``, ``gps``), or a field this
module does not know (a feature added later) set away from its default — among them a
channel other than ``bernoulli`` (``comms.channel``), ``[controller.fallback]``, vehicle
classes, manoeuvres.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Sequence

from platoon.config import Experiment

#: Bytes of record a batch may hold (its trajectories in memory, see
#: :mod:`platoon.batch.engine`).
RECORD_BUDGET_BYTES = 256 * 2**20
#: Operator kinds the batched law implements (per-vehicle gains and limits).
BATCHED_KINDS = ("linear", "saturated")
#: Every experiment field this version of the batched plant models (or, for ``sumo.*``,
#: ignores: the ideal plant has no SUMO); a field outside this set that a point sets away
#: from its default makes the point unbatchable (it runs on its own).
MODELLED = frozenset({
    "name", "plant", "duration_s", "step_s", "seed", "base_dir",
    "platoon.size", "platoon.length_m", "platoon.accel_max_mps2", "platoon.decel_max_mps2",
    "platoon.spacing_policy", "platoon.spacing_m", "platoon.headway_s",
    "platoon.standstill_m", "platoon.min_gap_m", "platoon.ids",
    "initial.speed_mps", "initial.spacing_error_m", "initial.positions_m",
    "initial.speeds_mps", "initial.leader_position_m",
    "leader.profile", "leader.speed_mps", "leader.start_s", "leader.step_to_mps",
    "leader.amplitude_mps", "leader.frequency_hz", "leader.frequency_end_hz",
    "leader.decel_mps2", "leader.file", "leader.drive", "leader.cruise",
    "controller.protocol", "controller.topology", "controller.order", "controller.lookahead",
    "controller.leader_weight", "controller.edges", "controller.L1", "controller.L2",
    "controller.L3", "controller.acc", "controller.path_cacc", "controller.ploeg_cacc",
    "controller.consensus",
    "comms.enabled", "comms.delay_s", "comms.beacon_interval_s", "comms.loss", "comms.radar",
    "comms.seed", "comms.beacon_acceleration",
    "sensing.position_noise_m", "sensing.speed_noise_mps",
    "actuation.lag_s", "actuation.leader_lag_s", "actuation.lag_model",
    "ideal.integrator",
    "output.log_every", "output.report", "output.discard_s",
})


@functools.cache
def _hints(cls: type) -> dict:
    return typing.get_type_hints(cls)


def _leaves(obj: object, prefix: str = ""):
    """``(dotted name, value, default)`` of every field of a (nested) experiment; a table
    in :data:`MODELLED` (or under ``sumo``) is one leaf."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        path = prefix + f.name
        value = getattr(obj, f.name)
        if path in MODELLED or path == "sumo":
            continue
        if dataclasses.is_dataclass(hints[f.name]) and dataclasses.is_dataclass(value):
            yield from _leaves(value, path + ".")
        else:
            default = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING
                else dataclasses.MISSING)
            yield path, value, default


def unsupported(exp: Experiment) -> str | None:
    """Why ``exp`` cannot run in a batch (None: it can).

    Parameters
    ----------
    exp : a resolved experiment.

    Returns
    -------
    str or None
        One reason in words, e.g. ``"plant = 'sumo'"``.
    """
    if exp.plant != "ideal":
        return f"plant = {exp.plant!r} (the batched plant is the ideal one)"
    c = exp.controller
    for label in c.operator_labels:
        kind = getattr(c, label).kind
        if kind not in BATCHED_KINDS:
            return (f"controller.{label}.kind = {kind!r} (batched: "
                    f"{', '.join(BATCHED_KINDS)})")
    for path, value, default in _leaves(exp):
        if value != default:
            return f"{path} = {value!r} is not modelled by the batched plant"
    return None


def batch_key(exp: Experiment) -> tuple:
    """What the points of one batch share (see the module docstring)."""
    c = exp.controller
    com = exp.comms
    return (exp.n, exp.step_s, exp.steps, exp.ideal.integrator, exp.actuation.lag_model,
            c.protocol, c.order, tuple(getattr(c, label).kind for label in c.operator_labels),
            com.enabled, com.radar if com.enabled else None, exp.output.log_every,
            com.beacon_acceleration,
            c.path_cacc.use_prediction if c.protocol == "path-cacc" else None)


def record_bytes(exp: Experiment, positions: bool) -> int:
    """Bytes of one point's record in a batch (see :mod:`platoon.batch.engine`)."""
    rows = -(-exp.steps // exp.output.log_every)
    return rows * exp.n * (40 if positions else 32)


def plan_batches(exps: Sequence[Experiment], workers: int = 1, *, positions: bool = False,
                 budget_bytes: int = RECORD_BUDGET_BYTES) -> list[list[int]]:
    """Indices of ``exps`` (all batchable) grouped into batches.

    Points of one :func:`batch_key` go together, split into the fewest batches that keep
    each within ``budget_bytes`` of record, rounded up to a multiple of ``workers`` so that
    the workers finish together; points keep their order within a batch.

    Returns
    -------
    list of list of int
    """
    groups: dict[tuple, list[int]] = {}
    for i, e in enumerate(exps):
        groups.setdefault(batch_key(e), []).append(i)
    out = []
    for members in groups.values():
        per = max(1, budget_bytes // max(1, record_bytes(exps[members[0]], positions)))
        count = max(math.ceil(len(members) / per), min(workers, len(members)))
        count = min(len(members), workers * math.ceil(count / workers))
        size = math.ceil(len(members) / count)
        out += [members[k:k + size] for k in range(0, len(members), size)]
    return out
