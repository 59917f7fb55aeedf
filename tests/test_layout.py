"""Dependencies run one way (datamodules -> dgecn), and the command-line tools are installed."""

import ast
import importlib
import subprocess
import sys
import tomllib

import pytest

from .conftest import ROOT


def _imports(path) -> set[str]:
    """Top-level module names a file imports, anywhere in it (functions included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_nothing_under_dgecn_imports_datamodules_or_callbacks():
    offenders = {str(p.relative_to(ROOT)): sorted(_imports(p) & {"datamodules", "callbacks"}) for p in (ROOT / "dgecn").rglob("*.py")}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_the_correspondences_file_is_a_leaf():
    """dgecn/extractors/base.py imports torch and the standard library only."""
    names = _imports(ROOT / "dgecn" / "extractors" / "base.py")
    assert names - {"torch", "__future__"} <= set(sys.stdlib_module_names), names


SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


@pytest.mark.parametrize("name", ["dgecn-evaluate-bop", "dgecn-synth", "dgecn-check"])
def test_console_scripts_resolve_and_answer_help(name):
    module, func = SCRIPTS[name].split(":")
    main = getattr(importlib.import_module(module), func)
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    # the python -m form of the same tool
    m = module.removesuffix(".__main__")
    p = subprocess.run([sys.executable, "-m", m, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "usage" in p.stdout.lower(), p.stderr
