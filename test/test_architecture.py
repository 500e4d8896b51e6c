"""The shape of the code, checked on its syntax trees: layers as folders with a rule per
folder (which may import ROS, which may import which), no import cycles, no project import
hidden in a function, short functions, one home for the event rule."""
import ast
import subprocess
import sys

import pytest

from conftest import ROOT

SRC = ROOT / "src"
PACKAGES = {"lyapet_plant_sim": SRC / "lyapet_plant_sim" / "lyapet_plant_sim",
            "lyapet_ros": SRC / "lyapet_ros" / "lyapet_ros"}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "sensor_msgs", "diagnostic_msgs", "rosgraph_msgs",
                "builtin_interfaces", "std_msgs", "mcap", "mcap_ros2"}
PS, LR = "lyapet_plant_sim", "lyapet_ros"
#: folder -> (may import ROS, the folders it may import from); a folder may import itself
LAYERS = {
    f"{PS}.core": (False, set()),
    f"{PS}.wire": (True, {f"{PS}.core"}),
    f"{PS}.node": (True, {f"{PS}.core", f"{PS}.wire"}),
    f"{LR}.core": (False, {f"{PS}.core"}),
    # systems of one's own, written as a user would: numpy only
    f"{LR}.examples": (False, set()),
    f"{LR}.offline": (False, {f"{PS}.core", f"{LR}.core"}),
    f"{LR}.meter": (False, {f"{PS}.core", f"{LR}.core"}),
    f"{LR}.report": (False, {f"{PS}.core", f"{LR}.core", f"{LR}.offline", f"{LR}.meter"}),
    f"{LR}.net": (False, {f"{PS}.core"}),
    f"{LR}.ros_io": (True, {f"{PS}.core", f"{PS}.wire"}),
    f"{LR}.nodes": (True, {f"{PS}.core", f"{PS}.wire", f"{PS}.node", f"{LR}.core",
                           f"{LR}.meter", f"{LR}.ros_io"}),
    f"{LR}.tools": (True, {f"{PS}.core", f"{PS}.wire", f"{PS}.node", f"{LR}.core",
                           f"{LR}.offline", f"{LR}.meter", f"{LR}.report", f"{LR}.ros_io",
                           f"{LR}.nodes", f"{LR}.net"}),
    # the command line loads a command (and with it ROS) only when it runs (LAZY_OK)
    f"{LR}.api": (False, {f"{PS}.core", f"{LR}.core", f"{LR}.offline", f"{LR}.report"}),
    f"{LR}.cli": (False, {f"{PS}.core", f"{PS}.wire", f"{LR}.core", f"{LR}.offline",
                          f"{LR}.meter", f"{LR}.report", f"{LR}.net", f"{LR}.tools"}),
}
LAZY_OK = {f"{LR}.cli.main", f"{LR}.cli.fleet", f"{LR}.cli.net",
           # a result draws itself with the report layer's figure, loaded only when asked;
           # the API runs the nodes (tools) only when run_dds is called
           f"{LR}.core.result", f"{LR}.api.run",
           # the package's own __init__: the API on first use, so the nodes do not load it
           LR,
           # the nodes' console scripts hold SIGINT / SIGTERM before they load the node
           f"{PS}.node.console", f"{LR}.nodes.console"}
#: every node module and its node class
NODE_CLASSES = {f"{PS}.node.plant_sim": "PlantSim", f"{LR}.nodes.trigger_monitor":
                "TriggerMonitor", f"{LR}.nodes.traffic_meter": "TrafficMeter",
                f"{LR}.nodes.lossy_relay": "LossyRelay"}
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
    """(imported module, line, inside a function) for every import of a module, but those
    for type checkers alone (``if TYPE_CHECKING:``, never run)."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                    and child.test.id == "TYPE_CHECKING"):
                continue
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


def layer(mod):
    """The folder (layer) of a project module; the package itself for its __init__."""
    parts = mod.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 else mod


def test_every_module_lives_in_a_layer_folder():
    roots = [n for n in MODULES if n.count(".") == 1 and n not in LAYERS]
    assert not roots, f"modules at a package root: {roots}"
    folders = {layer(n) for n in MODULES if n.count(".") >= 1}
    assert folders == set(LAYERS), folders ^ set(LAYERS)


def test_each_folder_imports_only_what_its_rule_allows():
    bad = []
    for name, path in MODULES.items():
        if name in PACKAGES:     # the packages' __init__: a docstring, and lyapet_ros's
            # Python API on first use (PEP 562), nothing else
            allowed_api = [f"{LR}.api"] if name == LR else []
            assert [m for m, _, in_fn in imports(name, path)
                    if not (in_fn and m in allowed_api)] == [], name
            continue
        ros_ok, allowed = LAYERS[layer(name)]
        for mod, line, in_fn in imports(name, path):
            if in_fn and name in LAZY_OK:
                continue
            where = f"{path.relative_to(ROOT)}:{line} imports {mod}"
            if mod.split(".")[0] in ROS_PACKAGES and not ros_ok:
                bad.append(where + f" (no ROS in {layer(name)})")
            elif project(mod) and layer(mod) not in allowed | {layer(name)}:
                bad.append(where + f" ({layer(name)} may import {sorted(allowed)})")
    assert not bad, "\n".join(bad)
    seen = sum(not LAYERS[layer(n)][0] for n in MODULES if n not in PACKAGES)
    assert seen >= 30   # the test sees them


@pytest.mark.slow
@pytest.mark.parametrize("module", sorted(NODE_CLASSES))
def test_nodes_import_no_offline_simulator_and_no_scipy_integrate(module):
    code = (f"import sys, {module}; print(sorted(m for m in sys.modules if "
            "m.startswith(('lyapet_ros.offline', 'lyapet_ros.report', 'scipy.integrate'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]", out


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


def _names(node):
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


def test_the_event_rule_comparison_has_one_home():
    """eq. (alg1) is computed once: the margin W + sigma gamma(V) and its comparison with 0,
    in core/trigger.py; no other module compares W with sigma gamma(V)."""
    margins, compares = [], []
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add)
                    and isinstance(node.left, ast.Name) and node.left.id == "W"
                    and isinstance(node.right, ast.BinOp) and "sigma" in _names(node.right)):
                margins.append((name, node.lineno))
            if isinstance(node, ast.Compare) and {"W", "sigma"} <= _names(node):
                compares.append((name, node.lineno))
    assert [m for m, _ in margins] == [f"{LR}.core.trigger"] and not compares, \
        (margins, compares)
    fn = next(f for f in ast.walk(ast.parse(MODULES[f"{LR}.core.trigger"].read_text()))
              if isinstance(f, ast.FunctionDef) and f.name == "event_margin")
    assign = next(a for a in fn.body if isinstance(a, ast.Assign))
    ret = next(r for r in fn.body if isinstance(r, ast.Return))
    fires = ret.value.elts[1]
    assert isinstance(fires, ast.Compare) and isinstance(fires.ops[0], ast.GtE)
    assert fires.left.id == assign.targets[0].id and fires.comparators[0].value == 0.0


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_has_a_docstring(name):
    assert ast.get_docstring(ast.parse(MODULES[name].read_text())), name



@pytest.mark.parametrize("module", sorted(NODE_CLASSES))
def test_a_node_class_keeps_at_most_20_attributes(module):
    """Nodes are adapters: their logic lives in ROS-free classes (the books, the watch,
    the monitor loop), so a node keeps its settings, those objects and its endpoints."""
    tree = ast.parse(MODULES[module].read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef)
               and n.name == NODE_CLASSES[module])
    attrs = set()
    for node in ast.walk(cls):
        targets = (node.targets if isinstance(node, ast.Assign) else [node.target]
                   if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else [])
        attrs |= {e.attr for t in targets for e in ast.walk(t) if isinstance(e, ast.Attribute)
                  and isinstance(e.value, ast.Name) and e.value.id == "self"}
    assert 5 <= len(attrs) <= 20, sorted(attrs)
