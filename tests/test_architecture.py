"""The import contracts (``[tool.importlinter]`` in pyproject.toml, docs/architecture.md):
packages import downward only, the plant / controller wall, no cycles between sibling packages;
and imports sit at module level, lazy only where a comment says why."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
        "sys.exit(lint_imports_command())", "--no-cache"]
MAX_LAZY = 30  # issue 28's bound on imports inside functions


def _lint(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(cwd), str(cwd / "server")])}
    return subprocess.run([*LINT, *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


def test_the_contracts_are_the_documented_ones():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    by_id = {c["id"]: c for c in cfg["contracts"]}
    assert set(by_id) == {"layers", "wall", "acyclic"}
    layers = by_id["layers"]["layers"]
    assert layers[0] == "ecoheat_server" and "ecoheat_core.types" in layers[-1]
    assert set(by_id["wall"]["forbidden_modules"]) == {"ecoheat_core.vehicle", "ecoheat_core.identify"}
    assert {"ecoheat_core.heating", "ecoheat_core.planner", "ecoheat_core.stack"} == \
        set(by_id["wall"]["source_modules"])


@pytest.mark.slow
def test_the_import_contracts_hold():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert r.stdout.count("KEPT") == 3


def _toy(tmp_path: Path, files: dict[str, str], contracts: str) -> subprocess.CompletedProcess:
    for name, text in {"toy/__init__.py": "", **files}.items():
        f = tmp_path / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    (tmp_path / "importlinter.toml").write_text('[tool.importlinter]\nroot_packages = ["toy"]\n'
                                                + contracts)
    return _lint(tmp_path, "importlinter.toml")


LAYERS = '[[tool.importlinter.contracts]]\nid = "l"\nname = "l"\ntype = "layers"\n' \
         'layers = ["toy.high", "toy.mid_a | toy.mid_b", "toy.low"]\n'
WALL = '[[tool.importlinter.contracts]]\nid = "w"\nname = "w"\ntype = "forbidden"\n' \
       'source_modules = ["toy.ctl"]\nforbidden_modules = ["toy.plant"]\n'


@pytest.mark.slow
def test_the_contract_types_catch_what_they_should(tmp_path):
    """The same contract types on a toy package: an upward import (even a lazy one inside a
    function), a sibling import in an independent layer, and an indirect reach through the
    wall each break their contract; a clean tree keeps it."""
    clean = {"toy/high.py": "import toy.mid_a\n", "toy/mid_a.py": "import toy.low\n",
             "toy/mid_b.py": "", "toy/low.py": "", "toy/ctl.py": "import toy.low\n",
             "toy/plant.py": ""}
    r = _toy(tmp_path / "clean", clean, LAYERS + WALL)
    assert r.returncode == 0, r.stdout
    up = {**clean, "toy/low.py": "def f():\n    from toy import high\n"}
    r = _toy(tmp_path / "up", up, LAYERS)
    assert r.returncode == 1 and "toy.low is not allowed to import toy.high" in r.stdout, r.stdout
    sib = {**clean, "toy/mid_a.py": "import toy.mid_b\n"}
    r = _toy(tmp_path / "sib", sib, LAYERS)
    assert r.returncode == 1 and "toy.mid_a is not allowed to import toy.mid_b" in r.stdout
    wall = {**clean, "toy/low.py": "import toy.plant\n"}  # ctl -> low -> plant
    r = _toy(tmp_path / "wall", wall, WALL)
    assert r.returncode == 1 and "toy.ctl is not allowed to import toy.plant" in r.stdout


def _inner_imports(path: Path):
    """(line, module, commented) of each import inside a function of ``path``; commented:
    a ``# lazy:`` comment in the statement or within the three lines above."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src)
    out = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for n in ast.walk(fn):
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                mod = n.module if isinstance(n, ast.ImportFrom) else n.names[0].name
                near = lines[max(n.lineno - 4, 0):n.end_lineno]
                out.append((n.lineno, mod, any("lazy:" in x for x in near)))
    return out


def test_imports_are_at_module_level_but_a_few_each_with_its_reason():
    found = []
    for f in sorted([*ROOT.glob("ecoheat_core/**/*.py"), *ROOT.glob("server/ecoheat_server/**/*.py")]):
        rel = f.relative_to(ROOT)
        found += [(f"{rel}:{line}", mod, ok) for line, mod, ok in set(_inner_imports(f))]
    assert len(found) <= MAX_LAZY, "\n".join(f"{w} {m}" for w, m, _ in sorted(found))
    uncommented = [f"{w} {m}" for w, m, ok in sorted(found) if not ok]
    assert not uncommented, "lazy imports without a '# lazy: reason' comment:\n" + \
        "\n".join(uncommented)
