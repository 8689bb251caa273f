"""A map's points: the experiment at every (x, y) of the grid, per controller.

Each point is the experiment file with the ``--set`` overrides, then the two axis values
(set as ``--set`` would set them, before the experiment is resolved, so that what follows
from them — the initial speed from ``leader.speed_mps``, the leader's entry of
``actuation.lag_s`` from ``actuation.leader_lag_s`` — follows), then, with
``--controllers``, the controller as ``platoon compare`` sets it
(:func:`platoon.runner.with_protocol`: its own spacing policy and defaults) with the axis
values kept.  Every point keeps the experiment's seed: the map meets the same random draws
(V2V losses, sensor noise) everywhere, and ``platoon run FILE --set X=x --set Y=y`` reruns a
point exactly.

A point the experiment schema or the run checks refuse (a headway of 0, a lag that order 3
cannot take, a resource limit) is *invalid*: it is recorded with its reason and drawn as
such; the rest of the map runs.  The points become the runs of a sweep
(:class:`platoon.sweep.spec.Sweep`) so that the sweep machinery runs and resumes them.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from platoon.config import Experiment, check_name, experiment_from_dict, merge_tables, to_dict
from platoon.errors import InputError
from platoon.maps.axes import Axis
from platoon.schema import read_toml
from platoon.sweep.spec import RunSpec, Sweep, _set_dotted, canonical_json

#: Fields :func:`platoon.runner.with_protocol` may set (an axis on one is set again after it).
_PROTOCOL_FIELDS = ("controller.", "platoon.spacing_policy", "platoon.headway_s",
                    "platoon.standstill_m", "actuation.lag_model")


@dataclass(frozen=True)
class MapPoint:
    """One cell of a map.

    Attributes
    ----------
    index : its position among all points (controllers, then y, then x).
    run_id : its run id in the sweep directory.
    controller : the ``--controllers`` entry, or None (the file's own law).
    ix, iy : its indices along the axes.
    x, y : the axis values.
    experiment : the resolved experiment, or None when the point is invalid.
    reason : why it is invalid (None: valid).
    """

    index: int
    run_id: str
    controller: str | None
    ix: int
    iy: int
    x: Any
    y: Any
    experiment: Experiment | None
    reason: str | None


@dataclass(frozen=True)
class MapPlan:
    """The points of a map and the sweep that runs them."""

    name: str
    file: Path
    x: Axis
    y: Axis
    controllers: tuple[str | None, ...]
    points: tuple[MapPoint, ...]
    sweep: Sweep
    overrides: dict

    @property
    def experiments(self) -> dict[str, Experiment]:
        """The valid points' experiments by run id."""
        return {p.run_id: p.experiment for p in self.points if p.experiment is not None}

    @property
    def invalid(self) -> dict[str, str]:
        """The invalid points' reasons by run id."""
        return {p.run_id: p.reason for p in self.points if p.reason is not None}

    def meta(self) -> dict:
        """``map.json``: what the map is, for its report."""
        def axis(a: Axis) -> dict:
            return {"key": a.key, "values": list(a.values), "log": a.log, "text": a.text}

        return {"schema": 1, "name": self.name, "experiment_file": str(self.file),
                "x": axis(self.x), "y": axis(self.y),
                "controllers": list(self.controllers), "overrides": self.overrides,
                "points": [{"run_id": p.run_id, "controller": p.controller, "ix": p.ix,
                            "iy": p.iy, "x": p.x, "y": p.y, "invalid": p.reason}
                           for p in self.points]}


def _is_table(key: str) -> bool:
    """The dotted key names a table of the experiment (not a value)."""
    cls: Any = Experiment
    for part in key.split("."):
        hints = typing.get_type_hints(cls)
        tp = hints.get(part)
        if tp is None:
            return False
        args = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
        cls = next((a for a in args if dataclasses.is_dataclass(a)), None)
        if cls is None:
            return False
    return True


def _reason(exc: InputError) -> str:
    where = f"{exc.field}: " if exc.field else ""
    return f"{where}{exc.reason}".replace("\n", " ")


def plan_map(file: str | Path, x: Axis, y: Axis, *, controllers: list[str] | None = None,
             overrides: dict | None = None, name: str | None = None,
             allow_large: bool = False, batched: bool = True) -> MapPlan:
    """Every point of the map of ``file`` over ``x`` and ``y`` (see the module docstring).

    Parameters
    ----------
    file : the experiment file.
    x, y : the axes (:func:`platoon.maps.axes.parse_axis`).
    controllers : one map per controller (names of :data:`platoon.config.CONTROLLER_NAMES`),
        or None for the file's own.
    overrides : ``--set`` and ``--plant`` as one nested table.
    name : the map's name (default ``<experiment name>-map``).
    allow_large : run points above the resource limits.
    batched : the ideal-plant points will run in batches (whose laws are checked there).

    Raises
    ------
    InputError
        The file is not an experiment, the axes coincide or overlap, a key names a table,
        an unknown controller, a bad name.  Points themselves never raise: they are invalid.
    """
    from platoon.config import CONTROLLER_NAMES
    from platoon.runner import with_protocol

    path = Path(file)
    where = str(path)
    data = read_toml(path)
    if not data:
        raise InputError("is empty: a map needs an experiment", file=where)
    overrides = overrides or {}
    data = merge_tables(data, overrides)
    data.setdefault("base_dir", str(path.resolve().parent))
    for a in x.keys:
        for b in y.keys:
            if a == b or a.startswith(b + ".") or b.startswith(a + "."):
                raise InputError(f"--x {a!r} and --y {b!r} overlap; map two different "
                                 "fields", field="--y")
    for axis, opt in ((x, "--x"), (y, "--y")):
        for k in axis.keys:
            if _is_table(k):
                raise InputError(f"{k!r} is a table, not a value; map one of its fields "
                                 f"(e.g. {k}.gain)", field=opt)
    for c in controllers or ():
        if c not in CONTROLLER_NAMES:
            raise InputError(f"unknown controller {c!r}; allowed: {', '.join(CONTROLLER_NAMES)}",
                             field="--controllers")
    base = experiment_from_dict(copy.deepcopy(data), file=where)  # the file itself is sound
    name = name or f"{base.name}-map"
    check_name(name, where, "--name")
    ctls: tuple[str | None, ...] = tuple(controllers) if controllers else (None,)
    fields = (["controller"] if controllers else []) + [*x.keys, *y.keys]
    points, runs = [], []
    cache: dict = {}
    index = 0
    width = max(4, len(str(len(ctls) * len(x.values) * len(y.values) - 1)))
    from platoon.sweep.spec import make_run_id

    for c in ctls:
        for iy, yv in enumerate(y.values):
            for ix, xv in enumerate(x.values):
                params = {"controller": c} if controllers else {}
                params.update({k: xv for k in x.keys})
                params.update({k: yv for k in y.keys})
                run_id = make_run_id(index, params, 0, width)
                d = copy.deepcopy(data)
                for k, v in params.items():
                    if k != "controller":
                        _set_dotted(d, k, v)
                d["name"] = f"{name}-{run_id}"[:200]
                d.setdefault("output", {})["report"] = False
                exp, reason = None, None
                try:
                    exp = experiment_from_dict(d, file=where)
                    if c is not None:
                        exp = _with_controller(exp, c, x, y, where, with_protocol)
                    _check(exp, where, allow_large, cache, batched)
                except InputError as exc:
                    exp, reason = None, _reason(exc)
                points.append(MapPoint(index, run_id, c, ix, iy, xv, yv, exp, reason))
                runs.append(RunSpec(index, run_id, params, 0, exp.seed if exp else base.seed,
                                    to_dict(exp) if exp is not None else d))
                index += 1
    ident = [(r.run_id, r.params, r.repetition, r.seed,
              {k: v for k, v in r.experiment.items() if k != "base_dir"}) for r in runs]
    fingerprint = hashlib.sha256(canonical_json(ident).encode()).hexdigest()
    text = _describe(path, x, y, ctls, overrides)
    sweep = Sweep(name, path, text, tuple(fields), tuple(runs), 1, base.seed, None, fingerprint)
    return MapPlan(name, path, x, y, ctls, tuple(points), sweep, overrides)


def _check(exp: Experiment, file: str, allow_large: bool, cache: dict, batched: bool) -> None:
    """The run checks of :func:`platoon.preflight.check_run`; a point for the batched plant
    has its law built (its assumptions checked) in its batch, which reports it invalid as
    this would."""
    from platoon import preflight
    from platoon.batch import unsupported
    from platoon.leader import leader_profile

    if batched and unsupported(exp) is None:
        preflight.check_resources(exp, file, allow_large=allow_large)
        leader_profile(exp)  # a leader CSV read and checked
        return
    preflight.check_run(exp, file, allow_large=allow_large, roads=cache.setdefault("roads", {}))


def _with_controller(exp: Experiment, controller: str, x: Axis, y: Axis, file: str,
                     with_protocol) -> Experiment:
    """``exp`` under ``controller`` as ``platoon compare`` sets it, the axis values kept."""
    new = with_protocol(exp, controller, file)
    touched = [k for a in (x, y) for k in a.keys if k.startswith(_PROTOCOL_FIELDS)]
    if touched:
        d = to_dict(new)
        for k in touched:
            _set_dotted(d, k, _value_of(exp, k))
        new = experiment_from_dict(d, file=file)
    return dataclasses.replace(new, name=exp.name)


def _value_of(exp: Experiment, key: str) -> Any:
    node: Any = exp
    for part in key.split("."):
        node = getattr(node, part)
    return list(node) if isinstance(node, tuple) else node


def _describe(path: Path, x: Axis, y: Axis, controllers, overrides: dict) -> str:
    """The map as TOML text (the sweep directory's ``sweep.toml``)."""
    import tomli_w

    table = {"map": {"experiment": str(path), "x": x.text, "y": y.text}}
    if controllers != (None,):
        table["map"]["controllers"] = list(controllers)
    if overrides:
        table["map"]["set"] = overrides
    return "# platoon map\n" + tomli_w.dumps(table)
