"""The import graph: each subpackage imports its own layer and those below it
(``uavrl.LAYERS``, bottom first), never one above; in-function imports included."""

import ast
import re
from pathlib import Path

import uavrl

PACKAGE = Path(uavrl.__file__).parent


def _imports(path: Path) -> list[tuple[str, int]]:
    """Every ``uavrl...`` module ``path`` imports, anywhere in it, with its line."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and node.module.startswith("uavrl"):
            found.append((node.module, node.lineno))
        elif isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}:{node.lineno}: a relative import; name the module")
        elif isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name.startswith("uavrl")]
    return found


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in uavrl.LAYERS else None


def test_every_subpackage_is_a_layer_and_every_module_is_in_one():
    packages = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").is_file()}
    assert packages == set(uavrl.LAYERS)
    loose = {p.name for p in PACKAGE.glob("*.py")}
    assert loose == {"__init__.py", "cli.py", "_compat.py"}  # the facade, the command line, the old names
    for name in uavrl.LAYERS:
        doc = ast.get_docstring(ast.parse((PACKAGE / name / "__init__.py").read_text()))
        assert doc and "May import" in doc, name


def _declared(layer: str) -> set[str] | None:
    """The layers a package's docstring says it may import (``None``: "every ...", the rank decides)."""
    doc = ast.get_docstring(ast.parse((PACKAGE / layer / "__init__.py").read_text()))
    said = doc.split("May import:", 1)[1]
    if said.strip().startswith("every"):
        return None
    return set(re.findall(r":mod:`uavrl\.([a-z_]+)`", said.split("Every layer above")[0]))


def test_each_package_imports_only_what_its_docstring_declares():
    wrong = []
    for layer in uavrl.LAYERS:
        allowed = _declared(layer)
        if allowed is None:
            continue
        for path in sorted((PACKAGE / layer).rglob("*.py")):
            for module, line in _imports(path):
                there = _layer(module)
                if there is not None and there != layer and there not in allowed:
                    wrong.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {module}; "
                                 f"uavrl/{layer}/__init__.py declares {sorted(allowed)}")
    assert not wrong, "\n".join(wrong)


def test_imports_flow_down_the_layers():
    rank = {name: i for i, name in enumerate(uavrl.LAYERS)}
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        here = _layer(".".join(rel.parts))
        for module, line in _imports(path):
            if module == "uavrl.cli" or module.startswith("uavrl.cli."):
                wrong.append(f"{rel}:{line} imports the command line")
            there = _layer(module)
            if here is None:  # the facade (uavrl/__init__), the command line, the old names: on top
                continue
            if there is None:  # the facade and the old names are for users, not for the package itself
                wrong.append(f"{rel}:{line} imports {module}, which is in no layer")
                continue
            if rank[there] > rank[here]:
                wrong.append(f"{rel}:{line} ({here}) imports {module} ({there}, above it)")
    assert not wrong, "\n".join(wrong)


def test_the_old_module_names_work_for_one_release_with_a_warning():
    """``uavrl.evaluate`` and the rest name the moved modules themselves (patching one
    patches both) and warn with the new place; ``uavrl.transforms``, public, does not."""
    import importlib
    import subprocess
    import sys

    from uavrl._compat import MOVED

    code = ("import warnings, importlib, sys\n"
            "warnings.simplefilter('error', DeprecationWarning)\n"
            "import uavrl.transforms, uavrl.world.transforms\n"
            "assert uavrl.transforms is uavrl.world.transforms\n"
            "from uavrl._compat import MOVED\n"
            "for old, new in MOVED.items():\n"
            "    if old == 'uavrl.transforms': continue\n"
            "    try:\n"
            "        importlib.import_module(old)\n"
            "    except DeprecationWarning as w:\n"
            "        assert new in str(w), w\n"
            "    else:\n"
            "        raise AssertionError(old + ' did not warn')\n"
            "warnings.simplefilter('ignore', DeprecationWarning)\n"
            "for old, new in MOVED.items():\n"
            "    sys.modules.pop(old, None)\n"
            "    assert importlib.import_module(old) is importlib.import_module(new), old\n"
            "from uavrl.algos.sac import SAC\n"
            "from uavrl.learning.algos.sac import SAC as S2\n"
            "assert SAC is S2\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert set(MOVED.values()) <= {m for m in MOVED.values() if importlib.util.find_spec(m)}
