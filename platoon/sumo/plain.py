"""Plain SUMO networks: a ``.net.xml`` (or ``.net.xml.gz``) with optional route and
additional files, and no ``.sumocfg``; background trips from SUMO's own ``randomTrips.py``.

``[sumo] net = "x.net.xml"`` (with ``routes = [...]``, ``additional = [...]`` and
``random_trips_veh_per_h``) is what most SUMO users have.  It is checked before anything
runs: the file exists and its root element is ``<net>`` (a network), every edge its route
files name is in it, and a network given as ``sumocfg`` is refused with one line that says
what it is and what to write instead.  SUMO is then started with ``-n`` / ``-r`` / ``-a``,
as ``sumo -n x.net.xml -r routes.xml`` would be.

Background demand
-----------------
``random_trips_veh_per_h = R`` runs the wheel's ``tools/randomTrips.py`` once per run:
``-n NET --insertion-rate R --begin B --end E --seed SEED --prefix bg --validate``
(trips uniform over the network's edges, weighted by length, as randomTrips does by
default; ``--validate`` routes them with the wheel's ``duarouter`` and drops the trips that
have no route), from the configuration's begin to the end of the run.
"""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from platoon.errors import InputError

if TYPE_CHECKING:
    from sumolib.net import Net

    from platoon.sumo.setup import SumoSetup

#: Suffixes of a SUMO network file.
NET_SUFFIXES = (".net.xml", ".net.xml.gz")
#: Trip ids of the background demand start with this.
TRIP_PREFIX = "bg"


def _root_tag(path: Path) -> str | None:
    """The root element's name of an XML file (gzip or not), or None when it does not parse."""
    from platoon.sumo.network import xml_opener

    try:
        with xml_opener(path)(path, "rb") as fh:
            for _, el in ET.iterparse(fh, events=("start",)):
                return el.tag
    except (ET.ParseError, OSError):
        return None
    return None


def looks_like_network(path: Path) -> bool:
    """A ``.net.xml``/``.net.xml.gz`` name, or an XML file whose root is ``<net>``."""
    name = Path(path).name.lower()
    if name.endswith(NET_SUFFIXES):
        return True
    return Path(path).is_file() and _root_tag(Path(path)) == "net"


def refuse_network_as_config(path: Path, given: str, file: str) -> None:
    """One line when ``sumocfg`` names a network: what it is and what to write instead."""
    if looks_like_network(path):
        raise InputError(f"{given!r} is a SUMO network (.net.xml), not a configuration "
                         f"(.sumocfg): write net = {given!r} instead of sumocfg = {given!r} "
                         "(optional routes = [...] and additional = [...])", file=file,
                         field="sumo.sumocfg")


def check_network(path: Path, file: str, given: str) -> None:
    """The ``net`` file exists and is a SUMO network (root element ``<net>``)."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{given!r}: no such file ({p})", file=file, field="sumo.net")
    if not p.is_file():
        raise InputError(f"{given!r} is a directory, expected a SUMO network file "
                         "(.net.xml or .net.xml.gz)", file=file, field="sumo.net")
    tag = _root_tag(p)
    if tag is None:
        return  # malformed XML: read_net says where, and SUMO its own words
    if tag != "net":
        what = {"configuration": "a SUMO configuration: write sumocfg = "
                f"{given!r} instead", "routes": "a routes file: give it as routes = "
                f"[{given!r}] beside net", "additional": "an additional file: give it as "
                f"additional = [{given!r}] beside net"}.get(tag, "not a network")
        raise InputError(f"{given!r} is not a SUMO network: its root element is <{tag}>, a "
                         f"network's is <net> ({what})", file=file, field="sumo.net")


def check_paths(paths: Sequence[Path], given: Sequence[str], file: str, field: str) -> None:
    """Route and additional files exist."""
    for p, g in zip(paths, given, strict=True):
        if not Path(p).is_file():
            raise InputError(f"{g!r}: no such file ({p})", file=file, field=field)


def plain_options(setup: SumoSetup) -> dict[str, str]:
    """The options a ``.sumocfg`` would hold (as :func:`platoon.sumo.network.resolve_config`
    returns them): the network, route and additional files, absolute."""
    return {"net-file": str(Path(setup.net_file).resolve()),
            "route-files": ",".join(str(Path(p).resolve()) for p in setup.route_files),
            "additional-files": ",".join(str(Path(p).resolve()) for p in setup.additional_files),
            "begin": "0"}


def check_routes(net: Net, route_files: Sequence[Path], where: str) -> None:
    """Every edge the route files name is an edge of the network: one line naming the file,
    the element and the edge otherwise (SUMO would stop at its first such vehicle)."""
    import sumolib

    for rf in route_files:
        try:
            for el in sumolib.xml.parse(str(rf), ["route", "vehicle", "trip", "flow"]):
                names = []
                if el.name == "route":
                    names = str(el.getAttributeSecure("edges") or "").split()
                else:
                    for key in ("attr_from", "to"):
                        v = el.getAttributeSecure(key)
                        if v:
                            names.append(str(v))
                    names += str(el.getAttributeSecure("via") or "").split()
                for e in names:
                    if not net.hasEdge(e):
                        eid = el.getAttributeSecure("id")
                        label = f"<{el.name}{f' id={eid!r}' if eid else ''}>"
                        raise InputError(f"{label} names edge {e!r}, which is not in the "
                                         f"network {where}: the routes do not fit this "
                                         "network", file=str(rf), field="sumo.routes")
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - the XML parser's error
            raise InputError(f"malformed routes file: {exc}", file=str(rf),
                             field="sumo.routes") from None


def random_trips(setup: SumoSetup, workdir: Path, timeout_s: float = 120.0) -> Path:
    """The background trips of a plain network (module docstring), written into
    ``workdir``."""
    import sumo

    from platoon.scenarios import _sumo_tool

    _, env = _sumo_tool("duarouter")
    tool = Path(sumo.SUMO_HOME) / "tools" / "randomTrips.py"
    out = Path(workdir) / "background.trips.xml"
    cmd = [sys.executable, str(tool), "-n", str(setup.net_file), "-o", str(out),
           "--insertion-rate", repr(float(setup.random_trips_veh_per_h)),
           "--begin", "0", "--end", repr(float(setup.random_trips_end_s)),
           "--seed", str(setup.seed), "--prefix", TRIP_PREFIX, "--validate"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=workdir,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise InputError(f"randomTrips.py did not finish within {timeout_s:.0f} s",
                         file=str(setup.net_file), field="sumo.random_trips_veh_per_h"
                         ) from None
    if proc.returncode != 0 or not out.is_file():
        said = (proc.stderr or proc.stdout or "").strip()
        raise InputError("SUMO's randomTrips.py failed on this network"
                         + (f"\nSUMO said:\n{said}" if said else ""),
                         file=str(setup.net_file), field="sumo.random_trips_veh_per_h")
    return out


def plain_fields(exp, file: str, base: Path) -> dict:
    """The :class:`~platoon.sumo.SumoSetup` fields of ``[sumo] net`` (paths relative to the
    experiment file's directory ``base``), checked: the network exists and is one, the route
    and additional files exist, the demand rate is a rate.  Without ``net``, the plain-network
    keys are refused (a configuration names its own files)."""
    s = exp.sumo
    if s.net is None:
        for key in ("routes", "additional", "random_trips_veh_per_h"):
            if getattr(s, key) is not None:
                raise InputError(f"sumo.{key} goes with a plain network (sumo.net = "
                                 "\"x.net.xml\"); a .sumocfg names its own route and "
                                 "additional files", file=file, field=f"sumo.{key}")
        return {}
    if s.sumocfg is not None:
        raise InputError("give one of sumo.net (a plain network) and sumo.sumocfg (a SUMO "
                         "configuration), not both", file=file, field="sumo.net")

    def rel(p: str) -> Path:
        q = Path(p)
        return q if q.is_absolute() else base / q

    net = rel(s.net)
    check_network(net, file, s.net)
    routes = tuple(rel(p) for p in (s.routes or ()))
    adds = tuple(rel(p) for p in (s.additional or ()))
    check_paths(routes, s.routes or (), file, "sumo.routes")
    check_paths(adds, s.additional or (), file, "sumo.additional")
    rate = s.random_trips_veh_per_h or 0.0
    if rate < 0:
        raise InputError(f"{rate!r} is not allowed; a rate of vehicles per hour >= 0 (0: no "
                         "background trips)", file=file, field="sumo.random_trips_veh_per_h")
    if rate > 0 and s.background_traffic is False:
        raise InputError("background_traffic = false leaves the background out; drop "
                         "sumo.random_trips_veh_per_h or set background_traffic = true",
                         file=file, field="sumo.random_trips_veh_per_h")
    warmup = s.warmup_s or 0.0
    return {"net_file": net, "route_files": routes, "additional_files": adds,
            "random_trips_veh_per_h": float(rate),
            "random_trips_end_s": float(warmup + exp.duration_s + 10.0)}
