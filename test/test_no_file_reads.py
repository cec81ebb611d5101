"""Configuration at the edge: ``core/`` and ``sim/`` read no configuration file. They take values
and dataclasses (they import no config layer either: test_layers); only the config layer
(``cleaning_cell/config.py``, ``cleaning_cell/settings/``, ``cleaning_cell/configured.py``) and
the entry points (nodes, tools, the job, benches) load and parse ``config/*.yaml``.

Every module under core/ and sim/ is parsed (ast, not imported). Forbidden anywhere in it:
``load_config`` / ``config_dir`` (imported or called) and YAML loading (``yaml.load``,
``safe_load``, ``full_load``). Forbidden outside the allow-list below: any other file read
(``open(...)``, ``.open(...)``, ``.read_text()``, ``.read_bytes()``, ``np.load``, ``json.load``,
``o3d.io.read_*``). The allow-list holds the modules whose job is a data file, never a config
file, each with the reason.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ('cleaning_cell/core', 'cleaning_cell/sim')

CONFIG_NAMES = {'load_config', 'config_dir'}
YAML_LOADS = {'load', 'safe_load', 'full_load', 'unsafe_load', 'load_all', 'safe_load_all'}
READ_METHODS = {'read_text', 'read_bytes', 'open'}
READ_FUNCTIONS = {('np', 'load'), ('numpy', 'load'), ('json', 'load'),
                  ('io', 'read_triangle_mesh'),
                  ('io', 'read_point_cloud')}

#: module -> why it may read a (data, not configuration) file
DATA_READERS = {
    'cleaning_cell/core/geometry/mesh.py': 'mesh files (STL/OBJ/PLY): the part geometry',
    'cleaning_cell/core/geometry/parts.py': 'a prepared part folder (mesh.ply, stain.npy, '
                                            'part.json) and a parts.yaml entry\'s mesh file',
    'cleaning_cell/core/motion/collision.py': 'the arms\' URDF (collision geometry)',
    'cleaning_cell/core/perception/observation.py': 'its own saved state (resume)',
    'cleaning_cell/core/job/sequencer.py': 'the job\'s state file (resume)',
    'cleaning_cell/core/params/campaign.py': 'the campaign\'s results file (resume)',
    'cleaning_cell/sim/cell.py': 'the sim driver\'s state file (paint, joints; resume)',
}


def modules() -> list[Path]:
    return sorted(p for layer in LAYERS for p in (ROOT / layer).rglob('*.py'))


def config_reads(tree: ast.AST) -> list[str]:
    """Uses of the config loader or of a YAML load in the parsed module."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == 'cleaning_cell.config':
            found += [f'line {node.lineno}: imports {a.name}' for a in node.names
                      if a.name in CONFIG_NAMES]
        elif isinstance(node, ast.Name) and node.id in CONFIG_NAMES:
            found.append(f'line {node.lineno}: {node.id}')
        elif (isinstance(node, ast.Attribute) and node.attr in YAML_LOADS
              and isinstance(node.value, ast.Name) and node.value.id == 'yaml'):
            found.append(f'line {node.lineno}: yaml.{node.attr}')
    return found


def file_reads(tree: ast.AST) -> list[str]:
    """Calls that read a file: open(), x.open(), x.read_text(), np.load, json.load, ..."""
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        if isinstance(f, ast.Name) and f.id == 'open':
            found.append(f'line {node.lineno}: open()')
        elif isinstance(f, ast.Attribute):
            owner = f.value.id if isinstance(f.value, ast.Name) else (
                f.value.attr if isinstance(f.value, ast.Attribute) else '')
            if (owner, f.attr) in READ_FUNCTIONS:
                found.append(f'line {node.lineno}: {owner}.{f.attr}()')
            elif f.attr in READ_METHODS and owner != 'os':     # os.open(os.devnull): a redirect
                found.append(f'line {node.lineno}: .{f.attr}()')
    return found


@pytest.mark.parametrize('path', modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_core_and_sim_read_no_configuration(path):
    tree = ast.parse(path.read_text(), str(path))
    assert config_reads(tree) == [], (
        f'{path.relative_to(ROOT)} reads configuration; take a Config or values and load the '
        'file in the config layer (cleaning_cell/configured.py) or the entry point')


@pytest.mark.parametrize('path', modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_only_data_readers_read_files(path):
    rel = str(path.relative_to(ROOT))
    reads = file_reads(ast.parse(path.read_text(), str(path)))
    if rel in DATA_READERS:
        assert reads, f'{rel} is allow-listed ({DATA_READERS[rel]}) but reads nothing: drop it'
    else:
        assert reads == [], f'{rel} reads a file: {reads}'


def test_the_checks_see_a_config_read_and_a_file_read():
    src = ('from cleaning_cell.config import Config, load_config\nimport yaml\n'
           'def f(p):\n    c = load_config("cell.yaml")\n    d = yaml.safe_load(p.read_text())\n'
           '    with open(p) as fh:\n        return np.load(fh), json.load(fh), c, d\n')
    tree = ast.parse(src)
    assert config_reads(tree) == ['line 1: imports load_config', 'line 4: load_config',
                                  'line 5: yaml.safe_load']
    assert file_reads(tree) == ['line 5: .read_text()', 'line 6: open()', 'line 7: np.load()',
                                'line 7: json.load()']
