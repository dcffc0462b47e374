"""`mirrorgen preview`: a demo and its twin side by side (picture or video)."""
from __future__ import annotations

import click

from mirrorgen.cli.common import emit_json, report_options, setup_logging
from mirrorgen.errors import UsageError


def _parse_at(text: str | None) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        return tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise UsageError(f"--at takes comma-separated step numbers, e.g. 0,20,40; got {text!r}") from None


@click.command("preview")
@click.argument("source", type=click.Path(dir_okay=False))
@click.argument("twin", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), metavar="OUT.png|.jpg|.mp4|.avi",
              help="The preview: a picture (.png, .jpg) or a side-by-side video (.mp4, .avi).")
@click.option("--demo", default="demo_0", show_default=True, help="Which demo to show.")
@click.option("--steps", type=int, default=None, help="Picture: this many evenly spaced time steps [default: 4].")
@click.option("--at", "at", metavar="T1,T2,...", default=None, help="Picture: exactly these time steps.")
@click.option("--fps", type=float, default=20.0, show_default=True, help="Video frame rate.")
@click.option("--panel-size", type=int, default=252, show_default=True,
              help="Target height of a frame in pixels (frames are enlarged by a whole factor, nearest pixel).")
@click.option("--flip-vertical/--no-flip-vertical", default=False, show_default=True,
              help="Turn frames upside down for display: for files that store raw (bottom-up, OpenGL) renders. "
                   "robomimic, MimicGen and mirrorgen record store them upright.")
@click.option("--overlay/--no-overlay", default=True, show_default=True,
              help="Draw the end-effector path on world-fixed cameras.")
@click.option("--no-check", is_flag=True, help="Skip comparing TWIN's recorded source digest with SOURCE.")
@click.option("--overwrite", is_flag=True, help="Replace OUTPUT if it exists.")
@report_options("Print the summary as JSON on stdout.")
def preview_command(source, twin, output, demo, steps, at, fps, panel_size, flip_vertical, overlay, no_check,
                    overwrite, as_json, verbose, quiet):
    """Show a demo of SOURCE next to its mirrored twin in TWIN.

    For every camera, the original frame beside the twin's, at a few time steps (picture) or at
    every step (video); on third-person (world-fixed) cameras the end-effector path
    obs/robot0_eef_pos projected into the image; below, the end effector's x, y, z over time for
    both. Warns if TWIN does not record SOURCE as its source.

    \b
    Example:
      mirrorgen mirror demo.hdf5 twin.hdf5
      mirrorgen preview demo.hdf5 twin.hdf5 --demo demo_0 -o preview.png
      mirrorgen preview demo.hdf5 twin.hdf5 --at 0,30,60 -o preview.jpg
      mirrorgen preview demo.hdf5 twin.hdf5 --demo demo_3 -o preview.mp4 --fps 20
    """
    from mirrorgen.commands.preview import PreviewOptions, write_preview

    setup_logging(verbose, quiet)
    options = PreviewOptions(demo=demo, steps=steps, at=_parse_at(at), fps=fps, panel_size=panel_size,
                             flip_vertical=flip_vertical, overlay=overlay, check_digest=not no_check,
                             overwrite=overwrite)
    summary = write_preview(source, twin, output, options)
    if as_json:
        emit_json(summary)
    elif not quiet:
        what = (f"steps {', '.join(map(str, summary['time_steps']))}" if summary["kind"] == "image"
                else f"{summary['frames']} frames at {summary['fps']:g} fps")
        cams = ", ".join(summary["cameras"]) or "no cameras, plot only"
        click.echo(f"preview of {summary['demo']} ({cams}; {what}; {summary['size'][0]}x{summary['size'][1]}) "
                   f"-> {summary['output']}", err=True)
