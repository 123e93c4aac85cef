"""The README's Python snippets run, in order, and print what the README says they print."""

import contextlib
import io
import pathlib
import re

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def blocks():
    """(code, expected output or None) for each ```python block; output is the ```text after it."""
    text = README.read_text()
    pattern = re.compile(r"```python\n(.*?)```\n(?:\s*```text\n(.*?)```)?", re.S)
    return [(m.group(1), m.group(2)) for m in pattern.finditer(text)]


def test_readme_snippets_run_and_print_what_it_shows():
    found = blocks()
    assert len(found) >= 2
    namespace: dict = {}
    for code, expected in found:
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(code, str(README), "exec"), namespace)
        if expected is not None:
            assert out.getvalue().strip() == expected.strip(), code
