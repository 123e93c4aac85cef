"""The Python snippets of the README and of every docs page run, in order, page by page, and print
what the page shows, figure by figure: the words exactly, each number within 5 % (or 0.01
absolute, for numbers near 0), since float results and episode counts move a little with the
XLA version and the machine."""

import contextlib
import io
import math
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
NUMBER = re.compile(r"[-+]?\d+(?:,\d{3})*(?:\.\d+)?(?:e[-+]?\d+)?")
RTOL, ATOL = 0.05, 0.01


def blocks(page: pathlib.Path):
    """(code, expected output or None) for each ```python block; output is the ```text after it."""
    text = page.read_text()
    pattern = re.compile(r"```python\n(.*?)```\n(?:\s*```text\n(.*?)```)?", re.S)
    return [(m.group(1), m.group(2)) for m in pattern.finditer(text)]


def split(text: str) -> tuple[list[str], list[float]]:
    """The words between the numbers (white space folded), and the numbers."""
    words = [" ".join(part.split()) for part in NUMBER.split(text)]
    return words, [float(n.replace(",", "")) for n in NUMBER.findall(text)]


def agree(expected: str, got: str) -> None:
    words, numbers = split(expected)
    got_words, got_numbers = split(got)
    assert got_words == words, f"printed\n{got}\nexpected\n{expected}"
    for want, have in zip(numbers, got_numbers):
        assert math.isclose(have, want, rel_tol=RTOL, abs_tol=ATOL), f"{have} where the README shows {want}:\n{got}"


def test_agree_compares_words_exactly_and_numbers_within_the_tolerance():
    agree("x_box = 183.308\n  PATH_END: 331 episodes", "x_box = 183.9  \n PATH_END: 340 episodes")
    with pytest.raises(AssertionError):
        agree("PATH_END: 331 episodes", "LOST: 331 episodes")
    with pytest.raises(AssertionError):
        agree("d_ped = 1.292", "d_ped = 1.400")
    with pytest.raises(AssertionError):
        agree("(1200, 256, 6)", "(1200, 256)")


def test_the_readme_is_a_newcomers_ten_minutes():
    assert len((ROOT / "README.md").read_text()) < 15_000
    assert len(blocks(ROOT / "README.md")) >= 3


def test_every_page_links_back_and_every_link_resolves():
    link = re.compile(r"\]\(([^)#]+)\)")
    for page in PAGES:
        text = page.read_text()
        if page.name != "README.md":
            assert "](../README.md)" in text, page.name
        for target in link.findall(text):
            if not target.startswith("http"):
                assert (page.parent / target).exists(), f"{page.name}: {target}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_snippets_run_and_print_what_the_page_shows(page):
    namespace: dict = {}
    for code, expected in blocks(page):
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(code, str(page), "exec"), namespace)
        if expected is not None:
            agree(expected, out.getvalue())
