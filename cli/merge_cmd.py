"""`mirrorgen merge`: originals and twins in one robomimic file."""
from __future__ import annotations

import click

from mirrorgen.cli.common import (free_large_arrays_to_the_os, import_mujoco_without_rendering, emit_json, handle_errors, lerobot_options, setup_logging, verbosity_options,
                                  zarr_options)


@click.command("merge")
@click.argument("source", type=click.Path(dir_okay=False))
@click.argument("twin", type=click.Path(dir_okay=False))
@click.argument("output", type=click.Path(dir_okay=False))
@zarr_options
@lerobot_options
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="With --lerobot: processes encoding the videos in parallel (same bytes as one).")
@click.option("--filter-key", "filter_keys", multiple=True, metavar="NAME=N,K",
              help="Also write mask/NAME with the first N originals and the first K twins (repeatable).")
@click.option("--no-check", is_flag=True,
              help="Skip the check that TWIN records SOURCE's digest (demos, lengths, keys and env_args "
                   "are still checked).")
@click.option("--overwrite", is_flag=True, help="Replace OUTPUT (and the zarr store) if it exists.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@verbosity_options
@handle_errors
def merge_command(source, twin, output, zarr_path, image_codec, lerobot_path, lerobot_settings, workers,
                  filter_keys, no_check, overwrite, as_json,
                  verbose, quiet):
    """Write SOURCE's demos and their mirrored TWIN's into one robomimic file OUTPUT.

    TWIN must be `mirrorgen mirror SOURCE TWIN`'s output. OUTPUT holds SOURCE's n demos as
    demo_0..demo_{n-1} (in SOURCE's order), then their twins as demo_n..demo_{2n-1} in the
    same order; each demo's attrs mirrorgen_origin ("original"/"mirrored") and
    mirrorgen_source_demo (its name in SOURCE) say where it came from. SOURCE's masks
    (train, valid, ...) list each of their demos and its twin.

    \b
    Choosing what to train on (robomimic config.train.hdf5_filter_key):
      all demos                 no filter key (or a SOURCE mask such as "train")
      originals only            "original"
      twins only                "mirrored"
      N originals + K twins     --filter-key NAME=N,K writes mask/NAME with the first N
                                originals and the first K twins (the twins of the first K
                                originals); for any other subset write your own mask:
                                f["mask/NAME"] = np.array([b"demo_0", ...]) with h5py

    \b
    Example:
      mirrorgen mirror demo.hdf5 twin.hdf5
      mirrorgen merge demo.hdf5 twin.hdf5 merged.hdf5
      mirrorgen merge demo.hdf5 twin.hdf5 merged.hdf5 --filter-key few=50,10 --zarr merged.zarr
      mirrorgen merge demo.hdf5 twin.hdf5 merged.hdf5 --lerobot lerobot_dataset/
    """
    free_large_arrays_to_the_os()
    import_mujoco_without_rendering()
    from mirrorgen.commands.merge import MergeOptions, merge_files, parse_filter_key

    setup_logging(verbose, quiet)
    if lerobot_settings is not None:
        import dataclasses

        lerobot_settings = dataclasses.replace(lerobot_settings, workers=workers)
        lerobot_settings.check()
    options = MergeOptions(overwrite=overwrite, check_digest=not no_check,
                           filter_keys=tuple(parse_filter_key(t) for t in filter_keys))
    summary = merge_files(source, twin, output, options, zarr_path=zarr_path, image_codec=image_codec,
                          progress=not quiet, lerobot_path=lerobot_path, lerobot_settings=lerobot_settings)
    if as_json:
        emit_json(summary)
    elif not quiet:
        click.echo(f"merged {summary['originals']} originals + {summary['mirrored']} twins "
                   f"({summary['steps']} steps; masks: {', '.join(summary['masks'])}) "
                   f"in {summary['seconds']:.1f} s -> {output}", err=True)
