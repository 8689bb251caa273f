"""SUMO scenarios in ``sumo_scenarios/``: where they are, what they say, how to rebuild them.

A scenario is a directory holding its network sources (plain ``.nod.xml``/``.edg.xml``/
``.con.xml`` with a netconvert configuration ``*.netccfg``, or a netgenerate configuration
``*.netgcfg``), the built ``.net.xml``, the routes ``.rou.xml``, a ``.sumocfg`` and a
``scenario.toml`` describing where the platoon drives::

    description = "Straight 12 km three-lane motorway ..."
    sumocfg = "highway.sumocfg"          # optional: the directory's only *.sumocfg
    network_config = "highway.netccfg"   # optional: the directory's only *.netccfg/*.netgcfg
    route = "platoon"                    # a route id of the routes file ... or
    # edges = ["h0", "h1", "h2"]         # ... an explicit edge list (exactly one of the two)
    lane = 1                             # lane index on the route's first edge
    depart_pos_m = 1000.0                # leader front bumper along the route at start
    speed_limit_mps = 33.33
    background_traffic = false
    warmup_s = 0.0                       # SUMO time simulated before the platoon is inserted

Where the scenarios are
-----------------------
The package is installed non-editable, so the scenarios directory is not found relative to
``platoon/__file__``. :func:`find_scenarios_dir` resolves, first match wins:

1. an explicit ``path`` argument (an error if it is not a directory);
2. the environment variable ``$PLATOON_SCENARIOS`` (an error if set but not a directory);
3. ``sumo_scenarios/`` in the current working directory or any of its ancestors;
4. ``sumo_scenarios/`` next to any ancestor of ``near`` (e.g. the experiment file's path);
5. the copy installed with the package (``pip install .`` installs the repository's
   ``sumo_scenarios/`` as the data package ``sumo_scenarios``), so the shipped scenarios work
   from any directory.

:data:`SCENARIOS_DIR` is that rule evaluated lazily (``None`` when nothing is found); nothing
is probed at import time.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from platoon.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [  # plus SCENARIOS_DIR, resolved lazily by the module __getattr__
    "Scenario",
    "build_network",
    "find_scenarios_dir",
    "list_scenarios",
    "load_scenario",
]

#: Directory name searched for next to the working directory and the experiment file.
SCENARIOS_DIRNAME = "sumo_scenarios"
#: Environment variable naming the scenarios directory explicitly.
SCENARIOS_ENV = "PLATOON_SCENARIOS"
SCENARIO_FILE = "scenario.toml"


def _search_upwards(start: Path) -> Path | None:
    start = start.resolve()
    for base in (start, *start.parents):
        candidate = base / SCENARIOS_DIRNAME
        if candidate.is_dir():
            return candidate
    return None


def find_scenarios_dir(path: str | os.PathLike | None = None, near: str | os.PathLike | None = None
                       ) -> Path | None:
    """Locate the scenarios directory (rule in the module docstring).

    Parameters
    ----------
    path : path-like, optional
        Explicit directory; wins over everything else.
    near : path-like, optional
        A file or directory (typically the experiment file) whose ancestors are searched for
        a ``sumo_scenarios`` sibling after the working directory.

    Returns
    -------
    Path or None
        The directory, or ``None`` when no rule matches.

    Raises
    ------
    InputError
        If ``path`` or ``$PLATOON_SCENARIOS`` is given but is not a directory.
    """
    if path is not None:
        p = Path(path)
        if not p.is_dir():
            raise InputError(f"scenarios directory {str(p)!r} does not exist", field="scenarios")
        return p.resolve()
    env = os.environ.get(SCENARIOS_ENV)
    if env:
        p = Path(env)
        if not p.is_dir():
            raise InputError(f"${SCENARIOS_ENV}={env!r} is not a directory")
        return p.resolve()
    found = _search_upwards(Path.cwd())
    if found is None and near is not None:
        found = _search_upwards(Path(near).parent if Path(near).is_file() else Path(near))
    if found is None:
        found = _installed_scenarios()
    return found


def _installed_scenarios() -> Path | None:
    from importlib.util import find_spec

    spec = find_spec(SCENARIOS_DIRNAME)
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        p = Path(location)
        if p.is_dir() and any(p.glob(f"*/{SCENARIO_FILE}")):
            return p
    return None


def __getattr__(name: str) -> Path | None:
    # SCENARIOS_DIR is evaluated when asked for, never at import time.
    if name == "SCENARIOS_DIR":
        return find_scenarios_dir()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Scenario:
    """A scenario directory and its ``scenario.toml``, validated.

    Attributes
    ----------
    name : str
        The directory name.
    directory : Path
    description : str
    sumocfg : Path
        Absolute path of the SUMO configuration.
    network_config : Path or None
        netconvert (``.netccfg``) or netgenerate (``.netgcfg``) configuration that builds the
        ``.net.xml`` from sources.
    route : str or None
        Route id in the routes file; exactly one of ``route`` and ``edges`` is set.
    edges : tuple of str or None
    lane : int
        Lane index on the route's first edge; the platoon follows the lane connections (it
        does not change lanes).
    depart_pos_m : float
        Leader front-bumper position along the route when control starts.
    speed_limit_mps : float
    background_traffic : bool
        Whether the routes file has other traffic.
    warmup_s : float
        Simulated time before the platoon is inserted (so traffic fills the road first).
    """

    name: str
    directory: Path
    description: str
    sumocfg: Path
    network_config: Path | None
    route: str | None
    edges: tuple[str, ...] | None
    lane: int
    depart_pos_m: float
    speed_limit_mps: float
    background_traffic: bool = False
    warmup_s: float = 0.0


_REQUIRED = ("description", "lane", "depart_pos_m", "speed_limit_mps")
_OPTIONAL = ("sumocfg", "network_config", "route", "edges", "background_traffic", "warmup_s")


def _single(directory: Path, pattern: str, file: str, key: str) -> Path | None:
    found = sorted(directory.glob(pattern))
    if len(found) == 1:
        return found[0]
    if not found:
        return None
    raise InputError(f"several {pattern} files ({', '.join(p.name for p in found)}); name one",
                     file=file, field=key)


def _number(data: dict, key: str, file: str, *, minimum: float | None = None,
            positive: bool = False) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{value!r} is not a number", file=file, field=key)
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise InputError(f"{value!r} is not finite", file=file, field=key)
    if positive and value <= 0:
        raise InputError(f"{value!r} must be > 0", file=file, field=key)
    if minimum is not None and value < minimum:
        raise InputError(f"{value!r} must be >= {minimum}", file=file, field=key)
    return value


def load_scenario(name_or_path: str | os.PathLike, scenarios_dir: str | os.PathLike | None = None,
                  near: str | os.PathLike | None = None) -> Scenario:
    """Load and strictly validate a scenario.

    Parameters
    ----------
    name_or_path : str or path-like
        A scenario name (a directory of the scenarios directory) or a path to a scenario
        directory or to its ``scenario.toml``.
    scenarios_dir, near : path-like, optional
        Passed to :func:`find_scenarios_dir` when ``name_or_path`` is a bare name.

    Returns
    -------
    Scenario

    Raises
    ------
    InputError
        Unknown scenario, missing or malformed ``scenario.toml``, unknown key, wrong type,
        missing referenced files. The message names the file, the field, the value and what
        is allowed.
    """
    p = Path(name_or_path)
    if p.name == SCENARIO_FILE and p.is_file():
        directory = p.parent
    elif p.is_dir() and (p / SCENARIO_FILE).is_file():
        directory = p
    elif len(p.parts) == 1 and not p.suffix:
        base = find_scenarios_dir(scenarios_dir, near)
        if base is None:
            raise InputError(
                f"scenario {str(name_or_path)!r}: no {SCENARIOS_DIRNAME}/ directory found "
                f"(set ${SCENARIOS_ENV}, or run from the repository)", field="scenario")
        directory = base / p
        if not (directory / SCENARIO_FILE).is_file():
            known = ", ".join(list_scenarios(base)) or "none"
            raise InputError(f"unknown scenario {str(name_or_path)!r} in {base} "
                             f"(known: {known})", field="scenario")
    else:
        raise InputError(f"{str(name_or_path)!r} is neither a scenario name nor a directory "
                         f"holding {SCENARIO_FILE}", field="scenario")
    directory = directory.resolve()
    file = str(directory / SCENARIO_FILE)
    try:
        with open(file, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", file=file) from None
    allowed = _REQUIRED + _OPTIONAL
    for key in data:
        if key not in allowed:
            raise InputError(f"unknown key {key!r} = {data[key]!r} (allowed: "
                             f"{', '.join(allowed)})", file=file, field=key)
    for key in _REQUIRED:
        if key not in data:
            raise InputError("missing", file=file, field=key)
    if not isinstance(data["description"], str):
        raise InputError(f"{data['description']!r} is not a string", file=file,
                         field="description")
    lane = data["lane"]
    if isinstance(lane, bool) or not isinstance(lane, int) or lane < 0:
        raise InputError(f"{lane!r} is not a lane index (an integer >= 0)", file=file,
                         field="lane")
    route = data.get("route")
    edges = data.get("edges")
    if (route is None) == (edges is None):
        raise InputError("give exactly one of 'route' (a route id) and 'edges' (a list of edge "
                         "ids)", file=file, field="route")
    if route is not None and (not isinstance(route, str) or not route):
        raise InputError(f"{route!r} is not a route id", file=file, field="route")
    if edges is not None:
        if (not isinstance(edges, list) or not edges
                or not all(isinstance(e, str) and e for e in edges)):
            raise InputError(f"{edges!r} is not a non-empty list of edge ids", file=file,
                             field="edges")
        edges = tuple(edges)
    background = data.get("background_traffic", False)
    if not isinstance(background, bool):
        raise InputError(f"{background!r} is not true/false", file=file,
                         field="background_traffic")
    files: dict[str, Path | None] = {}
    for key, pattern in (("sumocfg", "*.sumocfg"), ("network_config", "*.net[cg]cfg")):
        if key in data:
            if not isinstance(data[key], str):
                raise InputError(f"{data[key]!r} is not a file name", file=file, field=key)
            f = directory / data[key]
            if not f.is_file():
                raise InputError(f"{data[key]!r}: no such file in {directory}", file=file,
                                 field=key)
            files[key] = f
        else:
            files[key] = _single(directory, pattern, file, key)
    if files["sumocfg"] is None:
        raise InputError(f"no *.sumocfg in {directory}", file=file, field="sumocfg")
    return Scenario(
        name=directory.name,
        directory=directory,
        description=data["description"],
        sumocfg=files["sumocfg"],
        network_config=files["network_config"],
        route=route,
        edges=edges,
        lane=lane,
        depart_pos_m=_number(data, "depart_pos_m", file, minimum=0.0),
        speed_limit_mps=_number(data, "speed_limit_mps", file, positive=True),
        background_traffic=background,
        warmup_s=_number(data, "warmup_s", file, minimum=0.0) if "warmup_s" in data else 0.0,
    )


def list_scenarios(scenarios_dir: str | os.PathLike | None = None) -> list[str]:
    """Names of the scenarios (directories holding ``scenario.toml``), sorted."""
    base = find_scenarios_dir(scenarios_dir)
    if base is None:
        return []
    return sorted(d.name for d in base.iterdir() if (d / SCENARIO_FILE).is_file())


def _sumo_tool(name: str) -> tuple[Path, dict[str, str]]:
    """Path of a binary of the pinned eclipse-sumo wheel and an environment for running it."""
    import sumo  # the eclipse-sumo wheel; imported here, not at module import

    home = Path(sumo.SUMO_HOME)
    exe = home / "bin" / (name + (".exe" if os.name == "nt" else ""))
    if not exe.is_file():
        raise InputError(f"{name} not found in the eclipse-sumo wheel ({exe})")
    env = dict(os.environ, SUMO_HOME=str(home))  # only for the child: no global probing
    return exe, env


def build_network(scenario_dir: str | os.PathLike, output: str | os.PathLike | None = None
                  ) -> Path:
    """Regenerate a scenario's ``.net.xml`` from its sources.

    Runs netconvert (``*.netccfg``) or netgenerate (``*.netgcfg``) of the pinned eclipse-sumo
    wheel (``sumo.SUMO_HOME/bin``) with the scenario's configuration file.

    Parameters
    ----------
    scenario_dir : path-like
        Scenario directory (or a scenario name, resolved by :func:`load_scenario`).
    output : path-like, optional
        Where to write the network; default: the output file named in the configuration
        (the committed ``.net.xml``).

    Returns
    -------
    Path
        The written network file.

    Raises
    ------
    InputError
        No build configuration, or the tool fails (its error text is included).
    """
    scenario = load_scenario(scenario_dir)
    cfg = scenario.network_config
    if cfg is None:
        raise InputError(f"no *.netccfg or *.netgcfg in {scenario.directory}",
                         file=str(scenario.directory / SCENARIO_FILE), field="network_config")
    tool = "netgenerate" if cfg.suffix == ".netgcfg" else "netconvert"
    exe, env = _sumo_tool(tool)
    if output is None:
        from sumolib.options import readOptions  # SUMO's own reader of its configurations

        try:
            values = {o.name: o.value for o in readOptions(str(cfg))}
        except Exception as exc:  # noqa: BLE001 - the XML parser's error, reported as input
            raise InputError(f"malformed build configuration: {exc}", file=str(cfg)) from None
        if not values.get("output-file"):
            raise InputError("no <output><output-file> in the build configuration", file=str(cfg))
        out = cfg.parent / values["output-file"]
    else:
        out = Path(output).resolve()
    cmd = [str(exe), "-c", cfg.name, "--output-file", str(out)]
    proc = subprocess.run(cmd, cwd=cfg.parent, env=env, capture_output=True, text=True)
    if proc.returncode != 0 or not out.is_file():
        text = (proc.stderr + proc.stdout).strip()
        raise InputError(f"{tool} failed (exit {proc.returncode}): {text}", file=str(cfg))
    return out
