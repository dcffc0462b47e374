"""`mirrorgen validate`: check a twin statically, or replay it in the simulator (--replay)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from mirrorgen.cli.common import emit_json, executor_options, handle_errors, setup_logging, verbosity_options
from mirrorgen.errors import MirrorgenError, UsageError


def _write_report(path, report) -> None:
    from mirrorgen.io.atomic import atomic_output

    with atomic_output(path, overwrite=True) as tmp:
        Path(tmp).write_text(json.dumps(report, indent=2, default=str))


def _given(ctx: click.Context, name: str) -> bool:
    """Set by the user for this run (not a default from a configuration file)."""
    from click.core import ParameterSource

    return ctx.get_parameter_source(name) not in (ParameterSource.DEFAULT, ParameterSource.DEFAULT_MAP)


@click.command("validate")
@click.argument("twin", type=click.Path(dir_okay=False))
@click.option("--source", type=click.Path(dir_okay=False), metavar="IN.hdf5",
              help="Static: also check every source<->twin relation (re-mirror and compare, digest).")
@click.option("--replay", is_flag=True, help="Replay every demo in robosuite; keep the successful ones (-o).")
@click.option("-o", "--output", "kept", type=click.Path(dir_okay=False), metavar="KEPT.hdf5",
              help="With --replay: write the successful demos (states/obs from the replay) here.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False), metavar="REPORT.json",
              help="Write the full report as JSON.")
@click.option("--render", is_flag=True, help="With --replay: re-render camera observations in the mirrored scene.")
@click.option("--baseline", type=click.Path(dir_okay=False), metavar="SOURCE.hdf5",
              help="With --replay: also replay the originals and compare open-loop success.")
@click.option("--success-at", type=click.Choice(["any", "end"]), default="any", show_default=True,
              help="Success at any step, or only at the last step.")
@click.option("--min-success-rate", type=click.FloatRange(min=0.0), default=None, metavar="R",
              help="With --replay: exit 3 if the mirrored success rate is below R (0..1).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --replay: simulator processes (each builds its env once).")
@executor_options
@click.option("--limit", type=click.IntRange(min=1), default=None, metavar="N",
              help="With --replay: only the first N demos (quick checks).")
@click.option("--overwrite", is_flag=True, help="Replace KEPT.hdf5 if it exists.")
@click.option("--resume", is_flag=True,
              help="With --replay: continue an interrupted run from its checkpoint (.KEPT.hdf5.mirrorgen-checkpoint/ "
                   "beside -o, else beside --report): only unfinished demos are replayed, the outputs are "
                   "the same as an uninterrupted run's. Refused if the inputs or settings changed. Without "
                   "--resume a run discards an earlier checkpoint.")
@click.option("--servo", is_flag=True,
              help="With --replay: goal-consistent replay, each action after the first re-expressed against the "
                   "pose reached so every OSC goal is the mirror of the original's, and for IK arms the "
                   "controller holding the twin of init_qpos in its null space (for arms whose twins drift "
                   "open loop: docs/tasks.md#robots); KEPT holds the actions stepped.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@verbosity_options
@handle_errors
def validate_command(twin, source, replay, kept, report_path, render, baseline, success_at, min_success_rate,
                     workers, executor, ray_address, limit, overwrite, resume, servo, as_json, verbose, quiet):
    """Check that TWIN (written by `mirrorgen mirror`) is a valid mirrored twin.

    \b
    Static (no simulator): lengths, finite values, unit quaternions, provenance, forward
    kinematics of the states vs the eef observations; with --source every relation to the
    source. Exit 1 on any failure.
    \b
    --replay: execute each demo open loop in robosuite, write the successful ones to -o.
    A demo whose simulation breaks (MuJoCo instability, an exception) fails with its error in
    the report; the run goes on. Finished demos are checkpointed: after a crash or kill, the
    same command with --resume continues where it stopped.
    \b
    Example:
      mirrorgen validate twin.hdf5 --source demo.hdf5 --report check.json
      mirrorgen validate --replay twin.hdf5 -o kept.hdf5 --report replay.json --baseline demo.hdf5
    """
    setup_logging(verbose, quiet)
    if not replay and executor == "ray" and _given(click.get_current_context(), "executor"):
        raise UsageError("--executor ray needs --replay")
    if not replay:
        if servo:
            raise UsageError("--servo needs --replay")
        _static(twin, source, kept, render, baseline, min_success_rate, resume, report_path, as_json, verbose, quiet)
        return
    _replay(twin, source, kept, report_path, render, baseline, success_at, min_success_rate, workers, executor,
            ray_address, limit, overwrite, resume, as_json, quiet, servo)


def _static(twin, source, kept, render, baseline, min_success_rate, resume, report_path, as_json, verbose, quiet):
    """``validate`` without ``--replay``: the static check."""
    from click.core import ParameterSource

    from mirrorgen.commands.validate import ValidationFailed, first_failure_line, summary_lines, validate_file

    ctx = click.get_current_context()
    for flag, name, value in (("-o", "kept", kept), ("--render", "render", render),
                              ("--baseline", "baseline", baseline),
                              ("--min-success-rate", "min_success_rate", min_success_rate),
                              ("--resume", "resume", resume)):
        # a [validate] table in mirrorgen.toml holds replay settings: the static check ignores them
        if value and ctx.get_parameter_source(name) != ParameterSource.DEFAULT_MAP:
            raise UsageError(f"{flag} needs --replay")
    report = validate_file(twin, source, progress=not quiet)
    if report_path:
        _write_report(report_path, report)
    if as_json:
        emit_json(report)
    elif not quiet and (report["ok"] or verbose):  # a failure is one line unless -v
        click.echo("\n".join(summary_lines(report)), err=True)
    if not report["ok"]:
        raise ValidationFailed(first_failure_line(report), report, file=str(twin))


def _replay(twin, source, kept, report_path, render, baseline, success_at, min_success_rate, workers, executor,
            ray_address, limit, overwrite, resume, as_json, quiet, servo=False):
    """``validate --replay``: every twin replayed in robosuite."""
    if source:
        raise UsageError("--source is for the static check; with --replay use --baseline SOURCE")
    if kept is None and not report_path:
        raise UsageError("--replay needs -o KEPT.hdf5 and/or --report REPORT.json")
    try:
        import importlib.util

        from mirrorgen.validators.replay import replay_file, summary_lines

        if importlib.util.find_spec("robosuite") is None:  # found, not imported: workers import it
            raise ImportError("No module named 'robosuite'")
    except ImportError as exc:
        raise MirrorgenError(f"--replay needs robosuite ({exc})",
                             hint="install the simulator extra: pip install 'mirrorgen[sim]'") from None
    demos = None
    if limit is not None:
        from mirrorgen.io import dataset

        with dataset.open_dataset(twin) as f:
            demos = dataset.demo_names(f)[:limit]
    try:
        report = replay_file(twin, kept, report_path=report_path, render=render, baseline=baseline,
                             success_at=success_at, workers=workers, progress=not quiet, overwrite=overwrite,
                             demos=demos, resume=resume, min_success_rate=min_success_rate,
                             executor=executor, ray_address=ray_address, servo=servo)
    except KeyboardInterrupt:
        click.echo("interrupted: the same command with --resume continues the run",
                   err=True)
        sys.exit(130)
    if as_json:
        emit_json(report)
    elif not quiet:
        click.echo("\n".join(summary_lines(report)), err=True)
    if min_success_rate is not None and report["success_rate"] < min_success_rate:
        from mirrorgen.commands.validate import BelowSuccessRate

        raise BelowSuccessRate(f"mirrored open-loop success rate {report['success_rate']:.1%} is below "
                               f"--min-success-rate {min_success_rate:.1%}", file=str(twin))
