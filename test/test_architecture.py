"""The shape of the code, checked on its syntax trees: a ROS-free core, no import cycles,
no project import hidden in a function, short functions, one home for the event rule."""
import ast
import re

import pytest

from conftest import ROOT

SRC = ROOT / "src"
PACKAGES = {"lyapet_plant_sim": SRC / "lyapet_plant_sim" / "lyapet_plant_sim",
            "lyapet_ros": SRC / "lyapet_ros" / "lyapet_ros"}
#: the ROS side: the wire contract, the nodes and the ROS tools
ROS_MODULES = re.compile(r"^(lyapet_plant_sim\.ros(\..*)?|lyapet_plant_sim\.plant_sim_node|"
                         r"lyapet_ros\.nodes(\..*)?|lyapet_ros\.tools(\..*)?)$")
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs",
                "builtin_interfaces", "std_msgs", "mcap", "mcap_ros2"}
#: the command line may load a command (and with it ROS) when it runs
LAZY_OK = {"lyapet_ros.cli", "lyapet_ros.cli_fleet"}
MAX_LINES = 60


def modules():
    out = {}
    for pkg, root in PACKAGES.items():
        for f in sorted(root.rglob("*.py")):
            rel = f.relative_to(root).with_suffix("")
            parts = [pkg, *rel.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


MODULES = modules()


def imports(name, path):
    """(imported module, line, inside a function) for every import of a module."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                found.extend((a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.split(".")
                    up = up[:len(up) - child.level + 1]
                    base = ".".join(up + ([base] if base else []))
                for a in child.names:
                    sub = f"{base}.{a.name}"
                    found.append((sub if sub in MODULES else base, child.lineno, in_function))
            visit(child, inner)
    visit(tree, False)
    return found


def project(mod):
    return mod.split(".")[0] in PACKAGES


def test_the_core_imports_no_ros():
    bad = []
    for name, path in MODULES.items():
        if ROS_MODULES.match(name):
            continue
        for mod, line, in_fn in imports(name, path):
            if in_fn and name in LAZY_OK:
                continue
            if mod.split(".")[0] in ROS_PACKAGES or (project(mod) and ROS_MODULES.match(mod)):
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)
    assert len([n for n in MODULES if not ROS_MODULES.match(n)]) >= 20   # the test sees them


def test_no_project_import_is_hidden_in_a_function():
    hidden = [f"{p.relative_to(ROOT)}:{line} imports {mod}" for n, p in MODULES.items()
              if n not in LAZY_OK for mod, line, in_fn in imports(n, p)
              if in_fn and project(mod)]
    assert not hidden, "\n".join(hidden)


def test_no_import_cycles():
    graph = {n: {m for m, _, _ in imports(n, p) if m in MODULES and m != n}
             for n, p in MODULES.items()}
    # a package's __init__ importing nothing keeps parents out of the graph
    state, stack, cycles = {}, [], []

    def dfs(n):
        state[n] = "open"
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == "open":
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                dfs(m)
        stack.pop()
        state[n] = "done"
    for n in sorted(graph):
        if n not in state:
            dfs(n)
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles)


def test_functions_are_short():
    long_ = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                argparse_builder = node.name == "build_parser" or node.name.endswith("_parser")
                if n > MAX_LINES and not argparse_builder:
                    long_.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n})")
    assert not long_, "\n".join(long_)


def test_the_event_rule_comparison_has_one_home():
    hits = [(p, i, line) for p in MODULES.values()
            for i, line in enumerate(p.read_text().splitlines(), 1) if "alg1" in line]
    assert len(hits) == 1, hits
    path, _, line = hits[0]
    assert path.name == "trigger.py" and ">= 0.0" in line and "return" in line


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_has_a_docstring(name):
    assert ast.get_docstring(ast.parse(MODULES[name].read_text())), name
