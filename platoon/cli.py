"""Command line: ``platoon run | compare | sweep | check | report | paper``.

Every bad input ends in one message naming the file, field, value and what is allowed, and
exit status 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from platoon import __version__
from platoon.config import CONTROLLER_NAMES
from platoon.errors import InputError, SimulationError, Terminated, terminate_as_interrupt
from platoon.rundir import output_dir, replacing, swap_in

PAPER_CASES = ("time-varying", "saturated", "gps-delay")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="platoon",
        description="Vehicle-platoon co-simulation with consensus controllers on Eclipse SUMO.",
    )
    parser.add_argument("--version", action="version", version=f"platoon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--quiet", action="store_true", help="no progress bars or summaries")
        p.add_argument("--overwrite", action="store_true",
                       help="replace an existing, non-empty output directory")

    def large(p: argparse.ArgumentParser) -> None:
        p.add_argument("--allow-large", action="store_true", dest="allow_large",
                       help="run even when the resource estimate exceeds the documented "
                            "limits (README: Resource limits)")

    def overrides(p: argparse.ArgumentParser) -> None:
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override an experiment field, e.g. controller.topology="
                       "leader-predecessor or actuation.lag_s=0.5 (VALUE is a TOML value; "
                       "repeatable)")

    def matched(p: argparse.ArgumentParser) -> None:
        p.add_argument("--matched-spacing", type=_gap, metavar="GAP", dest="matched",
                       help="every controller's desired gap at the cruise speed "
                       "(leader.speed_mps) is GAP m: time-headway policies get the headway "
                       "that gives it (platoon.matched_spacing_m)")

    p = sub.add_parser("run", help="run one experiment")
    p.add_argument("experiment", type=Path, help="experiment TOML file")
    p.add_argument("--out", type=Path, help="run directory (default runs/<name>)")
    p.add_argument("--plant", choices=("ideal", "sumo"), help="override the file's plant")
    matched(p)
    overrides(p)
    common(p)
    large(p)

    p = sub.add_parser("compare", help="one experiment, several controllers, one report")
    p.add_argument("experiment", type=Path)
    p.add_argument("--controllers", default="compositional,conventional,naive",
                   help="comma-separated controllers, any of: " + ", ".join(CONTROLLER_NAMES)
                   + " (compositional-3: the lag-aware order-3 law; cc-*: SUMO's CC model; "
                   "sumo-*: SUMO's ACC/CACC models; default: compositional,conventional,"
                   "naive)")
    p.add_argument("--out", type=Path, help="output directory (default runs/<name>-compare)")
    p.add_argument("--plant", choices=("ideal", "sumo"))
    p.add_argument("--traffic", choices=("replay", "closed-loop"),
                   help="on traffic: every controller meets a reference run's recorded "
                   "disturbance (replay, the default), or the traffic reacts to each "
                   "(closed-loop, with --seeds)")
    p.add_argument("--seeds", type=_seed_list, metavar="S1,S2,...",
                   help="closed-loop traffic: one run per seed, median and min-max in the "
                   "ranking")
    p.add_argument("--reference", metavar="CONTROLLER",
                   help="replay: the controller of the reference run whose traffic is "
                   "recorded (default: the file's protocol)")
    matched(p)
    overrides(p)
    common(p)
    large(p)

    p = sub.add_parser("check", help="validate an experiment against its network, print "
                       "the route, the insertion and the traffic it meets")
    p.add_argument("experiment", type=Path, help="experiment TOML file")
    p.add_argument("--plant", choices=("ideal", "sumo"), help="override the file's plant")
    overrides(p)

    p = sub.add_parser("report", help="(re)build reports from run, comparison or sweep dirs")
    p.add_argument("dirs", type=Path, nargs="+")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser(
        "paper",
        help="reproduce a case study of Hansson & Tegling (Figures 1-3)",
        description=_paper_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("case", choices=PAPER_CASES)
    p.add_argument("--out", type=Path, help="output directory (default runs/paper-<case>)")
    p.add_argument("--duration", type=float, help="override the simulated horizon [s]")
    common(p)
    large(p)

    p = sub.add_parser("map", help="a string-stability map over two parameters, drawn "
                       "against theory (resumable; ideal-plant points batched)")
    p.add_argument("experiment", type=Path, help="experiment TOML file")
    p.add_argument("--x", required=True, metavar="KEY=START:STOP:N",
                   help="the x axis: an experiment field (as in --set; several joined by "
                   "commas take the value together) and its values, START:STOP:N, "
                   "START:STOP:N:log or a list [v1, v2, ...]")
    p.add_argument("--y", required=True, metavar="KEY=START:STOP:N", help="the y axis")
    p.add_argument("--controllers", help="one map per controller (comma-separated, as for "
                   "platoon compare); default: the file's own")
    p.add_argument("--out", type=Path, help="map directory (default runs/<name>)")
    p.add_argument("--name", help="the map's name (default <experiment name>-map)")
    p.add_argument("--plant", choices=("ideal", "sumo"), help="override the file's plant")
    p.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, tcp://HOST:PORT")
    p.add_argument("--timeout-per-run", type=float, dest="timeout", help="seconds per run")
    p.add_argument("--retry-failed", action="store_true",
                   help="redo failed, timed-out and crashed points")
    p.add_argument("--no-batch", action="store_false", dest="batch",
                   help="run every ideal-plant point on its own (same figures, slower)")
    p.add_argument("--keep-runs", action="store_true",
                   help="every point writes its whole run directory (trajectories too)")
    overrides(p)
    p.add_argument("--quiet", action="store_true")
    large(p)

    p = sub.add_parser("sweep", help="a resumable grid of runs (local processes or Dask)")
    p.add_argument("sweep", type=Path, help="sweep TOML file")
    p.add_argument("--out", type=Path, help="sweep directory (default runs/<sweep name>)")
    p.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, tcp://HOST:PORT")
    p.add_argument("--timeout-per-run", type=float, dest="timeout", help="seconds per run")
    p.add_argument("--retry-failed", action="store_true",
                   help="redo failed, timed-out and crashed runs")
    p.add_argument("--no-batch", action="store_false", dest="batch",
                   help="run every ideal-plant run on its own (default: those that can share "
                        "a batch are simulated together, with the same results)")
    p.add_argument("--quiet", action="store_true")
    large(p)
    return parser


def _seed_list(text: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integer "
                                         "seeds (e.g. 1,2,3)") from None
    if not seeds or any(not 0 <= x <= 2**31 - 1 for x in seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: seeds are integers in 0..{2**31 - 1}")
    return seeds


def _gap(text: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of metres") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a gap is a finite number of metres > 0")
    return value


def _paper_help() -> str:
    from platoon.paper import describe_cases

    return describe_cases()


def _overrides(args) -> dict | None:
    """``--plant`` and every ``--set KEY=VALUE`` as one nested override table."""
    from platoon.config import merge_tables
    from platoon.schema import tomllib

    over: dict = {"plant": args.plant} if args.plant else {}
    if getattr(args, "matched", None) is not None:
        over["platoon"] = {"matched_spacing_m": args.matched}
    for item in args.set:
        key, sep, text = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise InputError(f"{item!r} is not KEY=VALUE (e.g. controller.topology="
                             "leader-predecessor)", field="--set")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()  # a bare word: a string
        for part in reversed(parts):
            value = {part: value}
        over = merge_tables(over, value)
    return over or None


def _cmd_run(args) -> int:
    import dataclasses

    from platoon.config import load_experiment
    from platoon.preflight import blame_user, check_run
    from platoon.runner import simulate

    over = _overrides(args)
    exp = load_experiment(args.experiment, over)
    out = output_dir(args.out, exp.name, args.overwrite)
    check_run(exp, str(args.experiment), allow_large=args.allow_large)
    target, swap = replacing(out, args.overwrite)
    try:
        res = simulate(exp, target, file=str(args.experiment), quiet=args.quiet)
    except BaseException as exc:
        if swap:
            shutil.rmtree(target, ignore_errors=True)
        if isinstance(exc, InputError):
            raise blame_user(exc, exp, str(args.experiment)) from None
        raise
    if swap:
        swap_in(target, out)
        res = dataclasses.replace(res, path=out)
    if not args.quiet:
        _summary(res)
    if res.status == "data-fault":  # not physics: the run's data failed (exit status 1)
        fault = (res.metrics.get("data_fault") or {}).get("text", "a non-finite signal")
        print(f"platoon: data fault: {fault}; the run stopped at "
              f"{res.metrics['data_fault']['time_s']:.4g} s ({res.path})", file=sys.stderr)
        return 1
    return 0


def _summary(res) -> None:
    from platoon.analysis import run_outcome, summary_row

    row = summary_row(res.metrics)
    outcome = run_outcome(res.metrics, _config_of(res.path), res.events)
    print(f"{res.path}: status {res.status}. {outcome['text']}"
          + ("" if outcome["complete"] else " (the figures below are partial)"))
    if res.status in ("diverged", "data-fault"):  # no growth verdict from such a run
        row = {k: v for k, v in row.items() if k != "growth"}
    for key in ("stability_note", "growth", "head_to_tail_linf", "max_peak_error_m",
                "min_gap_m", "collisions"):
        if row.get(key) is not None:
            print(f"  {key}: {row[key]}")
    if res.metrics.maneuvers:  # the figures above are by vehicle index; these by manoeuvre
        from platoon.analysis.maneuvers import summary_lines

        print("\n".join(summary_lines(res.metrics.maneuvers)))
    if (res.path / "report.html").exists():
        print(f"  report: {res.path / 'report.html'}")


def _config_of(run_dir: Path) -> dict:
    from platoon.schema import read_toml

    try:
        return read_toml(run_dir / "config.toml")
    except InputError:
        return {}


def _cmd_compare(args) -> int:
    from platoon.compare import compare

    over = _overrides(args)
    protocols = [p.strip() for p in args.controllers.split(",") if p.strip()]
    report = compare(args.experiment, protocols, args.out, overrides=over,
                     overwrite=args.overwrite, quiet=args.quiet, allow_large=args.allow_large,
                     traffic=args.traffic, seeds=args.seeds, reference=args.reference)
    if not args.quiet:
        print(f"comparison report: {report}")
    return 0


def _cmd_check(args) -> int:
    from platoon.check import check_experiment

    print("\n".join(check_experiment(args.experiment, _overrides(args)).lines))
    return 0


def _cmd_report(args) -> int:
    from platoon.analysis.report import build_reports

    for d in args.dirs:
        if not d.is_dir():
            raise InputError("not a directory (expected a run, comparison or sweep directory)",
                             file=str(d))

    def tables(d: Path) -> dict[Path, tuple[int, int]]:  # the .csv/.md files and their stamps
        return {f: (f.stat().st_mtime_ns, f.stat().st_size) for f in d.rglob("*")
                if f.is_file() and f.suffix in (".csv", ".md")}

    before = {f: st for d in args.dirs for f, st in tables(d).items()}
    paths = build_reports(args.dirs)
    if not args.quiet:  # what was written, where (issue 21: it said nothing of it)
        for p in paths:
            also = sorted(f.name for f, st in tables(p.parent).items()
                          if f.parent == p.parent and before.get(f) != st)
            print(f"wrote {p}" + (f" (and {', '.join(also)} beside it)" if also else ""))
    return 0


def _cmd_paper(args) -> int:
    from platoon.paper import run_case

    out = output_dir(args.out, f"paper-{args.case}", args.overwrite)
    result = run_case(args.case, out, duration_s=args.duration, quiet=args.quiet,
                      allow_large=args.allow_large)
    if not args.quiet:
        print(result.summary())
    return 0


def _cmd_sweep(args) -> int:
    """0 when every run finished (whatever its physics), 1 when some failed, timed out or
    crashed (they can be redone with ``--retry-failed``)."""
    from platoon.sweep import run_sweep

    result = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                       timeout_s=args.timeout, retry_failed=args.retry_failed,
                       quiet=args.quiet, allow_large=args.allow_large, batch=args.batch)
    return 1 if result.failed else 0


def _cmd_map(args) -> int:
    """0 when every point finished (whatever its physics, invalid points included), 1 when
    some failed, timed out or crashed."""
    from platoon.maps import parse_axis, run_map

    x = parse_axis(args.x, "--x")
    y = parse_axis(args.y, "--y")
    controllers = None
    if args.controllers is not None:
        controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
        if not controllers:
            raise InputError(f"{args.controllers!r} names no controller", field="--controllers")
    result = run_map(args.experiment, x, y, args.out, controllers=controllers,
                     overrides=_overrides(args), name=args.name, workers=args.workers,
                     scheduler=args.scheduler, timeout_s=args.timeout,
                     retry_failed=args.retry_failed, quiet=args.quiet, batch=args.batch,
                     keep_runs=args.keep_runs, allow_large=args.allow_large)
    return 1 if result.failed else 0


COMMANDS = {
    "run": _cmd_run,
    "map": _cmd_map,
    "compare": _cmd_compare,
    "check": _cmd_check,
    "report": _cmd_report,
    "paper": _cmd_paper,
    "sweep": _cmd_sweep,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``platoon`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    previous = terminate_as_interrupt()
    try:
        return COMMANDS[args.command](args)
    except InputError as exc:
        print(message_block("platoon: error: ", str(exc)), file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(message_block("platoon: simulation failed: ", str(exc)), file=sys.stderr)
        return 1
    except Terminated:
        print("platoon: terminated (SIGTERM); temporary files removed", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("platoon: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # an output that cannot be written: disk full, permissions...
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"platoon: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2 if isinstance(exc, (PermissionError, FileNotFoundError)) else 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def message_block(head: str, text: str) -> str:
    """One line for the tool's own message; any further text (SUMO's own output) follows as
    an indented block below it, never in place of that line.

    Parameters
    ----------
    head : the prefix of the first line (``"platoon: error: "``).
    text : the message; its first line is the tool's, the rest SUMO's.

    Returns
    -------
    str
    """
    first, *rest = text.strip().splitlines() or [""]
    lines = [head + first]
    lines += ["    " + line for line in rest if line.strip()]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
