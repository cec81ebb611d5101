"""Configuration files: YAML loading and field validation with errors that name file, field, value.

ROS-free. Nodes pass the path of a YAML file under ``config/`` (or the installed
``share/cleaning_cell/config``) and core code reads typed fields from it::

    cfg = load_config('cell.yaml')
    d = cfg.get_float('tool.tip_diameter', lo=0.001, hi=0.5)
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A config file or field is missing or invalid; the message names file, field, value."""


def package_root() -> Path:
    """The source checkout root (the folder holding ``config/``), or the installed share dir."""
    here = Path(__file__).resolve().parent
    src = here.parent / 'config'
    if src.is_dir():
        return here.parent
    try:  # installed by colcon: share/cleaning_cell/config
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415

        return Path(get_package_share_directory('cleaning_cell'))
    except Exception:  # pragma: no cover - only without a source tree and without ament
        return here.parent


def config_dir() -> Path:
    """The folder with the package's YAML files (``$CLEANING_CELL_CONFIG`` overrides)."""
    env = os.environ.get('CLEANING_CELL_CONFIG')
    return Path(env) if env else package_root() / 'config'


class Config:
    """A parsed YAML mapping plus the file it came from, with typed, validated getters.

    Field names are dotted paths (``'robots.cleaner.base_xyz'``).
    """

    def __init__(self, data: dict, source: str):
        if not isinstance(data, dict):
            raise ConfigError(f'{source}: top level must be a mapping, got {type(data).__name__}')
        self.data = data
        self.source = source

    def _err(self, field: str, msg: str) -> ConfigError:
        return ConfigError(f'{self.source}: field {field!r}: {msg}')

    def has(self, field: str) -> bool:
        node: Any = self.data
        for key in field.split('.'):
            if not isinstance(node, dict) or key not in node:
                return False
            node = node[key]
        return True

    def get(self, field: str, default: Any = ...) -> Any:
        node: Any = self.data
        for key in field.split('.'):
            if not isinstance(node, dict) or key not in node:
                if default is not ...:
                    return default
                raise self._err(field, 'missing')
            node = node[key]
        return node

    def section(self, field: str) -> Config:
        value = self.get(field)
        if not isinstance(value, dict):
            raise self._err(field, f'must be a mapping, got {value!r}')
        return Config(value, f'{self.source}[{field}]')

    def get_float(self, field: str, default: Any = ..., lo: float = -math.inf,
                  hi: float = math.inf) -> float:
        value = self.get(field, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._err(field, f'must be a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value) or not lo <= value <= hi:
            raise self._err(field, f'value {value!r} outside [{lo}, {hi}]')
        return value

    def get_int(self, field: str, default: Any = ..., lo: int = -(2 ** 62),
                hi: int = 2 ** 62) -> int:
        value = self.get(field, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._err(field, f'must be an integer, got {value!r}')
        if not lo <= value <= hi:
            raise self._err(field, f'value {value!r} outside [{lo}, {hi}]')
        return value

    def get_str(self, field: str, default: Any = ..., choices: Sequence[str] | None = None) -> str:
        value = self.get(field, default)
        if not isinstance(value, str):
            raise self._err(field, f'must be a string, got {value!r}')
        if choices is not None and value not in choices:
            raise self._err(field, f'value {value!r} not one of {list(choices)}')
        return value

    def get_bool(self, field: str, default: Any = ...) -> bool:
        value = self.get(field, default)
        if not isinstance(value, bool):
            raise self._err(field, f'must be true or false, got {value!r}')
        return value

    def get_vector(self, field: str, length: int, default: Any = ...) -> list[float]:
        value = self.get(field, default)
        if (not isinstance(value, (list, tuple)) or len(value) != length
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            raise self._err(field, f'must be a list of {length} numbers, got {value!r}')
        out = [float(v) for v in value]
        if not all(math.isfinite(v) for v in out):
            raise self._err(field, f'must be finite, got {value!r}')
        return out


def load_config(name_or_path: str | os.PathLike) -> Config:
    """Load a YAML file by path, or by bare name from :func:`config_dir`.

    Raises:
        ConfigError: the file is missing, unreadable, or not a YAML mapping.
    """
    path = Path(name_or_path)
    if not path.is_absolute() and not path.exists():
        path = config_dir() / path
    if not path.is_file():
        raise ConfigError(f'{path}: configuration file not found')
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None
    return Config(data if data is not None else {}, str(path))
