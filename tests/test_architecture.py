"""The package's layout: no import circle in ``src/`` (function-level imports count), no library code in the CLI,
no private name of one module used in another, and a contract (``domain.py``) that imports no implementation."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = SRC / "mtfactors"
BENCHMARKS = ROOT / "benchmarks"


def _modules():
    """``{dotted name: path}`` of every module of the package."""
    modules = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _run_time_nodes(tree):
    """Every node of ``tree`` but those under ``if TYPE_CHECKING:`` (imports for annotations only)."""
    skipped = {id(inner) for node in ast.walk(tree) if isinstance(node, ast.If)
               and ast.unparse(node.test) == "TYPE_CHECKING" for inner in ast.walk(node)}
    return [node for node in ast.walk(tree) if id(node) not in skipped]


def import_graph():
    """Each module's imports of the package's own modules, at any level of the code (not those for
    annotations only, under ``if TYPE_CHECKING:``)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        targets = set()
        for node in _run_time_nodes(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                candidates = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                module = ".".join(base + ([node.module] if node.module else []))
                submodules = [f"{module}.{alias.name}" for alias in node.names if f"{module}.{alias.name}" in modules]
                # ``from package import submodule`` imports the submodule (and runs the package's __init__,
                # which a submodule of that package is already inside of); any other name comes from ``module``
                rest = len(submodules) < len(node.names)
                candidates = submodules + ([module] if rest or not name.startswith(module + ".") else [])
            else:
                continue
            for candidate in candidates:
                while candidate and candidate not in modules:
                    candidate = candidate.rpartition(".")[0]
                if candidate and candidate != name:
                    targets.add(candidate)
        graph[name] = targets
    return graph


def cycles(graph):
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_in_the_package():
    graph = import_graph()
    assert "mtfactors.models.io" in graph and "mtfactors.domain" in graph["mtfactors.data"]
    assert cycles(graph) == []


def test_the_cli_holds_no_library_code():
    # every function of a CLI module is its parser, its run, or a small argparse helper
    for path in (PACKAGE / "cli").glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        functions = [node.name for node in tree.body if isinstance(node, ast.FunctionDef)]
        public = [name for name in functions  # add_* / check_*: argparse builders and their checks;
                  if not name.startswith(("_", "add_", "check_")) and not name.endswith("_option")  # *_option: a value
                  and name not in ("run", "main", "build_parser")]
        assert public == [], f"{path.name}: library functions {public} belong in the package, not the CLI"


def test_the_cli_builds_no_estimator_or_policy_and_splits_no_data_itself():
    # the estimators come from the options (cli/_options.py, checked by their classes), the policies from
    # mtfactors.planning.make_policy, holdouts from select_model: a command that does any of it by hand holds
    # library code
    forbidden = {"FittedQ", "LookaheadPolicy", "GreedyQPolicy", "RandomPolicy", "LookaheadSettings", "log_likelihood",
                 "row_log_likelihood", "collect_episodes"}
    for path in (PACKAGE / "cli").glob("*.py"):
        allowed = {"FittedQ", "LookaheadSettings"} if path.name == "_options.py" else set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call):
                name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", None)
                assert name not in forbidden - allowed, f"cli/{path.name}:{node.lineno}: calls {name} itself"


# --------------------------------------------------------------- private names
#: The attributes of namedtuples, public despite their underscore.
_NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make"}


def _private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _is_module(directory, name):
    return (directory / f"{name}.py").exists() or (directory / name / "__init__.py").exists()


def private_uses(path):
    """``[(line, what)]``: the private names (``_x``, not dunders) of the project's other modules that the module
    at ``path`` uses: imported by name, or read as an attribute of something other than ``self``, ``cls``,
    ``super()`` or a module from outside the project, and not defined in the module itself. Underscore modules
    (``_validation``, ``_kernels``) are package-internal: importing them, and their public names, is fine."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    defined, external = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            defined.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            defined.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            defined.add(node.id)
        elif isinstance(node, ast.Import):
            external.update((alias.asname or alias.name).split(".")[0] for alias in node.names
                            if alias.name.split(".")[0] not in ("mtfactors", "benchmarks"))
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module.split(".")[0] not in (
                "mtfactors", "benchmarks"):
            external.update(alias.asname or alias.name for alias in node.names)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                directory = path.parent
                for _ in range(node.level - 1):
                    directory = directory.parent
            elif node.module.split(".")[0] == "mtfactors":
                directory = SRC
            elif node.module.split(".")[0] == "benchmarks":
                directory = ROOT
            else:
                continue
            directory = directory.joinpath(*(node.module.split(".") if node.module else []))
            found += [(node.lineno, f"imports {alias.name} from {'.' * node.level}{node.module or ''}")
                      for alias in node.names if _private(alias.name) and not _is_module(directory, alias.name)]
        elif isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in _NAMEDTUPLE_API:
            value = node.value
            if isinstance(value, ast.Name) and (value.id in ("self", "cls") or value.id in external):
                continue
            if isinstance(value, ast.Call) and getattr(value.func, "id", None) == "super":
                continue
            if node.attr not in defined:
                found.append((node.lineno, f"reads {ast.unparse(node)}"))
    return found


def test_the_private_name_finder_finds_them(tmp_path):
    module = tmp_path / "module.py"
    (tmp_path / "_io.py").write_text("")  # an underscore module: importing it is fine
    module.write_text("import argparse\nfrom mtfactors.experiments.jobs import _select\nfrom . import _io\n"
                      "class A:\n    def __init__(self, other):\n        self._mine = other._theirs\n"
                      "        self._mine.x = other._mine + argparse._SubParsersAction + super()._hook()\n")
    assert private_uses(module) == [(2, "imports _select from mtfactors.experiments.jobs"),
                                    (6, "reads other._theirs")]


def test_no_module_uses_a_private_name_of_another():
    paths = sorted(PACKAGE.rglob("*.py")) + sorted(BENCHMARKS.rglob("*.py"))
    found = [f"{path.relative_to(ROOT)}:{line}: {what}" for path in paths for line, what in private_uses(path)]
    assert found == [], "private names used across modules (make them public or move the code):\n" + "\n".join(found)


def test_the_contract_imports_no_implementation():
    nodes = _run_time_nodes(ast.parse((PACKAGE / "domain.py").read_text(encoding="utf-8")))
    imported = {alias.name.split(".")[0] for node in nodes if isinstance(node, ast.Import) for alias in node.names}
    imported |= {("." * node.level) + (node.module or "") for node in nodes if isinstance(node, ast.ImportFrom)}
    assert imported <= {"__future__", "functools", "collections.abc", "typing", "numpy", "numpy.typing"}, imported



def test_the_em_and_the_bookkeeping_do_not_know_the_factor_family():
    # Only the families, and the base that picks one from the domain, import a family's implementation.
    graph = import_graph()
    families = {"mtfactors.gaussian", "mtfactors.features", "mtfactors.models.gaussian_family",
                "mtfactors.models.categorical", "mtfactors.models.product"}
    for module in ("mt_factors", "st_factors", "groups", "hartigan", "rows", "uncertainty", "selection", "family"):
        name = f"mtfactors.models.{module}"
        assert not graph[name] & families, f"{name} imports {sorted(graph[name] & families)}"
