"""The package's import layers (docs/architecture.md): imports point one way and form no cycle.

Every ``import`` in src/usv_docking is read with ``ast``, function-local ones included
(they run too, only later). A module that imports ``a.b.c`` also runs ``a/__init__`` and
``a/b/__init__``, so those count as imported, except the importing module's own packages
(they are already running when it does).
"""

from __future__ import annotations

import ast
import os
from collections import defaultdict
from typing import Dict, Tuple

import pytest

pytestmark = pytest.mark.py38

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "src")
PKG = "usv_docking"

# Lowest first: a module imports from its own package, from any lower layer, never from a higher one,
# and never from another member of its own layer (members of a layer are peers, independent).
LAYERS = (
    ("geometry", ("usv_docking", "usv_docking.errors", "usv_docking.geometry")),
    ("models", ("usv_docking.dock_model", "usv_docking.dock_memory", "usv_docking.fisheye",
                "usv_docking.hostinfo", "usv_docking.loopback", "usv_docking.startup")),
    ("libraries", ("usv_docking.stm32", "usv_docking.control", "usv_docking.pbvs", "usv_docking.dataset")),
    ("viz", ("usv_docking.viz",)),
    ("sim", ("usv_docking.sim",)),
    ("loop", ("usv_docking.loop",)),
    ("ndpe", ("usv_docking.ndpe",)),
    # The catkin-generated interfaces (devel space, not in src/): for the ROS glue only.
    ("ros interfaces", ("usv_docking.msg", "usv_docking.srv", "usv_docking.cfg")),
    ("nodes", ("usv_docking.nodes", "usv_docking.fuzz")),
)

# Known violations, each with its reason. They may only go away: the test fails when an entry no
# longer happens, so a fixed one is taken off the list.
#: (importer, imported module) -> reason
ALLOWED_VIOLATIONS: Dict[Tuple[str, str], str] = {
}
#: The modules of one cycle (a strongly connected component), sorted -> reason. A cycle that loses
#: a module shows as a new one: replace the entry by the smaller set.
ALLOWED_CYCLES: Dict[Tuple[str, ...], str] = {
}

#: Modules that import first-party modules inside functions -> why. Everywhere else first-party
#: imports are at module level (heavy third-party packages, torch, cv2, matplotlib, tqdm, may be
#: imported inside a function, with a comment saying why).
ALLOWED_LOCAL: Dict[str, str] = {
    "usv_docking.nodes.trial": "usv_docking.msg needs a ROS install; the trial helpers run on Python 3.8 without one",
    "usv_docking.sim.simulation": "sim.render needs cv2, only for a simulation that renders images",
    # The lead's area (pbvs/, loop/) and ndpe/ (its own issue): not moved here.
    "usv_docking.ndpe.fit_keypoints": "ndpe (own issue): keypoint_estimator inside the CLI",
    "usv_docking.ndpe.train": "ndpe (own issue): dataset.store, dataset.torch_dataset inside functions",
}


def layer_of(module):
    """(index, layer name, member) of the layer that holds ``module``: the longest matching member."""
    best = None
    for i, (name, members) in enumerate(LAYERS):
        for m in members:
            # The root package holds only itself; its subpackages sit in their own layers.
            if (module == m or (m != PKG and module.startswith(m + "."))) and (best is None or len(m) > len(best[2])):
                best = (i, name, m)
    if best is None:
        raise AssertionError("%s is in no layer: add it to LAYERS in %s" % (module, __file__))
    return best


def source_modules():
    """{module name: (path, is_package)} for every .py file under src/usv_docking."""
    mods = {}
    for dirpath, dirnames, filenames in os.walk(os.path.join(SRC, PKG)):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
        for f in sorted(filenames):
            if not f.endswith(".py"):
                continue
            parts = os.path.relpath(os.path.join(dirpath, f), SRC)[:-3].split(os.sep)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            mods[".".join(parts)] = (os.path.join(dirpath, f), is_pkg)
    return mods


def _in_function(node, parents):
    while node in parents:
        node = parents[node]
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            return True
    return False


def _in_type_checking(node, parents):
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.dump(node.test):
            return True
    return False


def imports_of(module, path, is_pkg, known):
    """[(imported module, line, runs, local)] for every first-party import in one file.

    ``runs`` is False for imports under ``if TYPE_CHECKING:``, which count for layers but
    not for cycles; ``local``: the import is inside a function.
    """
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read(), path)
    parents = {c: n for n in ast.walk(tree) for c in ast.iter_child_nodes(n)}
    package = module if is_pkg else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            # `from pkg import mod` imports the module pkg.mod; any other name comes from pkg itself.
            subs = [target + "." + a.name for a in node.names if target + "." + a.name in known]
            targets = subs + ([target] if len(subs) < len(node.names) else [])
        else:
            continue
        runs = not _in_type_checking(node, parents)
        local = _in_function(node, parents)
        for t in targets:
            if t != PKG and not t.startswith(PKG + "."):
                continue
            if t != module:
                found.append((t, node.lineno, runs, local))
            # Importing a.b.c runs a and a.b first: those that are not the importer's own
            # packages (already running) are imported too.
            parts = t.split(".")
            for k in range(1, len(parts)):
                name = ".".join(parts[:k])
                if name != module and not module.startswith(name + "."):
                    found.append((name, node.lineno, runs, local))
    return found


def import_graph():
    """The modules, and {importer: {imported: [lines]}} of every import, of those that run, of
    those inside functions and of those that run when the module is imported (not in a function)."""
    mods = source_modules()
    every, running, local, top = defaultdict(dict), defaultdict(dict), defaultdict(dict), defaultdict(dict)
    for module, (path, is_pkg) in mods.items():
        for target, line, runs, in_function in imports_of(module, path, is_pkg, mods):
            every[module].setdefault(target, []).append(line)
            if runs:
                running[module].setdefault(target, []).append(line)
            if in_function:
                local[module].setdefault(target, []).append(line)
            elif runs:
                top[module].setdefault(target, []).append(line)
    return mods, every, running, local, top


def imported_with(module, top):
    """Every module that importing ``module`` runs (its module-level imports, transitively)."""
    seen, todo = set(), [module]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(top.get(m, ()))
    return seen


def layer_violations(every):
    """{(importer, imported): why} for each import up the layers or between two peers of a layer."""
    found = {}
    for importer, targets in every.items():
        li, lname, lmember = layer_of(importer)
        for target, lines in targets.items():
            ti, tname, tmember = layer_of(target)
            if ti > li or (ti == li and tmember != lmember):
                found[(importer, target)] = "%s (%s, line %s) imports %s (%s%s)" % (
                    importer, lname, ",".join(map(str, sorted(lines))), target, tname,
                    ", a peer in the same layer" if ti == li else ", a higher layer")
    return found


def cycles(graph):
    """Every strongly connected component of more than one module, as a sorted tuple (Tarjan)."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    nodes = sorted(set(graph) | {t for ts in graph.values() for t in ts})

    def visit(root):
        # Iterative, so a deep graph cannot hit the recursion limit.
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(tuple(sorted(comp)))

    for n in nodes:
        if n not in index:
            visit(n)
    return set(out)


def _describe_cycle(comp, graph):
    members = set(comp)
    return "; ".join("%s -> %s (line %s)" % (a, b, ",".join(map(str, graph[a][b])))
                     for a in comp for b in sorted(graph.get(a, ())) if b in members)


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_every_module_is_in_a_layer(graph):
    mods, every, _, _, _ = graph
    for m in set(mods) | {t for ts in every.values() for t in ts}:
        layer_of(m)


def test_no_import_points_up_the_layers(graph):
    _, every, _, _, _ = graph
    found = layer_violations(every)
    new = {k: v for k, v in found.items() if k not in ALLOWED_VIOLATIONS}
    assert not new, "imports up the layers (docs/architecture.md):\n" + "\n".join(sorted(new.values()))
    stale = sorted(set(ALLOWED_VIOLATIONS) - set(found))
    assert not stale, "allowlisted in ALLOWED_VIOLATIONS but no longer imported, remove: %s" % stale


def test_no_import_cycle(graph):
    _, _, running, _, _ = graph
    found = cycles(running)
    new = found - set(ALLOWED_CYCLES)
    assert not new, "import cycles:\n" + "\n".join(_describe_cycle(c, running) for c in sorted(new))
    stale = sorted(set(ALLOWED_CYCLES) - found)
    assert not stale, "allowlisted in ALLOWED_CYCLES but no longer a cycle, remove: %s" % stale


def test_first_party_imports_are_at_module_level(graph):
    _, _, _, local, _ = graph
    found = {m for m, targets in local.items() if targets}
    new = sorted(found - set(ALLOWED_LOCAL))
    assert not new, "first-party imports inside functions (move them to the top):\n" + "\n".join(
        "%s: %s" % (m, ", ".join("%s (line %s)" % (t, ",".join(map(str, ls))) for t, ls in sorted(local[m].items())))
        for m in new)
    stale = sorted(set(ALLOWED_LOCAL) - found)
    assert not stale, "allowlisted in ALLOWED_LOCAL but no longer imports inside a function, remove: %s" % stale


#: The nodes that run on the boat: the docking stack, the data logger, the remembered-dock baseline, the dock CLI.
BOAT_NODES = ("usv_docking.nodes.controller", "usv_docking.nodes.pbvs", "usv_docking.nodes.ndpe",
              "usv_docking.nodes.data_logger", "usv_docking.nodes.remembered_dock", "usv_docking.nodes.dock_client")


@pytest.mark.parametrize("node", BOAT_NODES)
def test_what_runs_on_the_boat_does_not_import_the_simulator(graph, node):
    mods, _, _, _, top = graph
    assert node in mods
    sim = sorted(m for m in imported_with(node, top) if layer_of(m)[1] in ("sim", "loop"))
    assert not sim, "%s imports %s when it starts" % (node, ", ".join(sim))


# The checker itself, on small made-up graphs, so that a broken checker cannot pass silently.

def test_the_checker_finds_layer_violations_and_cycles(tmp_path):
    assert layer_of("usv_docking.sim.explorer")[1:] == ("sim", "usv_docking.sim")
    assert layer_of("usv_docking.geometry")[1] == "geometry"
    up = layer_violations({"usv_docking.pbvs.core": {"usv_docking.sim.world": [3], "usv_docking.geometry": [2],
                                                   "usv_docking.control.pid": [4], "usv_docking.pbvs.config": [5]},
                         "usv_docking.nodes.pbvs": {"usv_docking.pbvs.core": [5], "usv_docking.msg": [6]}})
    # Up (pbvs -> sim) and between peers (pbvs -> control); down and within a package are fine.
    assert sorted(up) == [("usv_docking.pbvs.core", "usv_docking.control.pid"),
                          ("usv_docking.pbvs.core", "usv_docking.sim.world")]
    with pytest.raises(AssertionError, match="in no layer"):
        layer_of("usv_docking.newpackage")
    g = {"a": {"b": [1]}, "b": {"c": [1]}, "c": {"a": [1]}, "d": {"a": [1]}, "e": {"e": [1]}}
    assert cycles(g) == {("a", "b", "c")}
    assert cycles({"a": {"b": [1]}, "b": {}}) == set()
    assert imported_with("a", {"a": {"b": [1]}, "b": {"c": [2]}, "d": {"a": [1]}}) == {"a", "b", "c"}


def test_the_checker_reads_local_relative_and_package_imports(tmp_path):
    pkg = tmp_path / "usv_docking" / "pbvs"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    src = ("from . import core\n"
           "from ..sim.world import World\n"
           "import numpy\n"
           "def f():\n"
           "    from usv_docking.geometry import Pose2D\n"
           "from typing import TYPE_CHECKING\n"
           "if TYPE_CHECKING:\n"
           "    from usv_docking.ndpe import infer\n")
    (pkg / "x.py").write_text(src)
    known = {"usv_docking.pbvs.core": None, "usv_docking.ndpe.infer": None}
    found = imports_of("usv_docking.pbvs.x", str(pkg / "x.py"), False, known)
    assert ("usv_docking.pbvs.core", 1, True, False) in found
    assert ("usv_docking.sim", 2, True, False) in found and ("usv_docking.sim.world", 2, True, False) in found
    assert ("usv_docking.geometry", 5, True, True) in found
    assert ("usv_docking.ndpe.infer", 8, False, False) in found
    # Its own packages are running already: reaching a sibling does not import them again.
    assert not [f for f in found if f[0] in ("usv_docking", "usv_docking.pbvs")]
    # Names taken from the package itself do depend on its __init__.
    found = imports_of("usv_docking.pbvs.y", str(pkg / "x.py"), False, {})
    assert ("usv_docking.pbvs", 1, True, False) in found
