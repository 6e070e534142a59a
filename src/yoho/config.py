"""TOML configuration for the command line: one section per command, one key per option.

    [register]
    method = "yoho-c"
    voxel_size = "auto"
    refine = "icp"

    [benchmark]
    keypoints = 2500

Keys are the options' long names (``--voxel-size`` -> ``voxel_size`` or ``voxel-size``). The
file sets the defaults; options given on the command line override it. ``yoho dump-config``
prints the effective configuration of every command in this format.
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

from yoho.errors import InputError

SKIP = {"help", "handler", "command", "config", "version"}


def options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    """The configurable options of one sub-command parser, by destination name."""
    return {a.dest: a for a in parser._actions if a.dest not in SKIP and a.option_strings}


def load(path: str | Path, commands: dict[str, argparse.ArgumentParser]) -> dict[str, dict]:
    """Read ``path`` and check every section and key against ``commands`` (name -> parser)."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: config file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid TOML ({exc})") from None
    out: dict[str, dict] = {}
    for section, values in data.items():
        if section not in commands or not isinstance(values, dict):
            raise InputError(f"{p}: unknown section [{section}]; sections are the commands: "
                             f"{', '.join(sorted(commands))}")
        known = options(commands[section])
        out[section] = {}
        for key, value in values.items():
            dest = key.replace("-", "_")
            if dest not in known:
                raise InputError(f"{p}: [{section}] has no option '{key}'; known: {', '.join(sorted(known))}")
            action = known[dest]
            if action.type is not None and isinstance(value, (str, int, float)) and not isinstance(value, bool):
                try:
                    value = action.type(str(value))
                except (argparse.ArgumentTypeError, ValueError) as exc:
                    raise InputError(f"{p}: [{section}] {key} = {value!r}: {exc}") from None
            if action.choices is not None and value not in action.choices:
                raise InputError(f"{p}: [{section}] {key} = {value!r}; choose from {list(action.choices)}")
            out[section][dest] = value
    return out


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))


def dump(commands: dict[str, argparse.ArgumentParser]) -> str:
    """The effective defaults of every command as TOML (options without a default commented out)."""
    lines = ["# yoho configuration: the effective defaults (file values included); the command line overrides them"]
    for name, parser in sorted(commands.items()):
        opts = options(parser)
        if not opts:
            continue
        lines.append(f"\n[{name}]")
        for dest, action in sorted(opts.items()):
            value = parser.get_default(dest)
            lines.append(f"# {dest}: no default" if value is None else f"{dest} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"
