"""The platoon's road, read with SUMO's own tools (no libsumo, no hand-written XML reader).

* The configuration is resolved by SUMO itself: ``sumo -c CFG --save-configuration`` in a
  child process writes every option with absolute paths (included files, SUMO's defaults);
  :func:`sumolib.options.readOptions` reads that back.
* The network is read with :func:`sumolib.net.readNet` (``.net.xml.gz`` too), internal lanes
  included, so the route position ``x`` counts junction-internal lanes as SUMO's odometer does.
* The route comes from ``from_edge`` / ``to_edge`` (optional ``via_edges``) through sumolib's
  fastest-path router for the platoon's vehicle class, from a route id wherever SUMO defines
  it (a top-level ``<route>``, the route inside a ``<vehicle>``, ``<flow>`` or ``<trip>``
  named by that element's id, or the element's ``route=`` reference, or its ``from``/``to``
  routed as above), or from an explicit edge list.
* The lanes: on every edge the lanes the platoon's vehicle class may use; backwards from the
  last edge, the lanes from which the rest of the route can be driven without changing
  lanes (:func:`choose_lanes`). The first lane is the requested ``lane``, else the rightmost
  of them; per-edge overrides pin a lane on an edge. Where no lane sequence avoids a lane
  change, the platoon changes lanes as a unit on the edge where it must; two consecutive
  edges that no lane connects are refused, naming the pair and the lanes that connect.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from platoon.errors import InputError, MalformedFile
from platoon.signals import StopLine

if TYPE_CHECKING:
    from sumolib.net import Net

    from platoon.sumo.setup import SumoSetup

__all__ = ["Road", "choose_lanes", "find_route", "read_net", "resolve_config", "route_between"]

#: Elements of a routes file that may carry (or name) a route.
ROUTE_HOLDERS = ("route", "vehicle", "flow", "trip")
#: SUMO's default vehicle class (of a vType that names none).
DEFAULT_VCLASS = "passenger"


@dataclass
class Road:
    """The platoon's road: route edges, the lane on each, and cumulative offsets.

    Attributes
    ----------
    edges : list of str
        Route edges, in order.
    lanes : list of int
        Lane index on each edge.
    lane_lengths : list of float
        Length of that lane [m].
    offsets : ndarray
        Route position of the start of each edge's lane [m] (junction-internal lanes
        between them included).
    length_m : float
        Route position of the end of the last edge [m].
    additional_files, route_files : list of Path
        Files of the resolved configuration.
    path_lanes : list of (start_m, end_m, lane_id)
        Every lane of the path, junction-internal lanes included.
    net_file : Path or None
    source : str
        Where the route came from (for messages and ``platoon check``).
    options : dict
        The resolved configuration, option name to value.
    signals : list of (float, str)
        Traffic lights met along the path: stop-line route position and signal id.
    exit_lanes, lane_changes
        The lane left from on each edge, and the lane changes (edge index, from, to).
    """

    edges: list[str]
    lanes: list[int]
    lane_lengths: list[float]
    offsets: np.ndarray
    length_m: float
    additional_files: list[Path] = field(default_factory=list)
    path_lanes: list[tuple[float, float, str]] = field(default_factory=list)
    route_files: list[Path] = field(default_factory=list)
    net_file: Path | None = None
    source: str = ""
    options: dict[str, str] = field(default_factory=dict)
    #: (route position of the stop line [m], traffic light id) of every signal on the path
    signals: list[tuple[float, str]] = field(default_factory=list)
    #: lane index on each edge when leaving it (differs from ``lanes`` where lanes change)
    exit_lanes: list[int] = field(default_factory=list)
    #: (edge index, from lane, to lane) of every lane change the platoon makes as a unit
    lane_changes: list[tuple[int, int, int]] = field(default_factory=list)
    #: the signals of ``signals`` with the link the route uses (:class:`platoon.signals.
    #: StopLine`: stop line, traffic light, link index, the edges it joins)
    stop_lines: list = field(default_factory=list)


def resolve_config(sumocfg: Path, workdir: Path, timeout_s: float = 60.0) -> dict[str, str]:
    """The configuration as SUMO reads it: option name -> value, paths absolute.

    Runs ``sumo -c sumocfg --save-configuration`` of the pinned wheel in a child process
    (it does not load the network: ~0.1 s).

    Raises
    ------
    InputError
        SUMO cannot read the configuration (its own message is quoted).
    """
    from sumolib.options import readOptions

    from platoon.scenarios import _sumo_tool

    exe, env = _sumo_tool("sumo")
    out = Path(workdir) / "resolved.sumocfg"
    try:
        proc = subprocess.run([str(exe), "-c", str(sumocfg), "--save-configuration", str(out)],
                              capture_output=True, text=True, env=env, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise InputError(f"SUMO did not read the configuration within {timeout_s:.0f} s",
                         file=str(sumocfg)) from None
    if proc.returncode != 0 or not out.is_file():
        said = (proc.stderr or proc.stdout or "").strip()
        raise InputError("SUMO cannot read this configuration"
                         + (f"\nSUMO said:\n{said}" if said else ""), file=str(sumocfg))
    return {o.name: o.value for o in readOptions(str(out))}


def _file_list(options: Mapping[str, str], name: str) -> list[Path]:
    return [Path(v.strip()) for v in options.get(name, "").split(",") if v.strip()]


def read_net(path: Path) -> Net:
    """The network, internal lanes included (:func:`sumolib.net.readNet`).

    Raises
    ------
    InputError
        Missing or malformed network file.
    """
    import sumolib

    if not Path(path).is_file():
        raise InputError("cannot read network: no such file", file=str(path))
    try:
        return sumolib.net.readNet(str(path), withInternal=True)
    except Exception as exc:  # noqa: BLE001 - lxml / sax / sumolib errors alike
        reason = _xml_syntax_error(Path(path)) or f"{type(exc).__name__}: {exc}"
        raise MalformedFile(f"malformed network: {reason}", file=str(path)) from None


def xml_opener(path: Path):
    """``gzip.open`` for a gzipped file (SUMO reads ``.xml.gz`` as it reads ``.xml``), else
    ``open``."""
    import gzip

    try:
        with gzip.open(path) as fh:
            fh.read(1)
        return gzip.open
    except OSError:
        return open


def _xml_syntax_error(path: Path) -> str | None:
    """The XML syntax error of a file (line and column), or None if it is well-formed.

    sumolib reports a truncated file as whatever attribute it missed first; this says why."""
    import xml.etree.ElementTree as ET

    opener = xml_opener(path)
    try:
        with opener(path, "rb") as fh:
            for _ in ET.iterparse(fh):
                pass
    except ET.ParseError as exc:
        return str(exc)
    except OSError as exc:
        return str(exc)
    return None


def route_between(net: Net, from_edge: str, to_edge: str, via: Sequence[str] = (),
                  vclass: str = DEFAULT_VCLASS, where: str | None = None,
                  field_name: str = "sumo.from_edge") -> list[str]:
    """The fastest route ``from_edge -> via... -> to_edge`` for ``vclass`` (sumolib's router,
    travel time at the speed limits, as SUMO's default router).

    Raises
    ------
    InputError
        An unknown edge, or no route for ``vclass`` between two consecutive waypoints.
    """
    stops = [from_edge, *via, to_edge]
    for e in stops:
        if not net.hasEdge(e):
            raise InputError(f"unknown edge {e!r}: not in the network", file=where,
                             field=field_name)
    edges: list[str] = [from_edge]
    for a, b in zip(stops[:-1], stops[1:], strict=True):
        if a == b:
            continue
        path, _ = net.getFastestPath(net.getEdge(a), net.getEdge(b), vClass=vclass)
        if path is None:
            raise InputError(f"no route from edge {a!r} to edge {b!r} for vehicle class "
                             f"{vclass!r} in the network", file=where, field=field_name)
        edges += [e.getID() for e in path[1:]]
    return edges


def _repeat(edges: list[str], el, what: str, where: str | None) -> list[str]:
    rep = el.getAttributeSecure("repeat")
    if rep is None:
        return edges
    try:
        return edges * (1 + int(rep))
    except ValueError:
        raise InputError(f"{what}: repeat={rep!r} is not an integer", file=where,
                         field="route") from None


def find_route(net: Net, route_files: Sequence[Path], route_id: str,
               vclass: str = DEFAULT_VCLASS, where: str | None = None
               ) -> tuple[list[str], str]:
    """The edges of ``route_id`` wherever SUMO defines it, and where it was found.

    A top-level ``<route id=...>`` (also inside a ``<routeDistribution>``) wins; else the
    ``<vehicle>``, ``<flow>`` or ``<trip>`` with that id (SUMO names a vehicle's embedded
    route ``!id``; both spellings are accepted): its embedded ``<route>``, its ``route=``
    reference, or its ``from``/``to``/``via`` routed by :func:`route_between`.

    Raises
    ------
    InputError
        Not defined in any route file (the files are named).
    """
    import sumolib

    want = route_id[1:] if route_id.startswith("!") else route_id
    found = None
    for rf in route_files:
        inner = None  # an element's embedded <route>: sumolib yields it just before the element
        try:
            for el in sumolib.xml.parse(str(rf), list(ROUTE_HOLDERS)):
                eid = el.getAttributeSecure("id")
                if el.name == "route":
                    if eid is None:
                        inner = el
                    elif eid == route_id:
                        found = (el, rf, None)
                        break
                    continue
                if eid == want and found is None:
                    found = (el, rf, inner)
                inner = None
        except Exception as exc:  # noqa: BLE001 - malformed XML from the parser
            raise MalformedFile(f"malformed routes file: {exc}", file=str(rf)) from None
        if found is not None and found[0].name == "route":
            break
    if found is not None and found[0].name == "route":
        el, rf, _ = found
        what = f"route {route_id!r} in {rf.name}"
        return _repeat(str(el.edges).split(), el, what, where), what
    if found is not None:
        el, rf, inner = found
        what = f"the route of <{el.name} id={want!r}> in {rf.name}"
        ref = el.getAttributeSecure("route")  # an attribute: a reference to a route id
        if ref:
            edges, _ = find_route(net, route_files, ref, vclass, where)
            return edges, f"route {ref!r} of <{el.name} id={want!r}> in {rf.name}"
        if inner is not None:  # the route inside the element
            return _repeat(str(inner.edges).split(), inner, what, where), what
        src, dst = el.getAttributeSecure("attr_from"), el.getAttributeSecure("to")
        if src and dst:
            via = str(el.getAttributeSecure("via") or "").split()
            return route_between(net, src, dst, via, vclass, where, "route"), \
                f"<{el.name} id={want!r}> in {rf.name}, routed from {src!r} to {dst!r}"
        raise InputError(f"<{el.name} id={want!r}> in {rf} has no route, route= or from/to",
                         file=where, field="route")
    names = ", ".join(str(r) for r in route_files) or "no route files in the configuration"
    raise InputError(f"unknown route {route_id!r}: no <route>, <vehicle>, <flow> or <trip> with "
                     f"that id in {names}", file=where, field="route")


def _allowed_lanes(net: Net, edge: str, vclass: str) -> list[int]:
    return [k for k, lane in enumerate(net.getEdge(edge).getLanes()) if lane.allows(vclass)]


def _connections(net: Net, here: str, lane: int, nxt: str, vclass: str) -> list:
    to_edge = net.getEdge(nxt)
    return [c for c in net.getEdge(here).getLanes()[lane].getOutgoing()
            if c.getTo() is to_edge and c.getToLane().allows(vclass)]


def choose_lanes(net: Net, edges: Sequence[str], lane: int | None = None,
                 overrides: Mapping[str, int] | None = None, vclass: str = DEFAULT_VCLASS,
                 where: str | None = None) -> tuple[list[int], list[int]]:
    """The lane on which the platoon enters and leaves every route edge.

    Backwards from the last edge, ``ok[k]`` holds the lanes of edge ``k`` (allowed for
    ``vclass``; the override where one is given) from which a connection leads to a lane of
    ``ok[k + 1]``: the rest of the route is driven from them without a lane change. Where no
    lane of edge ``k`` connects to ``ok[k + 1]`` but some connect to other lanes of edge
    ``k + 1``, the platoon must change lanes on edge ``k + 1``: it enters on any of its lanes
    and changes, as a unit, to one of ``ok[k + 1]`` (:class:`platoon.sumo.SumoPlant` does
    it). The first lane is ``lane`` (a lane change on the first edge when it is not in
    ``ok[0]``) or the rightmost lane of ``ok[0]`` (SUMO's ``departLane="first"``). Every
    next lane follows the connection taken: straight (``dir="s"``) first, then the lowest
    index; a change goes to the lane of ``ok[k]`` nearest to the one entered on.

    Returns
    -------
    entry, exit : list of int
        Lane index on each edge when entering it and when leaving it (they differ where the
        platoon changes lanes).

    Raises
    ------
    InputError
        A lane out of range or not allowed for ``vclass``, or a pair of consecutive edges
        that no lane connects (even with a lane change): the message names the edge pair and
        the lanes that connect there.
    """
    overrides = dict(overrides or {})
    for e in overrides:
        if e not in edges:
            raise InputError(f"edge {e!r} is not on the route ({' '.join(edges)})", file=where,
                             field="sumo.lanes")
    n_lanes = len(net.getEdge(edges[0]).getLanes())
    if lane is not None and lane >= n_lanes:
        raise InputError(f"lane {lane} is out of range: edge {edges[0]!r} has {n_lanes} "
                         f"lane(s), indices 0..{n_lanes - 1}", file=where, field="lane")
    m = len(edges)
    ok: list[list[int]] = [[] for _ in edges]      # leave edge k on one of these
    usable: list[list[int]] = [[] for _ in edges]  # every lane of edge k the platoon may use
    enter: list[set[int]] = [set() for _ in edges]  # lanes of k+1 to enter on, from edge k
    for k in range(m - 1, -1, -1):
        cand = _allowed_lanes(net, edges[k], vclass)
        if edges[k] in overrides:
            pin = overrides[edges[k]]
            if pin not in cand:
                raise InputError(f"{pin!r} is not a lane of edge {edges[k]!r} open to "
                                 f"{vclass!r} (allowed: {cand})", file=where,
                                 field=f"sumo.lanes.{edges[k]}")
            cand = [pin]
        if not cand:
            raise InputError(f"edge {edges[k]!r} has no lane open to vehicle class {vclass!r}",
                             file=where, field="route")
        usable[k] = cand
        if k == m - 1:
            ok[k] = cand
            continue
        for target in (set(ok[k + 1]), set(usable[k + 1])):  # no lane change first
            ok[k] = [lk for lk in cand if any(
                c.getToLane().getIndex() in target
                for c in _connections(net, edges[k], lk, edges[k + 1], vclass))]
            if ok[k]:
                enter[k] = target
                break
        if not ok[k]:
            pairs = [f"{lk}->{c.getToLane().getIndex()}"
                     for lk in range(len(net.getEdge(edges[k]).getLanes()))
                     for c in _connections(net, edges[k], lk, edges[k + 1], vclass)]
            raise InputError(
                f"no lane of edge {edges[k]!r} open to {vclass!r} leads to a lane of edge "
                f"{edges[k + 1]!r} the platoon may use ({usable[k + 1]}); lanes that connect "
                f"{edges[k]!r} -> {edges[k + 1]!r}: {', '.join(pairs) or 'none'}",
                file=where, field="route")
    if lane is not None and lane not in _allowed_lanes(net, edges[0], vclass):
        raise InputError(f"lane {lane} of edge {edges[0]!r} is not open to vehicle class "
                         f"{vclass!r} (open: {_allowed_lanes(net, edges[0], vclass)})",
                         file=where, field="lane")
    entry = [lane if lane is not None else ok[0][0]]
    exit_: list[int] = []
    for k in range(m):
        here = entry[-1]
        exit_.append(here if here in ok[k] else min(ok[k], key=lambda lk: (abs(lk - here), lk)))
        if k == m - 1:
            break
        conns = [c for c in _connections(net, edges[k], exit_[-1], edges[k + 1], vclass)
                 if c.getToLane().getIndex() in enter[k]]
        conns.sort(key=lambda c: (c.getToLane().getIndex() not in ok[k + 1],
                                  c.getDirection() != "s", c.getToLane().getIndex()))
        entry.append(conns[0].getToLane().getIndex())
    return entry, exit_


def build_road(net: Net, edges: Sequence[str], lanes: Sequence[int],
               exit_lanes: Sequence[int] | None = None, vclass: str = DEFAULT_VCLASS,
               **extra: object) -> Road:
    """Offsets and the path's lanes (junction-internal chains included) of a lane sequence.

    ``lanes`` are the lanes entered on, ``exit_lanes`` (default: the same) those left from;
    where they differ, both lanes of that edge are on the path."""
    edges = list(edges)
    exits = list(exit_lanes) if exit_lanes is not None else list(lanes)
    first = net.getEdge(edges[0]).getLanes()[lanes[0]]
    lane_len = [first.getLength()]
    offsets = [0.0]
    path = [(0.0, lane_len[0], first.getID())]
    signals: list[tuple[float, str]] = []
    stop_lines: list[StopLine] = []
    changes: list[tuple[int, int, int]] = []

    def changed(k: int) -> None:
        if exits[k] != lanes[k]:
            changes.append((k, lanes[k], exits[k]))
            other = net.getEdge(edges[k]).getLanes()[exits[k]]
            path.append((offsets[k], offsets[k] + other.getLength(), other.getID()))

    for k in range(len(edges) - 1):
        changed(k)
        conn = [c for c in _connections(net, edges[k], exits[k], edges[k + 1], vclass)
                if c.getToLane().getIndex() == lanes[k + 1]][0]
        end = offsets[-1] + lane_len[-1]
        seg = 0.0
        via = conn.getViaLaneID()
        seen = set()
        while via and via not in seen:  # chain of junction-internal lanes
            seen.add(via)
            internal = net.getLane(via)
            path.append((end + seg, end + seg + internal.getLength(), via))
            seg += internal.getLength()
            nexts = [c for c in internal.getOutgoing() if c.getViaLaneID()]
            via = nexts[0].getViaLaneID() if nexts else ""
        if conn.getTLSID():
            signals.append((end, conn.getTLSID()))
            stop_lines.append(StopLine(end, conn.getTLSID(), conn.getTLLinkIndex(),
                                       edges[k], edges[k + 1]))
        offsets.append(end + seg)
        to = conn.getToLane()
        lane_len.append(to.getLength())
        path.append((offsets[-1], offsets[-1] + lane_len[-1], to.getID()))
    changed(len(edges) - 1)
    path.sort()
    return Road(edges=edges, lanes=list(lanes), lane_lengths=lane_len,
                offsets=np.array(offsets), length_m=offsets[-1] + lane_len[-1],
                path_lanes=path, signals=signals, exit_lanes=exits, lane_changes=changes,
                stop_lines=stop_lines, **extra)


def read_road(setup: SumoSetup, workdir: Path | None = None) -> Road:
    """Resolve the configuration, read the network and find the route and its lanes.

    ``workdir`` holds the resolved configuration (a temporary directory when not given).
    """
    where = str(setup.scenario_file or setup.source)
    if setup.net_file is not None:  # a plain network: no configuration to resolve
        from platoon.sumo.plain import check_routes, plain_options

        options = plain_options(setup)
    else:
        own = workdir is None
        work = Path(tempfile.mkdtemp(prefix="platoon-road-")) if own else Path(workdir)
        try:
            options = resolve_config(setup.sumocfg, work)
        finally:
            if own:
                shutil.rmtree(work, ignore_errors=True)
    nets = _file_list(options, "net-file")
    if len(nets) != 1:
        raise InputError(f"needs exactly one net-file, found {len(nets)}",
                         file=str(setup.sumocfg), field="net-file")
    net = read_net(nets[0])
    routes = _file_list(options, "route-files")
    if setup.net_file is not None and setup.background_traffic:
        check_routes(net, routes, str(nets[0]))
    vclass = setup.vclass
    if setup.route_id is not None:
        edges, source = find_route(net, routes, setup.route_id, vclass, where)
    elif setup.route_edges is not None:
        edges, source = list(setup.route_edges), "the edges given"
    else:
        edges = route_between(net, setup.from_edge, setup.to_edge, setup.via_edges, vclass,
                                 where, "from_edge")
        source = f"routed from {setup.from_edge!r} to {setup.to_edge!r}" + (
            f" via {', '.join(map(repr, setup.via_edges))}" if setup.via_edges else "")
    if not edges:
        raise InputError("the route has no edges", file=where, field="route")
    for e in edges:
        if not net.hasEdge(e) or net.getEdge(e).getFunction() == "internal":
            raise InputError(f"unknown edge {e!r}: not in the network {nets[0]}", file=where,
                             field="route" if setup.route_id else "edges")
    lanes, exits = choose_lanes(net, edges, setup.lane, setup.lane_overrides, vclass, where)
    return build_road(net, edges, lanes, exits, vclass,
                         additional_files=_file_list(options, "additional-files"),
                         route_files=routes, net_file=nets[0], source=source, options=options)
