"""The package rules: import-linter contracts kept, and docs/architecture.md stating the same.

The contracts live in pyproject.toml ([tool.importlinter]). These tests run `lint-imports`
(so `make test` and CI enforce the contracts), prove on a copy of the packages that a broken
rule is reported, check the standard-library imports of the physics and control modules from
their own source once more, check that the contracts' module lists classify every module,
and compare the tables of docs/architecture.md with the contracts.
"""
from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("autopilot", "sim_bridge", "hil")
LINTER = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
CONTRACTS = {c["id"]: c for c in LINTER["contracts"]}
DOC = (REPO / "docs" / "architecture.md").read_text()


def lint_imports(cwd: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("lint-imports")
    assert exe.exists(), f"{exe} missing: import-linter belongs to the test extra (make .venv/.installed)"
    env = {**os.environ, "COLUMNS": "250"}            # one contract per line in the report
    return subprocess.run([str(exe), "--no-cache"], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def modules(package: str, root: Path = REPO) -> set[str]:
    """Every module of a package, from the files (package __init__ as the package's name)."""
    out = set()
    for path in (root / package).rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        out.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return out


def covered(module: str, names: set[str] | list[str]) -> bool:
    """module is one of names or inside one of them."""
    return any(module == n or module.startswith(n + ".") for n in names)


def doc_table(heading: str) -> list[list[str]]:
    """The body rows of the first table under `## heading` of docs/architecture.md."""
    section = DOC.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    cells = [[c.strip() for c in re.split(r"(?<!\\)\|", row)[1:-1]] for row in rows]
    return cells[2:]                                  # header and rule


def ticked(text: str) -> list[str]:
    return re.findall(r"`([^`]+)`", text)


# -- the contracts hold ------------------------------------------------------------------------

def test_lint_imports_keeps_every_contract():
    proc = lint_imports(REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for contract in CONTRACTS.values():
        assert re.search(rf"^{re.escape(contract['name'])} KEPT", proc.stdout, re.M), contract["name"]
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken." in proc.stdout


def test_a_broken_rule_is_reported(tmp_path):
    """On a copy of the packages, three forbidden imports break exactly their contracts."""
    for name in PACKAGES:
        shutil.copytree(REPO / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path)
    for rel, line in [("sim_bridge/servo.py", "import time"),                          # physics
                      ("sim_bridge/vessel.py", "from autopilot.control import presets"),  # sim_bridge
                      ("autopilot/units.py", "from autopilot import mission")]:           # leaf
        path = tmp_path / rel
        path.write_text(path.read_text() + f"\n{line}  # noqa\n")
    proc = lint_imports(tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    broken = {c["id"] for c in CONTRACTS.values() if re.search(rf"^{re.escape(c['name'])} BROKEN",
                                                                proc.stdout, re.M)}
    # units -> mission also puts a leaf above the mission layer
    assert broken == {"physics", "sim-bridge", "leaf", "autopilot-layers"}, proc.stdout
    assert "sim_bridge.servo -> time" in proc.stdout
    assert "sim_bridge.vessel -> autopilot.control.presets" in proc.stdout


def _imported_top_names(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_physics_and_control_source_imports_no_io_and_no_clock():
    """The same rule from the source's own import statements (in case a linter version stops
    seeing the standard library)."""
    physics = CONTRACTS["physics"]
    forbidden = {m for m in physics["forbidden_modules"] if "." not in m}
    files = [p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")
             if covered(".".join(p.relative_to(REPO).with_suffix("").parts), physics["source_modules"])]
    assert len(files) >= 20
    bad = {str(p.relative_to(REPO)): sorted(_imported_top_names(p) & forbidden) for p in files}
    assert {k: v for k, v in bad.items() if v} == {}
    assert {"time", "socket", "selectors", "threading"} <= forbidden


# -- the lists classify every module ----------------------------------------------------------

LEAVES = set(CONTRACTS["leaf"]["source_modules"])
NOT_LEAVES = set(CONTRACTS["leaf"]["forbidden_modules"]) - {"sim_bridge", "hil"}


def test_every_module_of_autopilot_is_a_leaf_or_not():
    assert set(CONTRACTS["sim-bridge"]["forbidden_modules"]) == NOT_LEAVES
    assert {"sim_bridge", "hil"} <= set(CONTRACTS["leaf"]["forbidden_modules"])
    for m in modules("autopilot") - {"autopilot"}:
        assert covered(m, LEAVES) != covered(m, NOT_LEAVES), f"{m}: classify it in pyproject.toml"


def hil_facades() -> set[str]:
    """What hil may import besides the leaves: every module the hil contract does not forbid
    (packages that merely contain a facade excepted)."""
    forbidden = CONTRACTS["hil"]["forbidden_modules"]
    candidates = (modules("autopilot") | modules("sim_bridge")) - {"autopilot", "sim_bridge"}
    allowed = {m for m in candidates if not covered(m, forbidden) and not covered(m, LEAVES)}
    return {m for m in allowed if not any(o.startswith(m + ".") for o in allowed | LEAVES | set(forbidden))}


def test_hil_contract_forbids_everything_but_leaves_and_facades():
    assert CONTRACTS["hil"]["source_modules"] == ["hil"]
    assert CONTRACTS["hil"].get("allow_indirect_imports") is True
    facades = hil_facades()
    assert "autopilot.control.path_controller" in facades
    assert not any(covered(m, ["autopilot.guidance", "autopilot.links", "autopilot.modes"]) for m in facades)


def test_the_layers_contract_names_every_module_of_autopilot():
    layers = CONTRACTS["autopilot-layers"]
    assert layers["containers"] == ["autopilot"] and layers["exhaustive"] is True
    named = {n.strip() for layer in layers["layers"] for n in re.split(r"[|:]", layer)}
    assert named == {m.split(".")[1] for m in modules("autopilot") - {"autopilot"}}
    assert {f"autopilot.{n}" for n in re.split(r"\s*:\s*", layers["layers"][-1])} == LEAVES


# -- docs/architecture.md states the same -----------------------------------------------------

def test_doc_leaf_table_is_the_contract():
    assert [ticked(row[0])[0] for row in doc_table("Leaf modules")] == CONTRACTS["leaf"]["source_modules"]


def test_doc_facade_table_is_the_contract():
    assert {ticked(row[0])[0] for row in doc_table("Public facades")} == hil_facades()


def test_doc_layer_table_is_the_contract():
    rows = doc_table("Layers inside autopilot")
    doc_layers = [[n for n in ticked(row[1])] for row in rows]
    contract_layers = [[n.strip() for n in re.split(r"[|:]", layer)] for layer in
                       CONTRACTS["autopilot-layers"]["layers"]]
    assert doc_layers == contract_layers
    assert [row[0] for row in rows] == [str(i) for i in range(1, len(rows) + 1)]


def test_doc_physics_lists_are_the_contract():
    rows = {row[0]: ticked(row[1]) for row in doc_table("Physics and control")}
    physics = CONTRACTS["physics"]
    assert rows["modules"] == physics["source_modules"]
    assert rows["may not import, directly or through other project modules"] == physics["forbidden_modules"]


@pytest.mark.parametrize("contract_id", sorted(CONTRACTS))
def test_doc_names_every_contract(contract_id):
    assert f'"{CONTRACTS[contract_id]["name"]}"' in " ".join(DOC.split())
