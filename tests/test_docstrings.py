"""The stable surface documents itself in numpydoc form: every parameter of the signature
under Parameters, and Returns / Raises sections (a class documents its constructor)."""

from __future__ import annotations

import importlib
import inspect
import re

import pytest

SURFACE = [
    "firmware_py.controller.Controller", "firmware_py.controller.Controller.tick",
    "firmware_py.controller.Controller.step", "firmware_py.controller.Controller.reset",
    "hil.wire.codec.FrameCodec", "hil.wire.codec.FrameCodec.encode", "hil.wire.codec.FrameCodec.decode",
    "hil.transport.base.Transport.send", "hil.transport.base.Transport.recv", "hil.transport.base.Transport.close",
    "plant_sim.plant.ScalarPlant", "plant_sim.plant.ScalarPlant.step", "plant_sim.plant.ScalarPlant.advance",
    "plant_sim.batch.simulate_batch", "plant_sim.params.load_params", "tools.discrepancy.analyse",
]


def resolve(path: str):
    parts = path.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)
        return obj
    raise ImportError(path)


def sections(doc: str) -> dict[str, str]:
    out, name, lines = {}, None, doc.splitlines()
    for i, line in enumerate(lines):
        if i + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[i + 1].strip()) and line.strip():
            name = line.strip()
            out[name] = ""
        elif name is not None and not re.fullmatch(r"-{3,}", line.strip()):
            out[name] += line + "\n"
    return out


def documented_names(block: str) -> set[str]:
    names = set()
    for line in block.splitlines():
        m = re.match(r"^(\w[\w, ]*?)\s*:", line)   # an entry starts the line; its text is indented
        if m:
            names |= {n.strip() for n in m.group(1).split(",")}
    return names


@pytest.mark.parametrize("path", SURFACE)
def test_numpydoc_sections_cover_the_signature(path):
    obj = resolve(path)
    doc = inspect.cleandoc(obj.__doc__ or "")
    secs = sections(doc)
    target = obj.__init__ if inspect.isclass(obj) else obj
    params = [p for p in inspect.signature(target).parameters if p not in ("self", "cls")]
    if params:
        assert "Parameters" in secs, f"{path}: no Parameters section"
        missing = set(params) - documented_names(secs["Parameters"])
        assert not missing, f"{path}: parameters not documented: {sorted(missing)}"
        extra = documented_names(secs["Parameters"]) - set(params)
        assert not extra, f"{path}: documented parameters the signature lacks: {sorted(extra)}"
    if not inspect.isclass(obj):
        assert "Returns" in secs, f"{path}: no Returns section"
    assert "Raises" in secs or path.endswith((".close", ".reset")), f"{path}: no Raises section"
