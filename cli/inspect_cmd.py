"""`mirrorgen inspect`: what is in a dataset."""
from __future__ import annotations

import click

from mirrorgen.cli.common import emit_json, handle_errors, setup_logging, verbosity_options


@click.command("inspect")
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@verbosity_options
@handle_errors
def inspect_command(path: str, as_json: bool, verbose: int, quiet: bool) -> None:
    """Show demos, keys, controller and versions of a robomimic/MimicGen HDF5 file.

    \b
    Example:
      mirrorgen inspect demo.hdf5
      mirrorgen inspect demo.hdf5 --json | jq .demos
    """
    from mirrorgen.inspection import inspect_dataset

    setup_logging(verbose, quiet)
    info = inspect_dataset(path)
    if as_json:
        emit_json(info)
        return
    rows = [
        ("file", f"{info['file']} ({info['size_bytes'] / 1e6:.1f} MB)"),
        ("environment", info["env_name"]),
        ("robosuite", f"recorded {info['robosuite_recorded']}, installed {info['robosuite_installed'] or 'none'}"),
        ("action space", info["action_space"] or "unsupported"),
        ("demos", f"{info['demos']} ({info['samples']} samples; length {info['length_min']}"
                  f"..{info['length_max']}, mean {info['length_mean']:.1f})"),
        ("cameras", ", ".join(info["cameras"]) or "none"),
        ("masks", ", ".join(f"{k} ({v})" for k, v in info["masks"].items()) or "none"),
    ]
    width = max(len(r[0]) for r in rows)
    for k, v in rows:
        click.echo(f"{k:<{width}}  {v}")
    click.echo("\nkeys (first demo) and the mirror rule each gets:")
    kw = max(len(k["path"]) for k in info["keys"])
    for k in info["keys"]:
        click.echo(f"  {k['path']:<{kw}}  {str(tuple(k['shape'])):<18} {k['dtype']:<8} {k['role'] or 'NO RULE'}")
    if info["problems"]:
        click.echo("\nproblems:")
        for p in info["problems"]:
            click.echo(f"  - {p}")
