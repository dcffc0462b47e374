"""The `mirrorgen` command group: each command is a small module in this package."""
from __future__ import annotations

import click

from mirrorgen import __version__
from mirrorgen.cli.inspect_cmd import inspect_command
from mirrorgen.cli.merge_cmd import merge_command
from mirrorgen.cli.mirror_cmd import mirror_command
from mirrorgen.cli.preview_cmd import preview_command
from mirrorgen.cli.record_cmd import record_command
from mirrorgen.cli.validate_cmd import validate_command


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "-V", "--version", prog_name="mirrorgen")
@click.option("--config", "config_file", type=click.Path(dir_okay=False), metavar="FILE",
              help="Settings file (TOML) [default: ./mirrorgen.toml if present; env MIRRORGEN_CONFIG].")
@click.option("--no-config", is_flag=True, help="Ignore ./mirrorgen.toml and MIRRORGEN_CONFIG.")
@click.pass_context
def main(ctx: click.Context, config_file: str | None, no_config: bool) -> None:
    """mirrorgen: mirrored twins of robot demonstration datasets.

    Settings can live in mirrorgen.toml ([mirror], [validate], ... tables of option
    names); options given on the command line override it.

    Exit codes: 0 success, 1 error in the data or the run, 2 usage error,
    3 validation below the requested success rate.
    """
    from mirrorgen.cli.common import apply_config

    apply_config(ctx, config_file, no_config)


main.add_command(inspect_command)
main.add_command(merge_command)
main.add_command(mirror_command)
main.add_command(preview_command)
main.add_command(record_command)
main.add_command(validate_command)
