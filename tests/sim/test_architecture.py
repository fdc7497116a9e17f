"""The structure of `sim/`, read from its imports (every `import` / `from ... import` in every module, at any
depth, through Python's own parser): a benchmark-independent core and one package per benchmark.

- The core (the modules directly in sim/) imports no benchmark package; only the evaluation registry
  (`benchmarks.py`) reaches them, inside its factories.
- A benchmark package imports the core and never another benchmark.
- Nothing in sim/ imports a private (underscored) name of another module of sim/.
- Nothing in sim/ imports the grid or the scripts above it.

Rerun: `python -m pytest -q tests/sim/test_architecture.py`; `python tests/sim/test_architecture.py` prints the
graph it reads, package to package.
"""

from __future__ import annotations

import ast
import pathlib

SRC = pathlib.Path(__file__).parents[2] / "src" / "priorvla_jax"
SIM = SRC / "sim"
BENCHMARKS = ("aloha", "metaworld", "libero")
REGISTRY = "priorvla_jax.sim.benchmarks"


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: pathlib.Path) -> list[tuple[str, str | None]]:
    """(imported module, imported name or None) of every import statement in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.module, a.name) for a in node.names]
    return out


def package_of(module: str) -> str | None:
    """'aloha' / 'metaworld' / 'libero' for a benchmark package's module, 'core' for sim's own, else None."""
    parts = module.split(".")
    if parts[:2] != ["priorvla_jax", "sim"]:
        return None
    return parts[2] if len(parts) > 2 and parts[2] in BENCHMARKS else "core"


def is_module(name: str) -> bool:
    rel = pathlib.Path(*name.split(".")[1:])
    return (SRC / rel).with_suffix(".py").is_file() or (SRC / rel / "__init__.py").is_file()


def edges() -> list[tuple[str, str, str | None]]:
    """(importer, imported module, imported name: None when the import names a module) for every import of a
    priorvla_jax module by a module of sim/."""
    out = []
    for path in sorted(SIM.rglob("*.py")):
        me = module_name(path)
        for mod, name in imports(path):
            if not mod.startswith("priorvla_jax"):
                continue
            if name is not None and is_module(f"{mod}.{name}"):
                mod, name = f"{mod}.{name}", None
            out.append((me, mod, name))
    return out


def test_the_core_imports_no_benchmark_but_through_the_registry():
    bad = [(a, b) for a, b, _ in edges() if package_of(a) == "core" and package_of(b) in BENCHMARKS
           and a != REGISTRY]
    assert not bad, f"core modules importing a benchmark package: {bad}"
    reached = {package_of(b) for a, b, _ in edges() if a == REGISTRY} & set(BENCHMARKS)
    assert reached == set(BENCHMARKS)  # the registry is the way in, to every benchmark


def test_no_benchmark_imports_another():
    bad = [(a, b) for a, b, _ in edges() if package_of(a) in BENCHMARKS and package_of(b) in BENCHMARKS
           and package_of(a) != package_of(b)]
    assert not bad, f"benchmark packages importing another benchmark: {bad}"


def test_no_private_name_crosses_a_module():
    bad = [(a, b, n) for a, b, n in edges() if n is not None and n.startswith("_") and package_of(b) is not None
           and (package_of(b) == "core" or package_of(a) != package_of(b))]
    assert not bad, f"private names imported from another sim module: {bad}"


def private_uses(path: pathlib.Path) -> list[str]:
    """`alias._name` attribute reads where alias is an imported module of sim/'s core or of another benchmark
    package (e.g. demo_writer._read_staged); a package's own private names are its own."""
    tree = ast.parse(path.read_text())
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                own = path.is_relative_to(SRC) and package_of(full) == package_of(module_name(path)) != "core"
                if is_module(full) and package_of(full) is not None and not own:
                    aliases[a.asname or a.name] = full
    return [f"{aliases[n.value.id]}.{n.attr}" for n in ast.walk(tree) if isinstance(n, ast.Attribute)
            and isinstance(n.value, ast.Name) and n.value.id in aliases and n.attr.startswith("_")
            and not n.attr.startswith("__")]


def test_no_private_name_is_read_across_modules():
    bad = {module_name(p): uses for p in sorted(SIM.rglob("*.py")) if (uses := private_uses(p))}
    assert not bad, f"private names of other sim modules read: {bad}"


def test_sim_imports_nothing_above_it():
    bad = [(a, b) for a, b, _ in edges() if b.startswith(("priorvla_jax.grid", "scripts"))]
    assert not bad, f"sim/ importing the grid or scripts: {bad}"


def test_the_reading_sees_imports_at_any_depth(tmp_path):
    """The parser finds a function-level import and a from-import of a module (what the rules check)."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from priorvla_jax.sim.aloha import env as env_lib\n    import priorvla_jax.sim.stats\n")
    assert sorted(imports(f)) == [("priorvla_jax.sim.aloha", "env"), ("priorvla_jax.sim.stats", None)]
    assert is_module("priorvla_jax.sim.aloha.env") and not is_module("priorvla_jax.sim.aloha.env.AlohaSimEnv")
    assert package_of("priorvla_jax.sim.aloha.env") == "aloha" and package_of("priorvla_jax.sim.rollout") == "core"
    f.write_text("from priorvla_jax.sim import demo_writer\nx = demo_writer._read_staged\ny = demo_writer.read_staged\n")
    assert private_uses(f) == ["priorvla_jax.sim.demo_writer._read_staged"]


if __name__ == "__main__":
    graph: dict[tuple[str, str], int] = {}
    for a, b, _ in edges():
        target = package_of(b) or ".".join(b.split(".")[:2])  # outside sim/: the top-level package
        if target != package_of(a):
            graph[(package_of(a), target)] = graph.get((package_of(a), target), 0) + 1
    for (a, b), n in sorted(graph.items()):
        print(f"sim/{a} -> {b if b.startswith('priorvla_jax') else 'sim/' + b}  ({n} imports)")
