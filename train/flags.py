"""Command-line flags from a frozen config dataclass: every field a flag of the same name."""

from __future__ import annotations

import argparse
import dataclasses


def parse(cls, argv, prog: str, description: str):
    """An instance of `cls` from `argv`: `--field-name VALUE`, typed by the field's default
    (booleans as --x / --no-x, tuples as one or more values). A value the dataclass rejects
    (its __post_init__ raises ValueError) exits with that message, which names the field."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    for field in dataclasses.fields(cls):
        flag = "--" + field.name.replace("_", "-")
        default = field.default
        if isinstance(default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default)
        elif isinstance(default, tuple):
            parser.add_argument(flag, type=type(default[0]), nargs="+", default=list(default))
        else:
            parser.add_argument(flag, type=type(default), default=default)
    args = vars(parser.parse_args(argv))
    for field in dataclasses.fields(cls):
        if isinstance(field.default, tuple):
            args[field.name] = tuple(args[field.name])
    try:
        return cls(**args)
    except ValueError as e:
        parser.error(str(e))
