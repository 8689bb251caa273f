"""``platoon compare``: the same experiment under several protocols, one comparison report."""

from __future__ import annotations

import difflib
from pathlib import Path

from platoon.config import CONTROLLER_NAMES, load_experiment
from platoon.errors import InputError
from platoon.runner import simulate, with_protocol


def compare(
    experiment: str | Path,
    protocols: list[str],
    out: Path | None = None,
    *,
    overrides: dict | None = None,
    overwrite: bool = False,
    quiet: bool = True,
) -> Path:
    """Run ``experiment`` once per protocol into ``out/runs/<protocol>/`` and write
    ``out/report.html`` and ``out/metrics.csv``; return the report's path."""
    from platoon.cli import _out_dir

    bad = [p for p in protocols if p not in CONTROLLER_NAMES]
    if bad or not protocols:
        close = difflib.get_close_matches(bad[0], CONTROLLER_NAMES, n=1) if bad else []
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise InputError(
            f"{','.join(bad) or '(empty)'!s} is not allowed{hint}; allowed: "
            f"{', '.join(CONTROLLER_NAMES)} (comma-separated)",
            field="--controllers",
        )
    if len(set(protocols)) != len(protocols):
        raise InputError(f"{','.join(protocols)} names a protocol twice", field="--controllers")
    exp = load_experiment(experiment, overrides)
    out = _out_dir(out, f"{exp.name}-compare", overwrite)
    run_dirs = []
    for p in protocols:
        res = simulate(with_protocol(exp, p, str(experiment)), out / "runs" / p,
                       file=str(experiment),
                       quiet=quiet)
        run_dirs.append(res.path)
        if not quiet:
            from platoon.analysis import run_outcome
            from platoon.config import to_dict

            outcome = run_outcome(res.metrics, to_dict(exp), res.events)
            print(f"{p}: {res.status}. {outcome['text']}")
    from platoon.report import write_comparison_report

    return write_comparison_report(run_dirs, out, labels=protocols, title=exp.name)
