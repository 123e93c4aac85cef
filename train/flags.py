"""Config dataclasses on the command line (every field a flag of the same name) and the checks
that their __post_init__ methods share."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import textwrap


def field_docs(cls) -> dict[str, str]:
    """Each field's docstring (the string literal below its line in the class body), by name."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for field, doc in zip(body, body[1:]):
        if (isinstance(field, ast.AnnAssign) and isinstance(field.target, ast.Name) and isinstance(doc, ast.Expr)
                and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str)):
            docs[field.target.id] = " ".join(doc.value.value.split())
    return docs


def parse(cls, argv, prog: str, description: str):
    """An instance of `cls` from `argv`: `--field-name VALUE`, typed by the field's default
    (booleans as --x / --no-x, tuples as one or more values), with the field's docstring and
    default as its help. A value the dataclass rejects (its __post_init__ raises ValueError)
    exits with that message, which names the field."""
    parser = argparse.ArgumentParser(prog=prog, description=description,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    docs = field_docs(cls)
    for field in dataclasses.fields(cls):
        flag = "--" + field.name.replace("_", "-")
        default, doc = field.default, docs.get(field.name, "").replace("%", "%%")  # argparse formats help
        if isinstance(default, bool):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=default, help=doc)
        elif isinstance(default, tuple):
            parser.add_argument(flag, type=type(default[0]), nargs="+", default=list(default), help=doc,
                                metavar=field.name.upper())
        else:
            parser.add_argument(flag, type=type(default), default=default, help=doc)
    args = vars(parser.parse_args(argv))
    for field in dataclasses.fields(cls):
        if isinstance(field.default, tuple):
            args[field.name] = tuple(args[field.name])
    try:
        return cls(**args)
    except ValueError as e:
        parser.error(str(e))


def require(name: str, value, ok: bool, expected: str) -> None:
    """Raises ValueError('name: expected ..., got value') unless ok: a config's field check."""
    if not ok:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")


def integer(name: str, value, minimum: int) -> None:
    """An int (not a bool) of at least `minimum` (1: positive, 0: non-negative)."""
    kind = {1: "a positive integer", 0: "a non-negative integer"}.get(minimum, f"an integer >= {minimum}")
    require(name, value, isinstance(value, int) and not isinstance(value, bool) and value >= minimum, kind)


def finite(x) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
