"""SUMO's traffic signals as :mod:`platoon.signals` needs them (libsumo, in this package only).

:class:`LiveSignals` reads the state of the links the route uses, in control time (0 =
control start).  A state read after the step that ended at ``t`` is the one that governed
that step: SUMO switches a signal at the start of a step (measured on a netgenerate grid:
at SUMO time 42.0 a 42 s green still reads ``G``, at 42.1 ``y`` with 0.1 s spent).  The
state of a static programme is cached until its next switch, so the per-step cost is one
comparison; other programmes (actuated, delay-based, NEMA) are read whenever asked.
"""

from __future__ import annotations

from platoon.signals import RED_STATES, Programme, StopLine

#: libsumo's ``TrafficLightType`` codes in ``Logic.type``.
_KINDS = {0: "static", 3: "actuated", 4: "NEMA", 5: "delay-based"}
_EPS_S = 1e-6


def _logic(libsumo, tls: str):
    tl = libsumo.trafficlight
    program = tl.getProgram(tls)
    logics = tl.getAllProgramLogics(tls)
    for logic in logics:
        if logic.programID == program:
            return logic
    return logics[0]


class LiveSignals:
    """The route's signals in a running SUMO (``state``, ``red_since`` per stop line; the
    programmes anchored at control start).

    Parameters
    ----------
    lines : sequence of StopLine
    t0_sumo_s : float
        SUMO time at control start.
    """

    def __init__(self, lines: list[StopLine], t0_sumo_s: float) -> None:
        import libsumo

        self.lib = libsumo
        self.lines = list(lines)
        self.t0 = float(t0_sumo_s)
        self._state = libsumo.trafficlight.getRedYellowGreenState
        self._switch = libsumo.trafficlight.getNextSwitch
        self._cache: dict[str, tuple[str, float]] = {}
        self.programmes = {s.tls: self._programme(s.tls) for s in self.lines}
        self._static = {tls: p.exact for tls, p in self.programmes.items()}

    def _programme(self, tls: str) -> Programme:
        tl = self.lib.trafficlight
        logic = _logic(self.lib, tls)
        phase = int(tl.getPhase(tls))
        # the phase's start from its end: getSpentDuration counts from the simulation's
        # start and ignores the programme's offset (measured: 0.3 s spent at 0.3 s for a
        # phase that had begun 22 s before, by offset)
        start = float(tl.getNextSwitch(tls)) - float(logic.phases[phase].duration)
        return Programme(
            tls=tls, kind=_KINDS.get(int(logic.type), f"type {logic.type}"),
            durations=tuple(float(p.duration) for p in logic.phases),
            states=tuple(p.state for p in logic.phases), phase=phase,
            start_s=start - self.t0)

    def state(self, j: int, t: float) -> tuple[str, float]:
        """The state of stop line ``j``'s link read at control time ``t`` (now) and the
        control time of the signal's next switch."""
        line = self.lines[j]
        tls = line.tls
        got = self._cache.get(tls)
        if got is None or t >= got[1] - _EPS_S or not self._static[tls]:
            got = (self._state(tls), float(self._switch(tls)) - self.t0)
            self._cache[tls] = got
        return got[0][line.link], got[1]

    def red_since(self, j: int, t: float) -> float | None:
        """When stop line ``j``'s link turned red (control time), if it is red now: the
        current phase's start (its next switch less its duration; exact for static
        programmes) less the programme's consecutive red phases before it."""
        line = self.lines[j]
        tl = self.lib.trafficlight
        state = tl.getRedYellowGreenState(line.tls)
        if state[line.link] not in RED_STATES:
            return None
        logic = _logic(self.lib, line.tls)
        phases = logic.phases
        p = int(tl.getPhase(line.tls))
        since = float(tl.getNextSwitch(line.tls)) - float(phases[p].duration)
        for _ in range(len(phases) - 1):
            q = (p - 1) % len(phases)
            if phases[q].state[line.link] not in RED_STATES:
                break
            p = q
            since -= float(phases[q].duration)
        return since - self.t0

    def ignore_red(self, vehicle_ids) -> None:
        """SUMO-driven members (SUMO's own ACC/CACC and CC models) cross reds as the
        platoon's laws do (``as-unit``): speed mode 31 without bit 4 ("brake hard to avoid
        passing a red light")."""
        for vid in vehicle_ids:
            self.lib.vehicle.setSpeedMode(vid, 31 & ~16)
