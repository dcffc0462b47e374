"""`mirrorgen record`: scripted demonstrations in robosuite, written as robomimic HDF5."""
from __future__ import annotations

import click

from mirrorgen.cli.common import emit_json, handle_errors, setup_logging, verbosity_options
from mirrorgen.errors import MirrorgenError

#: every task with a scripted solver (mirrorgen.validators.policies.POLICIES; a test keeps the two
#: alike): robosuite's, and MimicGen's (those need the mimicgen package)
TASKS = ("Lift", "Stack", "NutAssemblySquare", "NutAssemblyRound", "PickPlaceCan", "PickPlace", "Door", "TwoArmLift",
         "Stack_D0", "Stack_D1", "StackThree_D0", "StackThree_D1", "Square_D0", "Square_D1", "Square_D2",
         "NutAssembly_D0", "PickPlace_D0", "Threading_D0")
#: robosuite 1.4.1's single-arm robots, each with its default gripper (docs/tasks.md says which
#: of them mirror; the Sawyer loads only under mujoco 2.3)
ROBOTS = ("Panda", "Sawyer", "IIWA", "UR5e", "Kinova3", "Jaco")


@click.command("record")
@click.argument("output", type=click.Path(dir_okay=False))
@click.option("--task", type=click.Choice(TASKS), default="Stack", show_default=True)
@click.option("--demos", "n_demos", type=click.IntRange(min=1), default=5, show_default=True,
              help="Number of successful demos to keep.")
@click.option("--side", type=click.Choice(["left", "right", "any"]), default=None,
              help="Where objects start: world y > 0 (robot's left), y < 0, or the task default. "
                   "Default: left for Lift, Stack and NutAssemblySquare, any for the others.")
@click.option("--robot", type=click.Choice(ROBOTS), default="Panda", show_default=True,
              help="The arm (with robosuite's default gripper for it).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--cameras", default="", help="Comma-separated cameras to record, e.g. agentview,robot0_eye_in_hand.")
@click.option("--image-size", type=click.IntRange(min=8, max=1024), default=84, show_default=True)
@click.option("--overwrite", is_flag=True, help="Replace OUTPUT if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@verbosity_options
@handle_errors
def record_command(output, task, n_demos, side, robot, seed, cameras, image_size, overwrite, as_json, verbose, quiet):
    """Record one-sided scripted demos of a robosuite task (needs mirrorgen[sim]).

    \b
    Example:
      mirrorgen record stack.hdf5 --task Stack --demos 10 --side left \\
          --cameras agentview,robot0_eye_in_hand --image-size 84
    """
    setup_logging(verbose, quiet)
    try:
        from mirrorgen.validators.record import record_dataset
    except ImportError as exc:
        raise MirrorgenError(f"recording needs robosuite ({exc.name or exc})",
                             hint="pip install 'mirrorgen[sim]'") from None
    from mirrorgen.validators.record import SIDE_Y_RANGES

    side = side or ("left" if task in SIDE_Y_RANGES else "any")
    cams = tuple(c.strip() for c in cameras.split(",") if c.strip())
    summary = record_dataset(output, task, n_demos, side=side, seed=seed, cameras=cams, robot=robot,
                             image_size=image_size, overwrite=overwrite, progress=not quiet)
    if as_json:
        emit_json(summary)
    elif not quiet:
        click.echo(f"recorded {summary.get('demos')} {task} demos ({robot}) to {output}", err=True)
