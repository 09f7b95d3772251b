"""Stage boundaries: which simcapture package may import which (every import, also inside functions).

DESIGN.md's stages depend one way: ``optics`` is pure numpy and imports no later stage; ``psf`` may use
``optics``, ``camera`` and ``display`` but not ``render`` (``render`` uses ``psf.fast``, so the reverse
would tie the two); no stage takes another package's private (``_name``) function.
"""

import ast
from pathlib import Path

import pytest

import simcapture

ROOT = Path(simcapture.__file__).parent


def _imports(package: str):
    """``(file, line, module, names)`` of every ``simcapture`` import in ``simcapture/<package>``."""
    out = []
    for path in sorted((ROOT / package).rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level:  # relative: resolve against the package
                    base = path.relative_to(ROOT.parent).with_suffix("").parts[:-node.level]
                    mod = ".".join(base + ((mod,) if mod else ()))
                out.append((path.name, node.lineno, mod, [a.name for a in node.names]))
            elif isinstance(node, ast.Import):
                out.extend((path.name, node.lineno, a.name, []) for a in node.names)
    return [x for x in out if x[2].split(".")[0] == "simcapture"]


@pytest.mark.parametrize("package, forbidden", [
    ("psf", ("simcapture.render", "simcapture.dataset")),
    ("optics", ("simcapture.render", "simcapture.psf", "simcapture.dataset", "simcapture.camera")),
    ("display", ("simcapture.render", "simcapture.psf", "simcapture.dataset", "simcapture.camera")),
    ("camera", ("simcapture.render", "simcapture.psf", "simcapture.dataset")),
])
def test_stage_imports_one_way(package, forbidden):
    bad = [f"{f}:{line} imports {mod}" for f, line, mod, _ in _imports(package)
           if any(mod == p or mod.startswith(p + ".") for p in forbidden)]
    assert bad == []


@pytest.mark.parametrize("package", ["camera", "display", "optics", "psf", "render", "dataset"])
def test_no_private_names_across_packages(package):
    bad = [f"{f}:{line} takes {mod}.{n}" for f, line, mod, names in _imports(package)
           if mod.split(".")[1:2] != [package] for n in names if n.startswith("_")]
    assert bad == []


def test_optics_imports_no_mitsuba():
    """Module level only: ``LensMesh.to_mitsuba`` imports Mitsuba at the hand-over, inside the method."""
    for path in sorted((ROOT / "optics").rglob("*.py")):
        body = ast.parse(path.read_text()).body
        mods = [a.name for n in body if isinstance(n, ast.Import) for a in n.names]
        mods += [n.module for n in body if isinstance(n, ast.ImportFrom) and n.module]
        assert not [m for m in mods if m.split(".")[0] in ("mitsuba", "drjit")], path.name


def test_importing_psf_does_not_load_render():
    """In a fresh interpreter: ``import simcapture.psf`` (and its Mitsuba tracer) leaves ``simcapture.render`` out."""
    import subprocess
    import sys

    code = ("import sys, simcapture.psf, simcapture.psf.mitsuba_trace, simcapture.psf.channels; "
            "print(sorted(m for m in sys.modules if m.startswith('simcapture.render')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
