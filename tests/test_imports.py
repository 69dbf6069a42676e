"""atls_gym is the world, not a controller: no module of it imports mpc_agent, rl_agents or hardware."""

from __future__ import annotations

import ast
from pathlib import Path

import atls_gym

CONSUMERS = ("mpc_agent", "rl_agents", "hardware")


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            found.append((node.lineno, str(node.args[0].value)))
    return found


def test_no_module_of_atls_gym_imports_its_consumers():
    root = Path(atls_gym.__file__).parent
    modules = sorted(root.rglob("*.py"))
    assert len(modules) > 30
    upward = [f"{path.relative_to(root.parent)}:{line} imports {name}" for path in modules
              for line, name in _imports(path) if name.split(".")[0] in CONSUMERS]
    assert upward == []


def test_the_check_sees_an_upward_import(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("import os\nfrom mpc_agent.agent import MPCAgent\nimport importlib\n"
                      "importlib.import_module('rl_agents.cli')\n")
    assert [name for _, name in _imports(module) if name.split(".")[0] in CONSUMERS] == ["mpc_agent.agent",
                                                                                            "rl_agents.cli"]


def test_the_readme_table_of_where_each_part_lives_names_every_module():
    """Every module and package of atls_gym has its row in the README's table, and every path there exists."""
    import re

    root = Path(atls_gym.__file__).parents[1]
    text = (root / "README.md").read_text(encoding="utf-8")
    table = text.split("Where each part of the pipeline lives:", 1)[1].split("\n\n", 2)[1]
    paths = [path for row in table.splitlines()[2:] for path in re.findall(r"`([\w/]+(?:\.py|/))`", row.split("|")[1])]
    assert [p for p in paths if not (root / p).exists()] == []
    package = Path(atls_gym.__file__).parent
    parts = {f"atls_gym/{p.name}" + ("/" if p.is_dir() else "") for p in package.iterdir()
             if (p.suffix == ".py" and p.name != "__init__.py") or (p.is_dir() and (p / "__init__.py").exists())}
    assert sorted(parts - set(paths)) == []
