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
    out: str | Path | None = None,
    *,
    overrides: dict | None = None,
    overwrite: bool = False,
    quiet: bool = True,
    allow_large: bool = False,
) -> Path:
    """Run ``experiment`` once per protocol into ``out/runs/<protocol>/`` and write
    ``out/report.html`` and ``out/metrics.csv``; return the report's path.

    Every run is checked (:func:`platoon.preflight.check_run`; ``allow_large`` overrides the
    resource limits) before the first starts; with ``overwrite`` the old directory's whole
    contents are replaced when the comparison has finished."""
    import shutil

    from platoon.preflight import blame_user, check_run
    from platoon.rundir import output_dir, replacing, swap_in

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
    out = output_dir(None if out is None else Path(out), f"{exp.name}-compare", overwrite)
    variants = [with_protocol(exp, p, str(experiment)) for p in protocols]
    for variant in variants:
        check_run(variant, str(experiment), allow_large=allow_large)
    target, swap = replacing(out, overwrite)
    try:
        run_dirs = []
        for p, variant in zip(protocols, variants, strict=True):
            try:
                res = simulate(variant, target / "runs" / p, file=str(experiment),
                               quiet=quiet)
            except InputError as exc:
                raise blame_user(exc, variant, str(experiment)) from None
            run_dirs.append(res.path)
            if not quiet:
                from platoon.analysis import run_outcome

                outcome = run_outcome(res.metrics, variant, res.events)
                print(f"{p}: {res.status}. {outcome['text']}")
        from platoon.analysis.report import write_comparison_report

        report = write_comparison_report(run_dirs, target, labels=protocols, title=exp.name)
    except BaseException:
        if swap:
            shutil.rmtree(target, ignore_errors=True)
        raise
    if swap:
        swap_in(target, out)
        report = out / report.relative_to(target)
    return report
