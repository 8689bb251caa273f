"""The README's table of the paper's laws and two peers at traffic signals (section
"Traffic signals and plain networks"), row by row from a run's metrics.json: the shipped
``urban-signals.toml`` compared with

    platoon compare sumo_scenarios/experiments/urban-signals.toml \\
        --controllers compositional,conventional,naive,acc,ploeg-cacc
"""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
CONTROLLERS = ("compositional", "conventional", "naive", "acc", "ploeg-cacc")
COMMAND = ("platoon compare sumo_scenarios/experiments/urban-signals.toml --controllers "
           + ",".join(CONTROLLERS))
#: the same with the followers splitting at signals (rows named "<controller>, split")
SPLIT = " --set platoon.at_signal=split"


def spacing(config: dict) -> str:
    p = config["platoon"]
    if p["spacing_policy"] == "constant":
        return f"{p['spacing_m'][-1]:g} m"
    return f"{p['standstill_m'][-1]:g} m + {p['headway_s'][-1]:g} s v"


def row(name: str, metrics: dict, config: dict) -> str:
    """The README table row of one controller's run (``name`` its first cell)."""
    s, sa = metrics["signals"], metrics["safety"]
    status = metrics["status"]
    if status != "ok":
        status += f" at {metrics['outcome']['ended_s']:.1f} s"
    red = s["red_crossings"]
    reds = "0" if not red else (f"{red} ({s['max_seconds_into_red']:.1f} s into red at the "
                                "latest)")
    worst = max((w["worst_spacing_error_m"] for w in s["stop_waves"]), default=None)
    lost = s["time_lost_s"]
    cells = [name, spacing(config), status, str(s["stops"]), reds, str(s["splits"]),
             f"{sa['min_gap_m']:.2f} m", "-" if worst is None else f"{worst:.2f} m",
             f"{lost[0]:.1f} / {lost[-1]:.1f} s"]
    return "| " + " | ".join(cells) + " |"


#: The first line of the table's header.
HEADER = "| controller | spacing | status | signal stops | red crossings |"


def readme_rows() -> list[str]:
    """The rows of the README's signal table (the lines after its header, to a blank)."""
    lines = README.read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith(HEADER))
    rows = []
    for ln in lines[k + 2:]:
        if not ln.startswith("| "):
            break
        rows.append(ln.strip())
    return rows
