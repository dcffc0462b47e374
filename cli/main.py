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
def main() -> None:
    """mirrorgen: mirrored twins of robot demonstration datasets.

    Exit codes: 0 success, 1 error in the data or the run, 2 usage error,
    3 validation below the requested success rate.
    """


main.add_command(inspect_command)
main.add_command(merge_command)
main.add_command(mirror_command)
main.add_command(preview_command)
main.add_command(record_command)
main.add_command(validate_command)
