#!/usr/bin/env python
"""What the radio channel models and the fallback layer cost per vehicle-step (issue 22).

The compositional platoon of ``benchmarks/cosim.py`` (N = 100 on the 3-lane ``highway``,
4 m cars and gaps, sinusoidal leader, predecessor following, linear unit gains) with V2V on
(beacons every step, radar for the predecessor), timed as cosim's case c: the full
``simulate`` step between two ``hook`` calls, 300 steps after 20 untimed ones, CPU time of
the process, every case in its own spawned process, rounds in alternating order.  Cases:

``link``     the link with the default channel, ``bernoulli`` (``loss = 0.05``), no fallback
``channel``  a harsh channel: ``distance x gilbert-elliott x outages`` (Cheng et al.
             defaults; 10 % loss in bursts of 5 packets; every 5th vehicle silent for 5 s
             inside the window), no fallback
``acc``      ``channel`` with ``[controller.fallback] mode = "acc"`` (``max_age_s = 0.3``:
             about half the followers are on ACC at any time, ~1.5 switches per step)
``drop``     ``channel`` with ``mode = "drop-edges"``
``mild``     a milder channel (2 % loss in bursts of 3, the same outage) with ``acc`` and
             the default ``max_age_s = 0.5``: the fallback acts during the outage only
``base``     (``--baseline TREE``) ``link``'s experiment run by another tree, e.g. a
             ``git archive`` of main before issue 22 (per-sender held state, no channel)

Ratios are taken per round (the cases ran seconds apart) and summarised as median
[min-max]: goal: the channel with the fallback layer, ``acc``, ``drop`` and ``mild`` over
``link``, <= 1.15.

    python benchmarks/channel.py --rounds 5 [--baseline TREE] [--n 100]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
WARM, STEPS = 20, 300
CASES = ("link", "channel", "acc", "drop", "mild")


def experiment(case: str, n: int) -> dict:
    sys.path.insert(0, str(HERE))
    from cosim import experiment_dict

    d = experiment_dict(n, WARM + STEPS + 2)
    d["comms"] = {"enabled": True, "beacon_interval_s": 0.1, "radar": True, "loss": 0.05}
    if case not in ("link", "base"):
        d["comms"] = {"enabled": True, "beacon_interval_s": 0.1, "radar": True, "channel": {
            "models": ["distance", "gilbert-elliott", "outages"],
            "gilbert_elliott": {"loss_rate": 0.1, "mean_burst": 5.0},
            "outages": [{"start_s": 10.0, "end_s": 15.0,
                         "vehicles": list(range(0, n, 5))}]}}
    if case in ("acc", "drop"):
        d["controller"]["fallback"] = {"mode": "drop-edges" if case == "drop" else "acc",
                                       "max_age_s": 0.3}
    if case == "mild":
        d["comms"]["channel"]["gilbert_elliott"] = {"loss_rate": 0.02, "mean_burst": 3.0}
        d["controller"]["fallback"] = {"mode": "acc"}
    return d


def _time_sumo_steps(inside: list) -> None:
    """Accumulate the CPU time of SUMO's own ``simulation_step`` calls (the plant's step
    API, wrapped once): the cases' trajectories differ (vehicles on fallback open their
    gaps), and SUMO's step cost with them, so the Python layer's cost is also reported
    without it."""
    import platoon.sumo.plant as sp

    original = sp.SumoPlant._api

    def api(self, libsumo):
        fast = original(self, libsumo)
        if getattr(fast.step, "_timed", False):
            return fast
        step = fast.step

        def timed(*args):
            c0 = time.process_time()
            out = step(*args)
            if inside[0]:
                inside[1] += time.process_time() - c0
            return out

        timed._timed = True
        self._fast = fast._replace(step=timed)
        return self._fast

    sp.SumoPlant._api = api


def _time_parts(inside: list, parts: dict) -> None:
    """CPU time inside the channel models (``Channel.delivered``), the per-link statistics
    and the fallback layer (``Degrading.accel`` less the law it wraps), in the same process
    as the step: a share of the step that the machine's load inflates like the step."""
    import controllers.fallback as fb
    import controllers.protocols as protocols
    import platoon.comms.channel as channel
    import platoon.comms.stats as stats

    def wrap(owner, name, label):
        f = getattr(owner, name)

        def timed(*args, **kw):
            c0 = time.process_time()
            out = f(*args, **kw)
            if inside[0]:
                parts[label] = parts.get(label, 0.0) + time.process_time() - c0
            return out

        setattr(owner, name, timed)

    wrap(channel.Channel, "delivered", "channel")
    wrap(stats.LinkStats, "update", "link_stats")
    if hasattr(fb, "Degrading"):
        wrap(fb.Degrading, "accel", "layer_with_law")
        wrap(protocols.Compositional, "accel", "law")


def worker(case: str, n: int) -> dict:
    from platoon.config import experiment_from_dict
    from platoon.runner import simulate

    exp = experiment_from_dict(experiment(case, n))
    stamps: dict[int, tuple[float, float]] = {}
    inside = [False, 0.0]
    _time_sumo_steps(inside)
    parts: dict[str, float] = {}
    if case != "base":
        _time_parts(inside, parts)

    def hook(k, snap):
        if k in (WARM, WARM + STEPS):
            stamps[k] = (time.perf_counter(), time.process_time())
            inside[0] = k == WARM

    tmp = Path(tempfile.mkdtemp(prefix="platoon-bench-channel-"))
    res = simulate(exp, tmp / "run", hook=hook, record=False)
    if len(stamps) != 2:
        raise RuntimeError(f"{case}: the run ended early ({res.status})")
    events = {}
    for e in res.events.itertuples():
        events[e.kind] = events.get(e.kind, 0) + 1
    steps = STEPS * n
    cpu = (stamps[WARM + STEPS][1] - stamps[WARM][1]) / steps * 1e6
    window = stamps[WARM + STEPS][1] - stamps[WARM][1]
    layer = parts.get("layer_with_law", 0.0) - (parts.get("law", 0.0)
                                                if "layer_with_law" in parts else 0.0)
    share = {"channel": parts.get("channel", 0.0) / window,
             "link_stats": parts.get("link_stats", 0.0) / window,
             "fallback_layer": layer / window}
    return {"case": case, "n": n, "status": res.status, "events": events, "cpu_us": cpu,
            "share_of_step": share,
            "sumo_step_cpu_us": inside[1] / steps * 1e6,
            "python_cpu_us": cpu - inside[1] / steps * 1e6,
            "wall_us": (stamps[WARM + STEPS][0] - stamps[WARM][0]) / steps * 1e6}


def spawn(case: str, n: int, tree: str | None = None) -> dict:
    env = dict(os.environ, PLATOON_SCENARIOS=str(REPO / "sumo_scenarios"))
    if tree is not None:
        env["PYTHONPATH"] = tree
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", case, "--n", str(n)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=900)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode or not lines:
        raise RuntimeError(f"{case} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return json.loads(lines[-1])


def summary(values: list[float]) -> str:
    return f"{statistics.median(values):.3f} [{min(values):.3f}-{max(values):.3f}]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--baseline", help="another tree run as case 'base' (e.g. main's)")
    ap.add_argument("--worker")
    ap.add_argument("--out", default=str(HERE / "channel.json"))
    a = ap.parse_args(argv)
    if a.worker:
        print(json.dumps(worker(a.worker, a.n)))
        return 0
    cases = list(CASES) + (["base"] if a.baseline else [])
    raw: dict[str, list[dict]] = {c: [] for c in cases}
    load = os.getloadavg()
    for r in range(a.rounds):
        order = cases if r % 2 == 0 else cases[::-1]
        for c in order:
            tree = os.path.abspath(a.baseline) if c == "base" else None
            raw[c].append(spawn(c, a.n, tree))
            print(f"round {r + 1} {c}: {raw[c][-1]['cpu_us']:.2f} us CPU per vehicle-step "
                  f"{raw[c][-1]['events']}", flush=True)
    ratios = {}
    for clock in ("cpu_us", "python_cpu_us"):
        for num in cases:
            if num == "link":
                continue
            values = [x[clock] / y[clock] for x, y in zip(raw[num], raw["link"], strict=True)]
            key = ("link/base" if num == "base" else f"{num}/link") + \
                ("" if clock == "cpu_us" else " (without SUMO's step)")
            ratios[key] = [1 / v for v in values] if num == "base" else values
    print(f"\nN = {a.n}, {a.rounds} rounds, load average at start {load[0]:.1f}; CPU us per "
          "vehicle-step, median [min-max]:")
    for c in cases:
        print(f"  {c:8s} {summary([x['cpu_us'] for x in raw[c]])}  (SUMO's step "
              f"{summary([x['sumo_step_cpu_us'] for x in raw[c]])})")
    print("share of the step's CPU time in the channel models, per-link statistics and "
          "fallback layer (same process), median over rounds:")
    for c in cases:
        if c == "base":
            continue
        sh = {k: statistics.median(x["share_of_step"][k] for x in raw[c])
              for k in raw[c][0]["share_of_step"]}
        print(f"  {c:8s} " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in sh.items()))
    print("ratios per round, median [min-max] (goal: acc, drop, mild over link <= 1.15):")
    for k, v in ratios.items():
        print(f"  {k:35s} {summary(v)}")
    Path(a.out).write_text(json.dumps({"n": a.n, "rounds": a.rounds, "load": load,
                                       "raw": raw, "ratios": ratios}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
