"""Scenario specs resolved into maps, the one place that knows every way to name them.

A spec is a built-in name (`paper`), a scenario JSON path, `procedural:SEED` (one generated map,
`jaxnav.procedural`), or a pool of generated maps: `procedural` (the 64 training maps, seeds
0-63), `heldout` (seeds 1000000-1000099, never trained on) or `procedural:LOW-HIGH`.
"""

from __future__ import annotations

import pathlib

from jaxnav.procedural import generate
from jaxnav.scenario import Scenario, ScenarioError, read_scenario

POOLS = {"procedural": (0, 64), "heldout": (1_000_000, 1_000_100)}  # seed ranges [low, high) of map pools


def pool_seeds(spec) -> range | None:
    """The generator seeds of a pool spec, or None for any other spec (one map). Parses only: no
    map is generated."""
    if not isinstance(spec, str):
        return None
    if spec in POOLS:
        return range(*POOLS[spec])
    if spec.startswith("procedural:") and "-" in spec:
        parts = spec.split(":", 1)[1].split("-")
        if len(parts) != 2 or not all(x.isdigit() for x in parts) or int(parts[0]) >= int(parts[1]):
            raise ScenarioError(f"{spec}: expected procedural:LOW-HIGH with integer seeds, LOW < HIGH")
        return range(int(parts[0]), int(parts[1]))
    return None


def load_scenario(spec: str | pathlib.Path) -> Scenario:
    """One map: a built-in name, `procedural:SEED` or a scenario JSON file.

    Raises:
      ScenarioError: a bad spec or file, named in the message (a pool is not one map).
    """
    if pool_seeds(spec) is not None:
        raise ScenarioError(f"{spec}: a pool of maps, not one map")
    if isinstance(spec, str) and spec.startswith("procedural:"):
        seed = spec.split(":", 1)[1]
        if not seed.isdigit():
            raise ScenarioError(f"{spec}: expected procedural:SEED with a non-negative integer seed")
        return generate(int(seed))
    return read_scenario(spec)


def resolve(spec: str | pathlib.Path | Scenario) -> tuple[tuple[Scenario, ...], bool]:
    """The maps of any spec (a `Scenario` stands for itself), and whether they are a pool."""
    if isinstance(spec, Scenario):
        return (spec,), False
    seeds = pool_seeds(spec)
    if seeds is not None:
        return tuple(generate(seed) for seed in seeds), True
    return (load_scenario(spec),), False


def file_crowd(spec) -> int | None:
    """How many others a scenario JSON file `spec` walks (its "crowd", 0 where it has none); None
    for any other spec. The commands' rule: a file's crowd unless --crowd is given.

    Raises:
      ScenarioError: a bad file, named.
    """
    if isinstance(spec, (str, pathlib.Path)) and str(spec).endswith(".json"):
        return read_scenario(spec).crowd
    return None
