"""``mirrorgen.toml``: settings a project keeps in its repository (CI pipelines, shared rules).

Where it comes from, first match wins: ``mirrorgen --config FILE``, the ``MIRRORGEN_CONFIG``
environment variable, ``./mirrorgen.toml`` in the current directory; ``mirrorgen --no-config``
ignores all of them. Layout: top-level keys apply to every command that has the option, a
``[command]`` table to that command only (and wins over the top level)::

    workers = 2                       # mirror and validate --replay
    [mirror]
    camera = "agentview"
    rule = { "obs/my_key" = "world_point" }   # or rule = ["obs/my_key=world_point"]
    drop = ["obs/depth"]
    [validate]
    min_success_rate = 0.9

Keys are the commands' long option names with ``_`` or ``-`` (``min_success_rate``,
``image-codec``); ``inspect`` also takes ``[mirror]``'s plane, camera, rule and drop
settings, so it shows what ``mirror`` would do. Values become click's ``default_map``, so a
flag on the command line always wins over the file. Everything is checked when the file is read: an unknown table or key, or
a value of the wrong type, is a one-line usage error naming the file and the key (exit 2).
Relative paths in the file are relative to the file's directory.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click

from mirrorgen.errors import UsageError

try:  # the standard library's TOML reader (Python 3.11+); tomli is the same code for 3.10
    import tomllib
except ImportError:  # pragma: no cover - Python 3.10
    try:
        import tomli as tomllib
    except ImportError:
        tomllib = None

CONFIG_NAME = "mirrorgen.toml"
ENV_VAR = "MIRRORGEN_CONFIG"

#: options that only make sense on the command line (or that the group itself handles)
_NOT_CONFIGURABLE = {"help", "version"}

#: `inspect` shows what `mirror` would do, so it takes the [mirror] table's mirror settings
#: (unless [inspect] sets them itself)
INHERITED = {"inspect": ("mirror", ("rules", "drop", "camera", "normal", "point", "object_layout", "centre",
                                    "recentre", "arm"))}


@dataclass
class Config:
    """A read and checked configuration: where it came from and click's ``default_map``."""

    path: Path | None = None
    source: str = "none"          # "--config", "MIRRORGEN_CONFIG", "./mirrorgen.toml", "none", "--no-config"
    default_map: dict[str, dict[str, Any]] = field(default_factory=dict)

    def describe(self) -> str:
        if self.path is None:
            return {"--no-config": "config: none (--no-config)"}.get(
                self.source, f"config: none (no ./{CONFIG_NAME}, no --config, {ENV_VAR} unset)")
        return f"config: {self.path} (from {self.source})"


def find_config(explicit: str | None, *, no_config: bool = False, cwd: str | Path | None = None,
                environ: dict[str, str] | None = None) -> tuple[Path | None, str]:
    """The config file to use and how it was found (``explicit`` is ``--config``)."""
    environ = os.environ if environ is None else environ
    if no_config:
        return None, "--no-config"
    if explicit:
        return Path(explicit), "--config"
    if environ.get(ENV_VAR):
        return Path(environ[ENV_VAR]), ENV_VAR
    candidate = Path(cwd or os.getcwd()) / CONFIG_NAME
    if candidate.is_file():
        return candidate, f"./{CONFIG_NAME}"
    return None, "none"


def read_toml(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise UsageError("no such config file", file=str(path))
    if path.is_dir():
        raise UsageError("is a directory, expected a TOML config file", file=str(path))
    if tomllib is None:
        raise UsageError("reading a config file needs Python 3.11+ (tomllib) or the tomli package",
                         file=str(path), hint="pip install tomli, or run with --no-config")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"not valid TOML ({exc})", file=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read the config file ({exc})", file=str(path)) from None


def _option_names(cmd: click.Command) -> dict[str, click.Option]:
    """Config key -> option: each long option name (``--min-success-rate`` ->
    ``min_success_rate``) and the parameter's own name (``rules`` for ``--rule``)."""
    names: dict[str, click.Option] = {}
    for p in cmd.params:
        if not isinstance(p, click.Option) or p.name in _NOT_CONFIGURABLE or p.hidden:
            continue
        for opt in p.opts + p.secondary_opts:
            if opt.startswith("--"):
                names[opt[2:].replace("-", "_")] = p
        names[p.name] = p
    return names


def _fail(path: Path, where: str, message: str) -> UsageError:
    return UsageError(f"{where}: {message}", file=str(path))


def _convert(path: Path, where: str, param: click.Option, value: Any, ctx: click.Context) -> Any:
    """A TOML value as the option's default, checked like the command line would check it."""
    if param.count:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise _fail(path, where, f"expected a count (0, 1, 2), got {value!r}")
        return value
    if param.is_flag and not param.multiple:
        if not isinstance(value, bool):
            raise _fail(path, where, f"expected true or false, got {value!r}")
        return value
    if param.multiple:
        if isinstance(value, dict):  # rule = { "obs/x" = "world_point" }  ->  ["obs/x=world_point"]
            items = [f"{k}={v}" for k, v in value.items()]
        elif isinstance(value, (str, int, float)) and not isinstance(value, bool):
            items = [value]
        elif isinstance(value, list):
            items = value
        else:
            raise _fail(path, where, f"expected a list, got {type(value).__name__}")
        out = []
        for i, item in enumerate(items):
            if isinstance(item, (dict, list)) or isinstance(item, bool):
                raise _fail(path, f"{where}[{i}]", f"expected a string or number, got {item!r}")
            out.append(_scalar(path, f"{where}[{i}]", param, item, ctx))
        return tuple(out)
    if isinstance(value, (dict, list)):
        raise _fail(path, where, f"expected a single value, got {type(value).__name__}")
    return _scalar(path, where, param, value, ctx)


def _scalar(path: Path, where: str, param: click.Option, value: Any, ctx: click.Context) -> Any:
    if isinstance(param.type, click.Path) and isinstance(value, str) and value and not os.path.isabs(value):
        value = str(path.parent / value)  # relative to the config file, not to wherever the tool runs
    if isinstance(param.type, (click.types.IntParamType, click.types.FloatParamType)) and isinstance(value, bool):
        raise _fail(path, where, f"expected a number, got {value!r}")
    if isinstance(param.type, click.types.StringParamType) and not isinstance(value, str):
        raise _fail(path, where, f"expected a string, got {value!r}")
    try:
        converted = param.type.convert(value, param, ctx)
    except click.BadParameter as exc:
        raise _fail(path, where, exc.format_message()) from None
    return str(converted) if isinstance(param.type, click.Path) else converted


def build_default_map(data: dict[str, Any], path: Path, group: click.Group) -> dict[str, dict[str, Any]]:
    """Check ``data`` (the parsed TOML) against ``group``'s commands; return the default_map."""
    ctx = click.Context(group, info_name="mirrorgen")
    # every command, loaded (the group loads them lazily): a table or key is checked against all
    commands = {name: group.get_command(ctx, name) for name in group.list_commands(ctx)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict) and k in commands}
    shared = {k: v for k, v in data.items() if k not in tables}
    out: dict[str, dict[str, Any]] = {name: {} for name in commands}
    for key, value in shared.items():
        key = key.replace("-", "_")
        users = [name for name, cmd in commands.items() if key in _option_names(cmd)]
        if not users:
            if isinstance(value, dict):
                raise _fail(path, f"[{key}]", f"unknown table (commands: {', '.join(sorted(commands))})")
            raise _fail(path, key, "unknown key: no command has this option")
        for name in users:
            param = _option_names(commands[name])[key]
            out[name][param.name] = _convert(path, key, param, value, ctx)
    for name, table in tables.items():
        options = _option_names(commands[name])
        for key, value in table.items():
            key = key.replace("-", "_")
            if key not in options:
                known = sorted({o[2:].replace("-", "_") for p in set(options.values()) for o in p.opts
                                if o.startswith("--")})
                raise _fail(path, f"[{name}] {key}", f"unknown key (options of {name}: {', '.join(known)})")
            param = options[key]
            out[name][param.name] = _convert(path, f"[{name}] {key}", param, value, ctx)
    for name, (parent, params) in INHERITED.items():
        own = tables.get(name, {})
        own_params = {_option_names(commands[name])[k.replace("-", "_")].name for k in own}
        for p in params:
            if name in commands and p in out.get(parent, {}) and p not in own_params:
                out[name][p] = out[parent][p]
    return {name: m for name, m in out.items() if m}


def load_config(group: click.Group, explicit: str | None = None, *, no_config: bool = False,
                cwd: str | Path | None = None, environ: dict[str, str] | None = None) -> Config:
    path, source = find_config(explicit, no_config=no_config, cwd=cwd, environ=environ)
    if path is None:
        return Config(None, source, {})
    data = read_toml(path)
    return Config(path, source, build_default_map(data, path, group))
