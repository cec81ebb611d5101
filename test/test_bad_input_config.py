"""Config files offered as ROS parameter files (issue 17): every `--params-file` the README
shows is a file in `<node>: ros__parameters:` form, and the README shows the installed path."""
import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_every_params_file_the_readme_offers_is_one():
    readme = (ROOT / 'README.md').read_text()
    offered = set(re.findall(r'--params-file\s+\S*?config/([\w.<>]+\.yaml)', readme))
    assert offered, 'the README offers no parameter file'
    assert '<file>.yaml' not in offered          # never "any config file"
    for name in sorted(offered):
        data = yaml.safe_load((ROOT / 'config' / name).read_text())
        assert isinstance(data, dict) and data, name
        for node, section in data.items():
            assert isinstance(section, dict) and list(section) == ['ros__parameters'], (
                f'config/{name}: {node!r} is not "<node>: ros__parameters:"')
    assert '$(ros2 pkg prefix --share cleaning_cell)/config/planner.yaml' in readme


def test_the_other_config_files_are_said_not_to_be_parameter_files():
    readme = (ROOT / 'README.md').read_text()
    for path in sorted((ROOT / 'config').glob('*.yaml')):
        data = yaml.safe_load(path.read_text()) or {}
        is_params = all(isinstance(v, dict) and 'ros__parameters' in v for v in data.values())
        if not is_params:
            assert f'`{path.name}`' in readme.split('**Parameter files.**')[1][:2000], path.name
