"""The architecture as the folders show it: torch only in `detector` and `eval`, no import from
`detector` into `train`, and no import cycle between modules, lazy imports (inside functions)
included. Read from the sources' import lines."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("jaxnav", "train", "detector", "eval")
IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+([\w.]+)[ \t]+import[ \t]+\(?([\w, \t]+)|import[ \t]+([\w.]+))", re.M)


def sources() -> dict[str, pathlib.Path]:
    out = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            out[".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = path
    return out


def imports(path: pathlib.Path, modules) -> set[str]:
    """The modules `path` imports: `from a import b` is a.b where that is a module, else a."""
    found = set()
    for base, names, plain in IMPORT.findall(path.read_text()):
        if not base:
            found.add(plain)
            continue
        for name in (n.split()[0] for n in names.split(",") if n.strip()):
            found.add(f"{base}.{name}" if f"{base}.{name}" in modules else base)
    return found


def graph() -> dict[str, set[str]]:
    modules = sources()
    return {name: imports(path, modules) for name, path in modules.items()}


def test_the_reader_sees_lazy_and_aliased_imports(tmp_path):
    path = tmp_path / "m.py"
    path.write_text("from jaxnav import world as worlds, lidar\n\ndef f():\n    import torch\n"
                    "    from detector.detector import Detector\n")
    assert imports(path, {"jaxnav.world", "jaxnav.lidar"}) == {"jaxnav.world", "jaxnav.lidar", "torch",
                                                               "detector.detector"}


def test_torch_only_in_detector_and_eval_and_nothing_from_detector_in_train():
    for name, found in graph().items():
        top = name.split(".")[0]
        if top in ("jaxnav", "train"):
            assert not any(m.split(".")[0] == "torch" for m in found), name
            assert not any(m.split(".")[0] in ("detector", "eval") for m in found), name
        if top == "detector":
            assert not any(m.split(".")[0] in ("train", "eval") for m in found), name


def cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of `edges` (module -> modules it imports), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(edges[node] - {node}):
            if state.get(nxt) == 1:
                return path + [node, nxt]
            if nxt not in state and (found := visit(nxt, path + [node])):
                return found
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (found := visit(node, [])):
            return found
    return None


def test_cycle_finds_a_lazy_cycle_and_passes_a_tree():
    assert cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle():
    found = graph()
    edges = {name: {m for m in targets if m in found} for name, targets in found.items()}
    assert cycle(edges) is None, " -> ".join(cycle(edges))
