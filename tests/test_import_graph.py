"""The architecture as the imports show it: read from the source, no module is imported.

Services meet only on Zenoh, so none imports another or the simulated lab; ``common/`` is
what they share and imports none of them; nothing imports in a circle; the live torque
classifier does not pull in its training loop; and no module is much over 400 lines without
a reason given.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "services", "sim", "tools", "bench")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in sorted((ROOT / package).rglob("*.py"))
    }


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module ``name`` stands for, or None if it is not ours."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """module → the project modules it imports (at the top or inside a function)."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [f"{node.module}.{alias.name}" for alias in node.names]
            else:
                continue
            for name in names:
                target = _resolve(name, modules)
                if target is not None and target != module:
                    found.add(target)
        graph[module] = found
    return graph


def external_imports(module: str) -> set[str]:
    path = _modules()[module]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def _service_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "services" and len(parts) > 1 else None


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected group of two or more modules (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in graph.get(node, ()):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        module = todo.pop()
        if module not in seen:
            seen.add(module)
            todo += graph.get(module, set())
    return seen


def test_no_module_imports_in_a_circle() -> None:
    assert _cycles(import_graph()) == []


def test_the_checker_finds_a_circle_when_there_is_one() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_service_imports_another_service_or_the_simulated_lab() -> None:
    wrong = []
    for module, targets in import_graph().items():
        service = _service_of(module)
        if service is None:
            continue
        for target in targets:
            other = _service_of(target)
            if target.split(".")[0] in ("sim", "tools", "bench") or (
                other is not None and other != service
            ):
                wrong.append(f"{module} imports {target}")
    assert wrong == []


def test_common_imports_no_service_nor_the_lab_nor_a_tool() -> None:
    wrong = [
        f"{module} imports {target}"
        for module, targets in import_graph().items()
        if module.split(".")[0] == "common"
        for target in targets
        if target.split(".")[0] != "common"
    ]
    assert wrong == []


def test_the_live_torque_classifier_does_not_load_its_training_loop_or_tqdm() -> None:
    graph = import_graph()
    live = _closure(graph, "services.torque_classifier.__main__")
    training = {
        "services.torque_classifier.training",
        "services.torque_classifier.train",
        "services.torque_classifier.early",
    }
    assert live & training == set()
    assert all("tqdm" not in external_imports(module) for module in live)
    assert "services.torque_classifier.model" in live  # MIN_PREFIX and inference live there


def _named_paths(text: str) -> set[str]:
    """Every `path` in backticks that names a file or folder of the project."""
    import re

    found = set()
    for name in re.findall(r"`([A-Za-z_./<>-]+)`", text):
        if "<" in name or not name.startswith(
            ("common/", "services/", "tools/", "tests/", "docs/")
        ):
            continue
        found.add(name.rstrip("/"))
    return found


def test_the_readme_and_the_extension_guide_name_only_files_that_exist() -> None:
    for page in ("README.md", "docs/extending.md"):
        missing = sorted(
            p for p in _named_paths((ROOT / page).read_text()) if not (ROOT / p).exists()
        )
        assert missing == [], page


def test_the_readme_layout_names_every_module_of_common_and_of_each_service() -> None:
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout") : readme.index("## The wire contract")]
    common = {p.stem for p in (ROOT / "common").glob("*.py") if p.stem != "__init__"}
    assert sorted(m for m in common if f"`{m}`" not in layout) == []
    for service in sorted(p for p in (ROOT / "services").iterdir() if (p / "__main__.py").exists()):
        row = next(line for line in layout.splitlines() if f"`services/{service.name}/`" in line)
        modules = {p.stem for p in service.glob("*.py")} - {"__init__", "__main__"}
        named = {m for m in modules if f"`{m}.py`" in row or f"`{m}`" in row}
        assert sorted(modules - named) == [], service.name


# A module reads whole at about 400 lines; these are longer, each for the reason given.
MODULE_LINES = 430
LONGER_MODULES = {
    "services/fusion/machine.py": "the release state machine: every path to a release in one "
    "module, read whole (its docstring states the rules in order)",
    "services/fusion/push_guard.py": "one force estimate and every rule that weighs it; the "
    "rules share its baselines and their snapshots",
    "services/torque_classifier/stream.py": "its docstring (70 lines) states each rule of "
    "onset and continuation that the stream applies, beside the code that applies it",
    "sim/lab.py": "one MuJoCo model's state and the sensors read from it, which share its "
    "private indices",
    "bench/bench_fingertips.py": "one benchmark's four parts (accuracy, the grasp rule, speed, "
    "batching), each printing its own figures",
}


def test_no_module_is_longer_than_about_400_lines_without_a_reason_given_here() -> None:
    longer = {
        str(path.relative_to(ROOT))
        for path in [*_modules().values(), *sorted((ROOT / "tests").glob("*.py"))]
        if len(path.read_text().splitlines()) > MODULE_LINES
    }
    assert sorted(longer - set(LONGER_MODULES)) == []
    assert sorted(set(LONGER_MODULES) - longer) == []  # a module that shrank leaves the list
