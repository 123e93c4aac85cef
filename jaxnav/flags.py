"""Config dataclasses on the command line, the one way every `python -m` command reads its flags:
each field a flag of the same name (`--field-name`), typed by its annotation, with the field's
docstring and default as its help; a value the dataclass rejects (its __post_init__ raises
ValueError naming the field) ends the command with that message before any work. Also the
checks those __post_init__ methods share."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import io
import json
import math
import os
import pathlib
import tokenize
import types
import typing


def _literal(token: str) -> str:
    """The text of a plain (unprefixed) string literal token."""
    quote = token[:3] if token[:3] in ('"""', "'''") else token[0]
    return token[len(quote):-len(quote)]


def field_docs(cls) -> dict[str, str]:
    """Each field's docstring (the string literal on the line below the field in the class body),
    by name. Read from the source's tokens (not `ast`: CPython 3.11.7's parser can fail deep in a
    test run with 'AST constructor recursion depth mismatch')."""
    with open(inspect.getsourcefile(cls), encoding="utf-8") as f:
        tokens = list(tokenize.generate_tokens(io.StringIO(f.read()).readline))
    lines, line, depth, start = [], [], 0, 0  # logical lines as (depth where they start, tokens)
    for tok in tokens:
        if tok.type == tokenize.INDENT:
            depth += 1
        elif tok.type == tokenize.DEDENT:
            depth -= 1
        elif tok.type == tokenize.NEWLINE:
            lines.append((start, line))
            line = []
        elif tok.type not in (tokenize.NL, tokenize.COMMENT):
            if not line:
                start = depth
            line.append(tok)
    docs, inside = {}, None
    for i, (d, toks) in enumerate(lines):
        words = [t.string for t in toks]
        if inside is None:
            if words[:2] == ["class", cls.__name__]:
                inside = d + 1
            continue
        if d < inside:
            break
        if d == inside and len(toks) >= 2 and toks[0].type == tokenize.NAME and words[1] == ":" and i + 1 < len(lines):
            nd, nxt = lines[i + 1]
            if nd == inside and len(nxt) == 1 and nxt[0].type == tokenize.STRING:
                docs[words[0]] = " ".join(_literal(nxt[0].string).split())
    return docs


def _argument_type(hint):
    """(element type, is a tuple) of a field's annotation: `int`, `str | None`, `tuple[str, ...]`."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return _argument_type(args[0])
    if typing.get_origin(hint) is tuple:
        return args[0], True
    return hint, False


def parse(cls, argv, prog: str, description: str, positional: tuple[str, ...] = ()):
    """An instance of `cls` from `argv`: `--field-name VALUE`, typed by the field's annotation
    (booleans as --x / --no-x, tuples as one or more values; a field in `positional` is given
    without its flag), with the field's docstring and default as its help. A value the
    dataclass rejects exits with its message, which names the field."""
    parser = argparse.ArgumentParser(prog=prog, description=description,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    docs, hints = field_docs(cls), typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        default, doc = field.default, docs.get(field.name, "").replace("%", "%%")  # argparse formats help
        kind, many = _argument_type(hints[field.name])
        names = [field.name] if field.name in positional else ["--" + field.name.replace("_", "-")]
        options = {"default": default, "help": doc}
        if field.name in positional:
            options["nargs"] = "+" if many else ("?" if default is not dataclasses.MISSING else None)
            if default is dataclasses.MISSING:
                del options["default"]
        if kind is bool:
            parser.add_argument(*names, action=argparse.BooleanOptionalAction, **options)
            continue
        if many:
            options.update(nargs=options.get("nargs", "+"), metavar=field.name.upper(),
                           default=list(default) if isinstance(default, tuple) else default)
        if default is dataclasses.MISSING and field.name not in positional:
            options.update(required=True)
            del options["default"]
        parser.add_argument(*names, type=kind, **options)
    args = vars(parser.parse_args(argv))
    for field in dataclasses.fields(cls):
        if isinstance(args[field.name], list):
            args[field.name] = tuple(args[field.name])
    try:
        return cls(**args)
    except ValueError as e:
        parser.error(str(e))


def require(name: str, value, ok: bool, expected: str) -> None:
    """Raises ValueError('name: expected ..., got value') unless ok: a config's field check."""
    if not ok:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")


def items(text: str) -> tuple[str, ...]:
    """The comma-separated items of `text`, stripped, empty ones dropped."""
    return tuple(x.strip() for x in text.split(",") if x.strip())


def choices(name: str, text: str, allowed) -> None:
    """ValueError naming `name` unless `text` lists distinct items of `allowed`, comma-separated."""
    got = items(text)
    require(name, text, bool(got) and all(x in allowed for x in got), f"a comma-separated list of {', '.join(allowed)}")
    distinct(name, text, got)


def distinct(name: str, text: str, got) -> None:
    """ValueError naming `name` and the first item `got` lists twice."""
    twice = [x for i, x in enumerate(got) if x in got[:i]]
    require(name, text, not twice, f"each item once ({twice[0]!r} is repeated)" if twice else "")


def integer(name: str, value, minimum: int) -> None:
    """An int (not a bool) of at least `minimum` (1: positive, 0: non-negative)."""
    kind = {1: "a positive integer", 0: "a non-negative integer"}.get(minimum, f"an integer >= {minimum}")
    require(name, value, isinstance(value, int) and not isinstance(value, bool) and value >= minimum, kind)


def widths(name: str, value) -> None:
    """A network's hidden layer widths: a non-empty tuple of positive ints (not bools)."""
    require(name, value, isinstance(value, tuple) and bool(value) and all(
        isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in value), "one or more positive layer widths")


def finite(x) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _first_existing(path: pathlib.Path) -> pathlib.Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _can_create(name: str, path: pathlib.Path) -> None:
    """ValueError unless `path` (missing) can be made: its nearest existing ancestor is a writable directory."""
    base = _first_existing(path.parent if path.parent != path else path)
    require(name, str(path), base.is_dir(), f"a path under a directory, not under the file {base}")
    require(name, str(path), os.access(base, os.W_OK | os.X_OK), f"a path where files can be written ({base} is not writable)")


def with_defaults(cls, saved: dict) -> dict:
    """`saved` (a config of `cls` as JSON, from an earlier run) with every field it does not name
    at its default: a run saved before a field existed ran with that default."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    return {**json.loads(json.dumps(defaults)), **saved}


def output_dir(name: str, path: str, run_files: tuple[str, ...] = (), overwrite: bool = True) -> None:
    """Checks, before any work, that `path` can be a command's output directory: a directory or
    a path that can be made one, writable; with `run_files` (files that mark a finished run),
    one that holds a run only where `overwrite` says so. ValueError names the field."""
    p = pathlib.Path(path)
    if p.exists():
        require(name, path, p.is_dir(), "a directory, not a file")
        require(name, path, os.access(p, os.W_OK | os.X_OK), "a writable directory")
        held = [f for f in run_files if (p / f).exists()]
        if held and not overwrite:
            require(name, path, False, f"a directory without a run (it holds {held[0]}; pass --overwrite to replace "
                                       f"it, or choose another)")
    else:
        _can_create(name, p)


def output_file(name: str, path: str, suffixes: tuple[str, ...] = (), overwrite: bool = True) -> None:
    """Checks, before any work, that `path` can be written as a file (with one of `suffixes`, if
    given); an existing one only where `overwrite` says so. ValueError names the field."""
    p = pathlib.Path(path)
    if suffixes:
        require(name, path, p.suffix.lower() in suffixes, f"a file name ending in {' or '.join(suffixes)}")
    require(name, path, not p.is_dir(), "a file name, not a directory")
    if p.exists():
        require(name, path, os.access(p, os.W_OK), "a writable file")
        require(name, path, overwrite, "a new file (it exists; pass --overwrite to replace it)")
    else:
        _can_create(name, p)


def not_npz(path) -> str:
    """Why `path` is not a NumPy .npz archive ('' when it begins as one): NumPy would call any
    other file, a text file too, pickled data it refuses to load."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        return f"cannot be read ({e.strerror})"
    return "" if head == b"PK\x03\x04" else "not a NumPy .npz archive (it does not begin as a zip file)"
