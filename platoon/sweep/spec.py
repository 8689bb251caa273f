r"""Sweep files: strict loading and expansion into runs with stable ids and seeds.

Sweep file
----------
A strictly validated TOML file::

    name = "saturated-scale"          # default: the file's stem (and --out runs/<name>)
    description = "..."               # optional, free text
    base = "../experiment.toml"       # base experiment: a path (relative to this file) ...
    repetitions = 1                   # K runs per assignment, each with its own seed
    seed = 0                          # master seed (default: the base experiment's seed)
    timeout_per_run_s = 600.0         # optional; --timeout-per-run overrides it

    [base]                            # ... or an inline experiment table; with
    duration_s = 30.0                 # base_file = "path" both are merged (table wins)

    [set]                             # fields set over the base (a file or a table), as
    "controller.topology" = "bidirectional"   # platoon run --set sets them

    [grid]                            # cartesian product over dotted experiment fields
    "controller.protocol" = ["compositional", "conventional", "naive"]
    "platoon.size" = [5, 10, 20]

    [zip]                             # lists of equal length, varied together
    "controller.L1.limit" = [0.5, 1.0]
    "controller.L2.limit" = [0.5, 1.0]

A swept value replaces the base's value at that field (a table value replaces the whole
table).  Runs are ordered as ``itertools.product(grid axes..., zip axis, repetitions)`` in the
file's key order.  Every expanded run is validated with
:func:`platoon.config.experiment_from_dict` before anything runs.

Run ids and seeds
-----------------
``run_id = f"{index:04d}-{label}-rep={r}"`` where ``label`` joins ``short=value`` for every
swept field (``short`` is the shortest dotted suffix that is unique among the swept fields),
e.g. ``0007-protocol=naive-size=10-rep=0``; when that is too long the label is an 8-digit hash
of the assignment.  The run's seed (``Experiment.seed``) is::

    int(sha256(json({"params": assignment, "repetition": r, "seed": master}))[:8], 16) & 0x7fffffff

(canonical JSON, sorted keys), unless ``seed`` itself is a swept field.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import re
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from platoon.config import merge_tables
from platoon.errors import InputError
from platoon.schema import Loader, read_toml

RUN_ID_MAX_CHARS = 96
#: Longest per-run timeout [s]: what the operating system's waits take (``threading.
#: TIMEOUT_MAX``, about 292 years); longer ones overflowed the wait (issue 21).
TIMEOUT_MAX_S = float(__import__("threading").TIMEOUT_MAX)


@dataclass(frozen=True)
class SweepFileSpec:
    """Top-level keys of a sweep file (see the module docstring)."""

    name: str | None = None
    description: str | None = None
    base: Any = None
    base_file: str | None = None
    repetitions: int = 1
    seed: int | None = None
    timeout_per_run_s: float | None = None
    grid: Any = None
    zip: Any = None
    set: Any = None


@dataclass(frozen=True)
class RunSpec:
    """One expanded run of a sweep.

    Attributes
    ----------
    index : position in the sweep (0-based).
    run_id : stable, readable id (also the name of ``runs/<run_id>/``).
    params : swept dotted field -> value.
    repetition : repetition index in ``0..repetitions-1``.
    seed : the run's ``Experiment.seed``.
    experiment : the resolved experiment as a TOML-shaped dict.
    """

    index: int
    run_id: str
    params: dict
    repetition: int
    seed: int
    experiment: dict


@dataclass(frozen=True)
class Sweep:
    """A validated, expanded sweep file."""

    name: str
    file: Path
    text: str
    fields: tuple[str, ...]
    runs: tuple[RunSpec, ...]
    repetitions: int
    master_seed: int
    timeout_s: float | None
    fingerprint: str

    def plan(self) -> dict:
        """The resolved list of runs as written to ``plan.json``."""
        return {
            "schema": 1,
            "name": self.name,
            "sweep_file": str(self.file),
            "fingerprint": self.fingerprint,
            "fields": list(self.fields),
            "repetitions": self.repetitions,
            "master_seed": self.master_seed,
            "runs": [dataclasses.asdict(r) for r in self.runs],
        }

def _experiment_schema() -> type:
    from platoon.config import Experiment

    return Experiment


def _check_field(dotted: str, file: str, table: str, values: list | None = None) -> None:
    """Refuse a dotted key that is not a field of the experiment schema."""
    cls = _experiment_schema()
    parts = dotted.split(".")
    where = ""
    for i, part in enumerate(parts):
        if cls is None or not dataclasses.is_dataclass(cls):
            raise InputError(
                f"{where!r} is not a table, so {dotted!r} names no experiment field",
                file=file, field=f"{table}.{dotted}",
            )
        hints = typing.get_type_hints(cls)
        names = [f.name for f in dataclasses.fields(cls) if f.init and f.name != "base_dir"]
        if part not in names:
            close = difflib.get_close_matches(part, names, n=1)
            hint = f" (did you mean {'.'.join(parts[:i] + [close[0]])!r}?)" if close else ""
            scope = f"[{where}]" if where else "the experiment"
            given = f" (values {values!r})" if values is not None else ""
            raise InputError(
                f"unknown experiment field{given}{hint}; allowed keys of {scope}: "
                f"{', '.join(sorted(names))}",
                file=file, field=f"{table}.{dotted}",
            )
        tp = hints[part]
        optional = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(optional) == 1 and dataclasses.is_dataclass(optional[0]):
            tp = optional[0]  # an optional table (``[controller.acc]``, a channel model's)
        where = ".".join(parts[: i + 1])
        cls = tp if dataclasses.is_dataclass(tp) else None


def _flatten_axes(data: Any, file: str, table: str, prefix: str = "") -> dict[str, list]:
    """``{"a.b": [...]}`` and nested tables ``{"a": {"b": [...]}}`` alike as dotted keys."""
    if not isinstance(data, dict):
        raise InputError(f"expected a table of dotted field = [values], got {data!r}", file=file,
                         field=table)
    out: dict[str, list] = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten_axes(value, file, table, dotted + "."))
        elif isinstance(value, list):
            out[dotted] = value
        else:
            raise InputError(
                f"expected a list of values, got {value!r} (a single value belongs in [base])",
                file=file, field=f"{table}.{dotted}",
            )
    return out


def _dotted_keys(table: dict, cls: type | None = None, prefix: str = "") -> list[str]:
    """The dotted experiment fields a nested table sets: walked through the schema's tables
    (a table value of a field that takes a table, e.g. ``sumo.vtype``, is one field)."""
    cls = cls or _experiment_schema()
    hints = typing.get_type_hints(cls)
    out = []
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        tp = hints.get(key)
        if isinstance(value, dict) and tp is not None:
            sub = tp if dataclasses.is_dataclass(tp) else next(
                (a for a in typing.get_args(tp) if dataclasses.is_dataclass(a)), None)
            if sub is not None:
                out.extend(_dotted_keys(value, sub, dotted + "."))
                continue
        out.append(dotted)
    return out


def _set_dotted(data: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[parts[-1]] = copy.deepcopy(value)


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


def canonical_json(obj: Any) -> str:
    """``obj`` as canonical JSON (sorted keys, no spaces, finite numbers only)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_seed(params: dict, repetition: int, master_seed: int) -> int:
    """The seed of a run: a stable hash of its assignment, repetition and the master seed.

    Parameters
    ----------
    params : swept dotted field -> value.
    repetition : repetition index.
    master_seed : the sweep's master seed.

    Returns
    -------
    int
        In ``0 .. 2**31 - 1``; independent of Python's randomised ``hash()``.
    """
    text = canonical_json({"params": params, "repetition": repetition, "seed": master_seed})
    return int(hashlib.sha256(text.encode()).hexdigest()[:8], 16) & 0x7FFFFFFF


def _short_names(fields: Sequence[str]) -> dict[str, str]:
    out = {}
    for f in fields:
        parts = f.split(".")
        for k in range(1, len(parts) + 1):
            short = ".".join(parts[-k:])
            if sum(1 for g in fields if g == short or g.endswith("." + short)) == 1:
                out[f] = short
                break
        else:  # pragma: no cover - fields are distinct
            out[f] = f
    return out


def _value_label(value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (int, float, str)):
        text = str(value)
    else:
        text = "h" + hashlib.sha256(canonical_json(value).encode()).hexdigest()[:6]
    text = re.sub(r"[^A-Za-z0-9._+-]+", "_", text)
    return text[:24] or "_"


def make_run_id(index: int, params: dict, repetition: int, width: int = 4) -> str:
    """The readable run id, e.g. ``0007-protocol=naive-size=10-rep=0``."""
    short = _short_names(list(params))
    label = "-".join(f"{short[k]}={_value_label(v)}" for k, v in params.items())
    head = f"{index:0{width}d}"
    run_id = f"{head}-{label}-rep={repetition}" if label else f"{head}-rep={repetition}"
    if len(run_id) > RUN_ID_MAX_CHARS:
        digest = hashlib.sha256(canonical_json(params).encode()).hexdigest()[:8]
        run_id = f"{head}-{digest}-rep={repetition}"
    return run_id


def load_sweep(path: str | Path, *, allow_large: bool = False, preflight: bool = True) -> Sweep:
    """Read, strictly validate and expand a sweep file.

    Parameters
    ----------
    path : the sweep TOML file.
    allow_large : override the per-run resource limits (``--allow-large``).
    preflight : check every expanded run completely before returning — its leader CSV,
        protocol, SUMO road and resource estimate (:func:`platoon.preflight.check_run`),
        not only its schema.

    Returns
    -------
    Sweep
        Every run expanded, seeded and validated as an experiment.

    Raises
    ------
    InputError
        Unknown keys or fields, empty or conflicting axes, a value the experiment schema
        refuses (naming the sweep file, the run and the field), a missing base file.
    """
    from platoon.config import check_name, experiment_from_dict, to_dict

    path = Path(path)
    file = str(path)
    data = read_toml(path)
    text = path.read_text(encoding="utf-8")  # read_toml refused anything that is not UTF-8
    spec: SweepFileSpec = Loader(file).load(SweepFileSpec, data, "")
    here = path.resolve().parent

    base: dict = {}
    base_dir = str(here)
    base_file = spec.base_file
    if isinstance(spec.base, str):
        if base_file is not None:
            raise InputError("give the base file either as base = \"path\" or as base_file, "
                             "not both", file=file, field="base")
        base_file = spec.base
        inline: dict = {}
    elif spec.base is None or isinstance(spec.base, dict):
        inline = spec.base or {}
    else:
        raise InputError(f"expected a path string or a table, got {spec.base!r}", file=file,
                         field="base")
    if base_file is not None:
        bpath = Path(base_file)
        if not bpath.is_absolute():
            bpath = here / bpath
        if not bpath.is_file():
            raise InputError(f"base experiment {str(bpath)!r} not found (paths are relative to "
                             "the sweep file)", file=file, field="base_file" if
                             spec.base_file else "base")
        base = read_toml(bpath)
        base_dir = str(bpath.resolve().parent)
    if "base_dir" in inline:
        raise InputError("base_dir is set by the sweep (the base file's directory)", file=file,
                         field="base.base_dir")
    base = merge_tables(base, inline)
    if spec.set is not None:  # fields set over the base, as --set sets them (issue 21)
        from platoon.config import overrides_table

        if not isinstance(spec.set, dict) or not spec.set:
            raise InputError(f"expected a table of dotted field = value, got {spec.set!r}",
                             file=file, field="set")
        over = overrides_table(spec.set, field="set")
        for key in _dotted_keys(over):
            _check_field(key, file, "set")
        base = merge_tables(base, over)
    base.setdefault("base_dir", base_dir)

    if spec.repetitions < 1:
        raise InputError(f"{spec.repetitions!r} is not allowed; must be >= 1", file=file,
                         field="repetitions")
    if spec.timeout_per_run_s is not None and not 0 < spec.timeout_per_run_s <= \
            TIMEOUT_MAX_S:
        raise InputError(f"{spec.timeout_per_run_s!r} is not allowed; must be > 0 and at most "
                         f"{TIMEOUT_MAX_S:.3g} s (leave it out for no timeout)", file=file,
                         field="timeout_per_run_s")
    grid = _flatten_axes(spec.grid, file, "grid") if spec.grid is not None else {}
    zipped = _flatten_axes(spec.zip, file, "zip") if spec.zip is not None else {}
    if spec.grid is not None and not grid:
        raise InputError("is empty; give at least one dotted field = [values]", file=file,
                         field="grid")
    if spec.zip is not None and not zipped:
        raise InputError("is empty; give at least one dotted field = [values]", file=file,
                         field="zip")
    for table, axes in (("grid", grid), ("zip", zipped)):
        for key, values in axes.items():
            _check_field(key, file, table, values)
            if not values:
                raise InputError("is an empty list; give at least one value", file=file,
                                 field=f"{table}.{key}")
            bad = [v for v in values if not _finite(v)]
            if bad:
                raise InputError(f"{bad[0]!r} is not allowed; values must be finite", file=file,
                                 field=f"{table}.{key}")
    lengths = {k: len(v) for k, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        desc = ", ".join(f"{k} has {n}" for k, n in lengths.items())
        raise InputError(f"lists of different lengths ({desc}); zipped lists must have equal "
                         "length", file=file, field="zip")
    fields = list(grid) + list(zipped)
    for a, b in itertools.combinations(fields, 2):
        if a == b or a.startswith(b + ".") or b.startswith(a + "."):
            raise InputError(f"{a!r} and {b!r} overlap; sweep each field once", file=file,
                             field="grid" if a in grid and b in grid else "zip")
    if "seed" in fields and spec.repetitions > 1:
        raise InputError("seed is swept, so repetitions would repeat identical runs; use "
                         "repetitions = 1 (or do not sweep seed: each repetition gets its own "
                         "derived seed)", file=file, field="repetitions")
    if not fields and spec.repetitions == 1:
        raise InputError("nothing to sweep: give a [grid] or [zip] table (or repetitions > 1)",
                         file=file)
    name = spec.name or path.stem
    check_name(name, file, "name")
    master = spec.seed if spec.seed is not None else base.get("seed", 0)
    if not isinstance(master, int) or isinstance(master, bool):
        raise InputError(f"expected an integer, got {master!r}", file=file, field="base.seed")

    axes = [[(k, v) for v in vals] for k, vals in grid.items()]
    if zipped:
        n = next(iter(lengths.values()))
        axes.append([tuple((k, vals[i]) for k, vals in zipped.items()) for i in range(n)])
    combos = []
    for combo in itertools.product(*axes):
        params: dict = {}
        for item in combo:
            if item and isinstance(item[0], tuple):
                params.update(dict(item))
            else:
                params[item[0]] = item[1]
        params = {f: params[f] for f in fields}
        for r in range(spec.repetitions):
            combos.append((params, r))
    width = max(4, len(str(len(combos) - 1)))
    runs = []
    cache: dict = {}
    for index, (params, r) in enumerate(combos):
        run_id = make_run_id(index, params, r, width)
        seed = params["seed"] if "seed" in params else run_seed(params, r, master)
        d = copy.deepcopy(base)
        for key, value in params.items():
            _set_dotted(d, key, value)
        d["seed"] = seed
        if "name" not in params:
            d["name"] = f"{name}-{run_id}"
        try:
            exp = experiment_from_dict(d, file=file)
            if preflight:
                _preflight(exp, file, allow_large, cache)
        except InputError as exc:
            raise _run_error(exc, file, run_id, grid, zipped, base_file) from None
        runs.append(RunSpec(index, run_id, params, r, seed, to_dict(exp)))
    ident = [(r.run_id, r.params, r.repetition, r.seed,
              {k: v for k, v in r.experiment.items() if k != "base_dir"}) for r in runs]
    fingerprint = hashlib.sha256(canonical_json(ident).encode()).hexdigest()
    return Sweep(name, path, text, tuple(fields), tuple(runs), spec.repetitions, master,
                 spec.timeout_per_run_s, fingerprint)


def _preflight(exp: Any, file: str, allow_large: bool, cache: dict) -> None:
    """:func:`platoon.preflight.check_run` for one expanded run; the road and the leader
    CSV of runs that share them are checked once."""
    from platoon import preflight
    from platoon.config import to_dict

    preflight.check_resources(exp, file, allow_large=allow_large)
    key = canonical_json({k: v for k, v in to_dict(exp).items() if k not in ("name", "seed")})
    if key not in cache:
        preflight.check_run(exp, file, allow_large=allow_large,
                            roads=cache.setdefault("roads", {}))
        cache[key] = True


def _run_error(exc: InputError, file: str, run_id: str, grid: dict, zipped: dict,
               base_file: str | None) -> InputError:
    """Re-address a schema error of an expanded run to the sweep file and its field."""
    message = exc.reason
    where = exc.field or ""
    for table, axes in (("grid", grid), ("zip", zipped)):
        for key in axes:
            if where == key or where.startswith(key + ".") or where.startswith(key + "["):
                return InputError(f"{message} (a swept value; run {run_id})", file=file,
                                  field=f"{table}.{key}")
    source = f"the base experiment {base_file!r}" if base_file else "[base]"
    return InputError(f"{message} (from {source}; run {run_id})", file=file,
                      field=f"base.{where}" if where else "base")

