"""The package's import graph has no cycle: every module under cleaning_cell/ is parsed (ast, not
imported), its imports of cleaning_cell modules resolved (absolute and relative, ``from pkg
import name`` to the submodule ``pkg.name`` when there is one, else to ``pkg``), and the graph
between those modules must be acyclic.

Both module-level and function-level imports count: a cycle closed by an import inside a
function still runs (Python only delays it), and it still ties the two modules together (the
``reachability`` <-> ``reach_iiwa`` / ``reach_puma`` cycle of December was one). Dynamic imports
(``importlib.import_module`` of a computed name: tools/msgdefs.py, of ROS message packages) are
not seen; there is none of a cleaning_cell module.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'cleaning_cell'


def module_names(root: Path, package: str = PACKAGE) -> dict[str, Path]:
    """Module name -> file, for every .py under ``root / package`` (a package is its
    __init__.py)."""
    names = {}
    for path in sorted((root / package).rglob('*.py')):
        parts = list(path.relative_to(root).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        names['.'.join(parts)] = path
    return names


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that module ``name`` (file ``path``) imports, anywhere in it."""
    is_package = path.name == '__init__.py'
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:                     # relative: from the module's own package up
                base = name.split('.') if is_package else name.split('.')[:-1]
                base = base[:len(base) - (node.level - 1)]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ''
            # `from pkg import sub` imports the submodule pkg.sub if there is one
            targets = [f'{module}.{a.name}' if f'{module}.{a.name}' in known else module
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:   # `import a.b.c` of a name inside a module
                target = target.rpartition('.')[0]
            if target and target != name:
                out.add(target)
    return out


def import_graph(root: Path = ROOT, package: str = PACKAGE) -> dict[str, set[str]]:
    """module -> the package's modules it imports."""
    names = module_names(root, package)
    known = set(names)
    return {name: imports_of(name, path, known) for name, path in names.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a -> b -> ... -> a) per strongly connected component with more than one
    module (Tarjan's algorithm, iterative), each starting at its smallest name."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            for w in children:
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
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        components.append(comp)
    return sorted(_cycle_in(graph, comp) for comp in components)


def _cycle_in(graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle through the smallest module of a strongly connected component (BFS)."""
    first = min(comp)
    parent = {first: None}
    queue = [first]
    for v in queue:
        for w in sorted(graph[v] & comp):
            if w == first:
                path = [v]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return path[::-1] + [first]
            if w not in parent:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f'no cycle through {first} in {sorted(comp)}')


def test_the_package_has_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 50 and 'cleaning_cell.core.kinematics.registry' in graph
    cycles = find_cycles(graph)
    assert not cycles, 'import cycles in cleaning_cell:\n' + '\n'.join(
        ' -> '.join(c) for c in cycles)


def test_the_graph_sees_what_the_modules_import():
    graph = import_graph()
    # module level, and function level (configured loads the setups' config layer lazily)
    assert 'cleaning_cell.core.kinematics.reachability' in graph[
        'cleaning_cell.core.kinematics.registry']
    assert 'cleaning_cell.settings.setups' in graph['cleaning_cell.configured']
    # `from cleaning_cell.core.geometry import parts` resolves to the module, not the package
    assert 'cleaning_cell.core.geometry.mesh' in graph['cleaning_cell.core.geometry.parts']
    # reachability.py imports neither robot module (the cycle removed in the re-layout)
    assert not {'cleaning_cell.core.kinematics.reach_iiwa',
                'cleaning_cell.core.kinematics.reach_puma'} & graph[
        'cleaning_cell.core.kinematics.reachability']


def test_a_cycle_is_found_and_named(tmp_path):
    """The check can fail: a package with a lazy (function-level) cycle and a relative one."""
    pkg = tmp_path / 'pkg'
    (pkg / 'sub').mkdir(parents=True)
    (pkg / '__init__.py').write_text('')
    (pkg / 'sub' / '__init__.py').write_text('')
    (pkg / 'a.py').write_text('from pkg.sub import b\n')
    (pkg / 'sub' / 'b.py').write_text('def f():\n    from pkg import a\n')
    (pkg / 'sub' / 'c.py').write_text('from . import d\n')
    (pkg / 'sub' / 'd.py').write_text('from .c import x\nimport pkg.a\n')
    graph = import_graph(tmp_path, 'pkg')
    assert graph['pkg.sub.d'] == {'pkg.sub.c', 'pkg.a'}
    assert find_cycles(graph) == [['pkg.a', 'pkg.sub.b', 'pkg.a'],
                                  ['pkg.sub.c', 'pkg.sub.d', 'pkg.sub.c']]
