"""Process parameters for tests: config/process.yaml's (the one source of the defaults) with
some fields replaced."""
from cleaning_cell.config import load_config
from cleaning_cell.core.paths.oscillation import ProcessParameters
from cleaning_cell.settings.paths import process_from_config

BASE = process_from_config(load_config('process.yaml'))


def process(**values: object) -> ProcessParameters:
    """process.yaml's parameters with ``values`` replaced (validated: bad values raise
    ValueError)."""
    return BASE.with_values(**values)
