"""The optional dependencies, by what they serve (pyproject.toml's extras): `pip install -e .`
installs what the world, the learner and the shared evaluation need; the rest comes with an
extra. A module that needs one and misses it stops with one line that says which to install."""

from __future__ import annotations

import importlib
import sys
from types import ModuleType

EXTRAS = {  # module -> (the package that provides it, the extra that installs it)
    "torch": ("torch", "detector"),
    "onnxruntime": ("onnxruntime", "detector"),
    "cv2": ("opencv-python-headless", "detector"),
    "dv_processing": ("dv-processing", "recordings"),
    "onnx": ("onnx", "interop"),
    "gymnasium": ("gymnasium", "interop"),
    "mcap_protobuf": ("mcap-protobuf-support", "interop"),
    "foxglove_schemas_protobuf": ("foxglove-schemas-protobuf", "interop"),
}


def missing(error: ImportError, user: str) -> BaseException:
    """What to raise for `error` in `user` (a module's name): SystemExit with one line naming the
    extra to install where an extra provides the missing module, else the error itself."""
    name = (error.name or "").split(".")[0]
    if name not in EXTRAS:
        return error
    package, extra = EXTRAS[name]
    if user == "__main__":  # python -m that.module: its own name
        user = getattr(sys.modules["__main__"].__spec__, "name", user)
    return SystemExit(f"{user} needs {package}, which is not installed: pip install -e \".[{extra}]\"")


def load(module: str, user: str) -> ModuleType:
    """`module` imported, for a lazy import inside a function; `missing`'s one line if absent."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise missing(e, user) from None
