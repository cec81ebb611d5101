"""Static checks of the package layout: the layers' import rules (core/ and sim/ never import ROS;
core/ is subpackages by the method's parts, each importing only lower floors), package.xml,
the README's interface documentation. The import graph's cycles: test_import_cycles.py."""
import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROS_MODULE = re.compile(r'^(rclpy|[a-z_]+_msgs|std_srvs|rcl_interfaces|builtin_interfaces)\b')


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mods.add(node.module)
    return mods


@pytest.mark.parametrize('layer', ['core', 'sim'])
def test_core_and_sim_never_import_ros(layer):
    offenders = {str(p.relative_to(ROOT)): sorted(m for m in imported_modules(p)
                                                  if ROS_MODULE.match(m))
                 for p in (ROOT / 'cleaning_cell' / layer).rglob('*.py')}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f'ROS imports in cleaning_cell/{layer}: {offenders}'


def test_core_never_imports_nodes_or_sim():
    bad = {}
    for p in (ROOT / 'cleaning_cell' / 'core').rglob('*.py'):
        mods = [m for m in imported_modules(p)
                if m.startswith(('cleaning_cell.nodes', 'cleaning_cell.sim',
                                 'cleaning_cell.conversions', 'cleaning_cell.qos',
                                 'cleaning_cell.tools', 'cleaning_cell.inprocess',
                                 'cleaning_cell.job', 'cleaning_cell.report',
                                 'cleaning_cell.bridge'))]
        if mods:
            bad[str(p.relative_to(ROOT))] = mods
    assert not bad, f'core imports a higher layer: {bad}'


CONFIG_LAYER = ('cleaning_cell.config', 'cleaning_cell.configured', 'cleaning_cell.settings')


@pytest.mark.parametrize('layer', ['core', 'sim'])
def test_core_and_sim_never_import_the_config_layer(layer):
    """Configuration at the edge: core/ and sim/ take values and dataclasses; only the config
    layer (config.py, configured.py, settings/) parses config files, at any import level."""
    bad = {}
    for p in (ROOT / 'cleaning_cell' / layer).rglob('*.py'):
        mods = [m for m in imported_modules(p)
                if m in CONFIG_LAYER or m.startswith(tuple(c + '.' for c in CONFIG_LAYER))]
        tree = ast.parse(p.read_text(), str(p))
        mods += [f'cleaning_cell.{a.name}' for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module == 'cleaning_cell'
                 for a in node.names if f'cleaning_cell.{a.name}' in CONFIG_LAYER]
        if mods:
            bad[str(p.relative_to(ROOT))] = sorted(mods)
    assert not bad, f'cleaning_cell/{layer} imports the config layer: {bad}'


# core/ by the method's parts (README "Layout"), bottom floor first: a subpackage imports only
# subpackages of lower floors (and files.py); peers on a floor not each other.
CORE_FLOORS = [{'geometry'}, {'kinematics'}, {'motion', 'paths', 'perception'}, {'setups'},
               {'job'}, {'params'}]


def test_core_is_subpackages_by_the_method_parts_each_naming_its_section():
    core = ROOT / 'cleaning_cell' / 'core'
    flat = sorted(p.name for p in core.glob('*.py') if p.name != '__init__.py')
    assert not flat, f'flat modules in core/ (put each in its subpackage): {flat}'
    subs = {p.name for p in core.iterdir() if (p / '__init__.py').is_file()}
    assert subs == set().union(*CORE_FLOORS), subs
    for sub in sorted(subs):
        init = core / sub / '__init__.py'
        tree = ast.parse(init.read_text())
        doc = ast.get_docstring(tree) or ''
        assert '§' in doc, f'{init}: the docstring names no paper section'
        assert not imported_modules(init), f'{init}: keep the package __init__ free of imports'


def test_core_subpackages_import_only_lower_floors():
    floor = {sub: k for k, subs in enumerate(CORE_FLOORS) for sub in subs}
    bad = []
    for sub, k in sorted(floor.items()):
        for p in sorted((ROOT / 'cleaning_cell' / 'core' / sub).rglob('*.py')):
            for m in sorted(imported_modules(p)):
                parts = m.split('.')
                if parts[:2] == ['cleaning_cell', 'core'] and len(parts) > 2 \
                        and parts[2] != sub and floor.get(parts[2], len(CORE_FLOORS)) >= k:
                    bad.append(f'{p.relative_to(ROOT)} imports {m}')
    assert not bad, 'a core subpackage imports its own floor or one above:\n' + '\n'.join(bad)


def test_package_xml_is_format_3_with_the_runtime_dependencies():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / 'package.xml'))
    assert pkg.package_format == 3 and pkg.name == 'cleaning_cell'
    deps = {d.name for d in pkg.exec_depends}
    for need in ['rclpy', 'std_msgs', 'geometry_msgs', 'sensor_msgs', 'shape_msgs',
                 'trajectory_msgs', 'nav_msgs', 'visualization_msgs', 'diagnostic_msgs',
                 'std_srvs', 'rcl_interfaces', 'python3-numpy', 'python3-scipy']:
        assert need in deps, need
    assert pkg.get_build_type() == 'ament_python'


def test_every_topic_and_service_of_a_node_is_in_the_readme():
    pat = re.compile(r"create_(?:publisher|subscription|service|client)\(\s*[\w.]+\s*,\s*"
                     r"f?['\"]([^'\"]+)['\"]")
    readme = (ROOT / 'README.md').read_text()
    missing = set()
    for p in (ROOT / 'cleaning_cell' / 'nodes').glob('*.py'):
        for name in pat.findall(p.read_text()):
            # an f-string placeholder ({arm}, {driver}) stands for any documented name
            parts = re.split(r'\{[^}]*\}', name.lstrip('~/'))
            rx = r'[\w<>]+'.join(re.escape(x) for x in parts)
            if not re.search(rx, readme):
                missing.add(f'{p.name}: {name}')
    assert not missing, f'undocumented in README.md: {sorted(missing)}'
