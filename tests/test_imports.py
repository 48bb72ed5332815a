"""Imports run one way down the layers of docs/architecture.md: read from the source, module level and function
level alike, no module of the package imports (directly or through others) itself, and none imports from a
higher layer than its own."""

import ast
from pathlib import Path

import pebc_torchrl

PACKAGE = Path(pebc_torchrl.__file__).parent
# docs/architecture.md's layers, by the package's top-level modules and subpackages
LAYERS = {
    "progress": 0,
    "cli": 0,
    "workers": 0,
    "version": 0,
    "cache": 0,
    "defaults": 0,
    "threads": 0,
    "vocabulary": 1,
    "envs": 2,
    "modules": 2,
    "pseudo_expert": 3,
    "demonstrations": 3,
    "objectives": 3,
    "data": 4,
    "evaluation": 4,
    "exact": 4,
    "training": 5,
    "export": 6,
    "study": 6,
    "__main__": 7,  # the console jobs: the recipes over every layer
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _nodes(tree: ast.AST, type_checking: bool):
    """Every node of ``tree``; without ``type_checking``, all but the bodies of ``if TYPE_CHECKING:`` (what runs)."""
    for node in ast.iter_child_nodes(tree):
        if (
            not type_checking
            and isinstance(node, ast.If)
            and isinstance(node.test, ast.Name)
            and node.test.id == "TYPE_CHECKING"
        ):
            for child in node.orelse:
                yield child
                yield from _nodes(child, type_checking)
            continue
        yield node
        yield from _nodes(node, type_checking)


def _imports(path: Path, type_checking: bool = True) -> set[str]:
    """Every ``pebc_torchrl`` module ``path`` imports, wherever the import statement is (``from pebc_torchrl.a
    import b`` counts as ``pebc_torchrl.a.b`` when that is a module, else as ``pebc_torchrl.a``); with
    ``type_checking``, the imports of type checkers (``if TYPE_CHECKING:``) too: a circle through one is a circle."""
    modules = set()
    for node in _nodes(ast.parse(path.read_text()), type_checking):
        if isinstance(node, ast.Import):
            modules |= {alias.name for alias in node.names if alias.name.startswith("pebc_torchrl")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("pebc_torchrl"):
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                modules.add(candidate if candidate in ALL else node.module)
    return modules


FILES = sorted(PACKAGE.rglob("*.py"))
ALL = {_module_name(path) for path in FILES}
GRAPH = {_module_name(path): _imports(path) for path in FILES}


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None  # the package root re-exports: no layer


def test_every_module_has_a_layer():
    assert {m for m in ALL if m != "pebc_torchrl" and _layer(m) is None} == set()


def test_no_import_circle():
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    circles = []

    def visit(module: str, stack: list[str]) -> None:
        state[module] = 1
        for target in sorted(GRAPH.get(module, ())):
            if state.get(target) == 1:
                circles.append(stack[stack.index(target) :] + [target])
            elif target not in state:
                visit(target, stack + [target])
        state[module] = 2

    for module in sorted(GRAPH):
        if module not in state:
            visit(module, [module])
    assert circles == []


def test_no_import_from_a_higher_layer():
    top = max(LAYERS.values()) + 1  # the package root imports every layer: importing it is importing the top

    def layer(target: str) -> int:
        return top if target == "pebc_torchrl" else _layer(target)

    upward = [
        (module, target)
        for module, targets in GRAPH.items()
        for target in targets
        if _layer(module) is not None and layer(target) > _layer(module)
    ]
    assert upward == []


def test_the_walker_sees_function_level_and_type_checking_imports(tmp_path):
    source = tmp_path / "m.py"
    source.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pebc_torchrl.data\n"
        "def f():\n    from pebc_torchrl.training import train\n    import pebc_torchrl.export\n"
    )
    assert _imports(source, type_checking=False) == {"pebc_torchrl.training", "pebc_torchrl.export"}
    assert _imports(source) == {"pebc_torchrl.training", "pebc_torchrl.export", "pebc_torchrl.data"}
