"""`mirrorgen mirror`: the mirrored twin of a dataset."""
from __future__ import annotations

import click

from mirrorgen.cli.common import (free_large_arrays_to_the_os, import_mujoco_without_rendering, emit_json, executor_options, handle_errors, lerobot_options,
                                  mirror_settings_options, setup_logging, verbosity_options, zarr_options)
from mirrorgen.errors import UsageError


def parse_vector(text: str | None, what: str):
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3:
        raise UsageError(f"{what} must be three comma-separated numbers like 0,1,0, got {text!r}")
    return values


@click.command("mirror")
@click.argument("source", type=click.Path(dir_okay=False))
@click.argument("output", type=click.Path(dir_okay=False))
@zarr_options
@lerobot_options
@mirror_settings_options
@click.option("--centre", metavar="CAMERA",
              help="Off-centre camera: roll its images so the initial TCP is on the centre line, then flip.")
@click.option("--centred-source", type=click.Path(dir_okay=False), metavar="PATH",
              help="With --centre: also write the source with the same centred images (train on both).")
@click.option("--recentre", is_flag=True,
              help="Add MirrorDuo's re-centred 9-D pose and 10-D delta/relative actions (twin and zarr).")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Processes mirroring demos in parallel (output order unchanged).")
@executor_options
@click.option("--overwrite", is_flag=True, help="Replace OUTPUT if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@verbosity_options
@handle_errors
def mirror_command(source, output, zarr_path, image_codec, lerobot_path, lerobot_settings, normal, point, camera, rules, drop, object_layout,
                   arm, centre, centred_source, recentre, workers, executor, ray_address, overwrite, as_json, verbose,
                   quiet):
    """Write the mirrored twin of SOURCE (robomimic/MimicGen HDF5) to OUTPUT, same schema.

    \b
    Example:
      mirrorgen mirror demo.hdf5 demo_mirrored.hdf5
      mirrorgen mirror demo.hdf5 twin.hdf5 --zarr merged.zarr
      mirrorgen mirror demo.hdf5 twin.hdf5 --lerobot lerobot_dataset/
      mirrorgen mirror demo.hdf5 twin.hdf5 --drop obs/robot0_proprio-state
    """
    free_large_arrays_to_the_os()
    import_mujoco_without_rendering()
    from mirrorgen.commands.twin import MirrorOptions, mirror_file

    setup_logging(verbose, quiet)
    if lerobot_settings is not None:
        import dataclasses

        lerobot_settings = dataclasses.replace(lerobot_settings, workers=workers)
        lerobot_settings.check()
    options = MirrorOptions(normal=parse_vector(normal, "--normal"), point=parse_vector(point, "--point"),
                            camera=camera, rules=tuple(rules), drop=tuple(drop), overwrite=overwrite,
                            object_layout=object_layout, recentre=recentre, centre=centre, arm=arm)
    summary = mirror_file(source, output, options, zarr_path=zarr_path, image_codec=image_codec,
                          progress=not quiet, workers=workers, centred_source=centred_source,
                          executor=executor, ray_address=ray_address,
                          lerobot_path=lerobot_path, lerobot_settings=lerobot_settings)
    check = summary["camera_check"]
    if check.get("status") == "disagrees" and summary["images"]:  # a low-dim file flips no image
        click.echo(f"warning: the {check['camera']} image flip reflects about a plane {check['angle_deg']:.2f} deg / "
                   f"{check['distance_mm']:.1f} mm from the robot's mirror plane; the flipped images are not the "
                   "mirror of the scene (see --centre)", err=True)
    if as_json:
        emit_json(summary)
    elif not quiet:
        click.echo(f"mirrored {summary['demos']} demos ({summary['steps']} steps, {summary['keys']} keys) "
                   f"in {summary['seconds']:.1f} s -> {output}", err=True)
