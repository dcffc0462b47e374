"""The `mirrorgen` command group: each command is a small module in this package, imported
only when it runs (or when ``--help`` lists them), so a command's start-up pays for its own
imports and options alone."""
from __future__ import annotations

import atexit
import gc
import importlib

import click

from mirrorgen import __version__
from mirrorgen.threads import single_blas_thread_defaults

# command name -> "module:attribute" of its click command
COMMANDS = {
    "inspect": "mirrorgen.cli.inspect_cmd:inspect_command",
    "merge": "mirrorgen.cli.merge_cmd:merge_command",
    "mirror": "mirrorgen.cli.mirror_cmd:mirror_command",
    "preview": "mirrorgen.cli.preview_cmd:preview_command",
    "record": "mirrorgen.cli.record_cmd:record_command",
    "validate": "mirrorgen.cli.validate_cmd:validate_command",
}


class LazyGroup(click.Group):
    """A group whose commands are imported by name on first use (click's documented pattern
    for lazily loaded subcommands)."""

    def __init__(self, *args, lazy_commands: dict[str, str], **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy_commands = lazy_commands

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy_commands})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands and cmd_name in self.lazy_commands:
            module, attr = self.lazy_commands[cmd_name].split(":")
            self.add_command(getattr(importlib.import_module(module), attr), cmd_name)
        return super().get_command(ctx, cmd_name)


@click.group(cls=LazyGroup, lazy_commands=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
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


def run() -> None:
    """The console script (and ``python -m mirrorgen``): :func:`main` in a process that ends
    when it returns. At exit the objects still alive are frozen out of the cyclic garbage
    collector (``gc.freeze``), so the interpreter's final collection does not walk the
    hundreds of thousands of objects numpy, h5py and mujoco bring (about 35 ms of a small
    command's 0.4 s here). Nothing is left to collect that matters by then: every file the
    command wrote is closed, and HDF5 closes any other open handle in its own exit hook.
    BLAS runs on one thread unless the environment says otherwise (:mod:`mirrorgen.threads`)."""
    single_blas_thread_defaults()  # before any command loads numpy (mirrorgen.threads)
    atexit.register(gc.freeze)
    main()
