"""Plan a catalogue of parts: one setup plan per part and a summary table, on the candidate
executor of planner.yaml (or the command line's); resumable.

    python -m cleaning_cell.tools.plan_parts --parts saddle_panel,elliptic_dome --out plans
    python -m cleaning_cell.tools.plan_parts --folder out/parts --out plans      # prepared parts
    python -m cleaning_cell.tools.plan_parts --list catalogue.yaml --out plans \\
        --executor dask --scheduler tcp://planner-host:8786

A catalogue YAML is ``parts:`` a list of parts.yaml names or ``{name: N, folder: DIR}``
(a prepare_part folder; relative to the YAML's folder). Each part is planned from its
ground-truth stain (every stained face a patch) with the planner.yaml settings (``--set
key=value`` overrides one, e.g. ``--set search.time_limit=120``). Every plan is written to
``OUT/plans/<name>.json`` as soon as it is done (atomically), with a hash of its inputs (mesh,
stain, planner settings; not the executor); a part whose plan file has the same hash is not
planned again, so the same command goes on after a crash. ``OUT/summary.md`` and
``summary.csv`` (setups, plan time T, proved optimal or gap, wall time per part) are rewritten
after each part. Exit 0 when every part is planned, 2 on bad input (one line).
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from cleaning_cell.config import Config, ConfigError, load_config
from cleaning_cell.core.geometry.mesh import MeshError
from cleaning_cell.files import atomic_write

SECTION = 'setup_planner.ros__parameters'
FORMAT = 1


@dataclass(frozen=True)
class Entry:
    """One part of the catalogue: a parts.yaml name, or a prepared folder."""

    name: str
    folder: Path | None = None


def catalogue(parts: str, folder: str, listing: str) -> list[Entry]:
    """The catalogue from exactly one of ``--parts``, ``--folder``, ``--list``."""
    given = [bool(parts), bool(folder), bool(listing)]
    if sum(given) != 1:
        raise ConfigError('plan_parts: give exactly one of --parts, --folder, --list')
    if parts:
        entries = [Entry(n.strip()) for n in parts.split(',') if n.strip()]
    elif folder:
        root = Path(folder)
        if not root.is_dir():
            raise ConfigError(f'{root}: --folder is not a folder')
        entries = [Entry(d.name, d) for d in sorted(root.iterdir())
                   if (d / 'part.json').is_file()]
        if not entries:
            raise ConfigError(f'{root}: no prepared part folder (with part.json) in it')
    else:
        entries = _read_list(Path(listing))
    names = [e.name for e in entries]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f'plan_parts: part names must be unique, {dup} given twice')
    if not entries:
        raise ConfigError('plan_parts: the catalogue is empty')
    return entries


def _read_list(path: Path) -> list[Entry]:
    cfg = load_config(path.resolve())
    items = cfg.get('parts')
    if not isinstance(items, list):
        raise ConfigError(f'{cfg.source}: field \'parts\': must be a list of part names or '
                          f'{{name, folder}} mappings, got {items!r}')
    out = []
    for k, item in enumerate(items):
        if isinstance(item, str):
            out.append(Entry(item))
        elif (isinstance(item, dict) and isinstance(item.get('name'), str)
              and isinstance(item.get('folder'), str)):
            out.append(Entry(item['name'], (path.parent / item['folder']).resolve()))
        else:
            raise ConfigError(f'{cfg.source}: field \'parts[{k}]\': must be a part name or '
                              f'{{name: ..., folder: ...}}, got {item!r}')
    return out


def planner_config(config_file: str, sets: list[str]) -> Config:
    """The planner section of ``config_file`` with the ``--set key=value`` overrides (values
    read as YAML) applied; an unknown key is refused naming it."""
    cfg = load_config(config_file).section(SECTION)
    data = json.loads(json.dumps(cfg.data))
    for item in sets:
        key, sep, text = item.partition('=')
        if not sep or not key:
            raise ConfigError(f'plan_parts: --set {item!r}: expected key=value')
        if not cfg.has(key):
            raise ConfigError(f'{cfg.source}: field {key!r} (from --set): no such field')
        node = data
        *head, last = key.split('.')
        for h in head:
            node = node[h]
        node[last] = yaml.safe_load(text)
    return Config(data, f'{cfg.source} with --set' if sets else cfg.source)


def input_hash(mesh, stain: np.ndarray, planner: Config) -> str:
    """sha1 of what a plan depends on: the mesh, the stain, the planner settings (the
    executor excluded: it does not change the plan)."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(stain, dtype=np.int64).tobytes())
    settings = {k: v for k, v in planner.data.items() if k != 'executor'}
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()


def plan_record(entry: Entry, plan, planner, part, digest: str, wall: float,
                executor: str) -> dict:
    """What OUT/plans/<name>.json holds."""
    ids = part.patch_ids
    setups = []
    for k in range(plan.n_setups):
        mine = plan.assignment == k
        setups.append({'sample': plan.samples[k].tolist(), 'T_world_part': plan.poses[k].tolist(),
                       'passes': int(plan.passes[k]), 'patch_ids': ids[mine].tolist()})
    return {
        'schema': 'cleaning_cell/part_plan', 'version': FORMAT, 'part': entry.name,
        'source': str(entry.folder) if entry.folder else 'parts.yaml', 'input_hash': digest,
        'faces': int(part.mesh.n_faces), 'patches': int(ids.size),
        'stained_area_m2': float(part.areas.sum()), 'setups': setups,
        'n_setups': plan.n_setups, 'cost_s': plan.cost, 'setup_time_s': plan.setup_time,
        'contact_time_s': plan.contact_time, 'reposition_time_s': plan.reposition_time,
        'solver': plan.solver, 'proved_optimal': bool(plan.proved), 'gap': float(plan.gap),
        'lower_bound_s': float(plan.lower_bound),
        'uncoverable_ids': ids[plan.uncoverable].tolist(),
        'uncoverable_area_m2': float(plan.uncoverable_area), 'n_rfc': int(plan.n_rfc),
        'n_candidates': int(plan.n_candidates), 'sampling_s': float(planner.sampling_time),
        'wall_s': wall, 'executor': executor, 'summary': plan.summary(),
        'notes': list(plan.notes),
    }


def _write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=1, allow_nan=True).encode()
    atomic_write(path, lambda f: f.write(text))


COLUMNS = ['part', 'faces', 'patches', 'setups', 'T_s', 'optimality', 'uncoverable_cm2',
           'n_rfc', 'wall_s', 'executor']


def summary_rows(records: list[dict]) -> list[dict]:
    rows = []
    for r in records:
        rows.append({'part': r['part'], 'faces': r['faces'], 'patches': r['patches'],
                     'setups': r['n_setups'], 'T_s': f'{r["cost_s"]:.1f}',
                     'optimality': ('proved optimal' if r['proved_optimal']
                                    else f'gap {r["gap"]:.2%}'),
                     'uncoverable_cm2': f'{r["uncoverable_area_m2"] * 1e4:.2f}',
                     'n_rfc': r['n_rfc'], 'wall_s': f'{r["wall_s"]:.1f}',
                     'executor': r['executor']})
    return rows


def write_summary(out: Path, records: list[dict], pending: list[str]) -> None:
    rows = summary_rows(records)
    buf = io.StringIO()
    w = csv.DictWriter(buf, COLUMNS, lineterminator='\n')
    w.writeheader()
    w.writerows(rows)
    csv_text = buf.getvalue().encode()
    atomic_write(out / 'summary.csv', lambda f: f.write(csv_text))
    md = ['# Setup plans', '',
          'T = plan time (setups + contact + repositioning, s); wall = planning wall time.', '',
          '| ' + ' | '.join(COLUMNS) + ' |', '|' + '---|' * len(COLUMNS)]
    md += ['| ' + ' | '.join(str(r[c]) for c in COLUMNS) + ' |' for r in rows]
    if pending:
        md += ['', f'Not planned yet: {", ".join(pending)}.']
    md_text = ('\n'.join(md) + '\n').encode()
    atomic_write(out / 'summary.md', lambda f: f.write(md_text))


def make_planner(planner_cfg: Config, cell: Config):
    """The setup planner of these settings (a fresh one per part: its candidates cache is
    per part)."""
    from cleaning_cell.configured import load_process  # noqa: PLC0415
    from cleaning_cell.settings.setups import setup_planner  # noqa: PLC0415

    return setup_planner(planner_cfg, cell, load_process().speed)


def load_part(entry: Entry):
    from cleaning_cell.configured import build_part  # noqa: PLC0415
    from cleaning_cell.core.geometry.parts import load_prepared_part  # noqa: PLC0415

    return load_prepared_part(entry.folder) if entry.folder else build_part(entry.name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--parts', default='', help='comma-separated parts.yaml names')
    ap.add_argument('--folder', default='', help='a folder of prepare_part folders')
    ap.add_argument('--list', default='', help='a catalogue YAML (parts: [...])')
    ap.add_argument('--out', required=True, help='output folder')
    ap.add_argument('--config', default='planner.yaml', help='planner YAML')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='override a planner.yaml field (repeatable)')
    ap.add_argument('--executor', default='', help='serial | processes | dask '
                    '(default planner.yaml executor.kind)')
    ap.add_argument('--workers', type=int, default=None)
    ap.add_argument('--scheduler', default=None, help='dask scheduler, tcp://host:8786')
    a = ap.parse_args(argv)
    sets = list(a.set)
    if a.executor:
        sets.append(f'executor.kind={a.executor}')
    if a.workers is not None:
        sets.append(f'executor.workers={a.workers}')
    if a.scheduler is not None:
        sets.append(f'executor.scheduler={a.scheduler}')
    try:
        entries = catalogue(a.parts, a.folder, a.list)
        planner_cfg = planner_config(a.config, sets)
        from cleaning_cell.core.setups.setup_planning import part_from_stain  # noqa: PLC0415
        from cleaning_cell.settings.setups import executor_settings_from_config  # noqa: PLC0415

        exec_settings = executor_settings_from_config(planner_cfg)
        cell = load_config('cell.yaml')
        make_planner(planner_cfg, cell)                    # every planner field checked now
        parts = {e.name: load_part(e) for e in entries}
    except (ConfigError, MeshError, ValueError) as exc:
        print(f'plan_parts: {exc}', file=sys.stderr, flush=True)
        return 2
    from cleaning_cell.core.setups.candidate_executor import make_executor  # noqa: PLC0415

    out = Path(a.out)
    (out / 'plans').mkdir(parents=True, exist_ok=True)
    records: dict[str, dict] = {}
    with make_executor(exec_settings) as executor:
        where = executor.describe()
        print(f'plan_parts: {len(entries)} parts, candidates evaluated by {where}', flush=True)
        for k, e in enumerate(entries):
            prepared = parts[e.name]
            digest = input_hash(prepared.mesh, prepared.stain, planner_cfg)
            path = out / 'plans' / f'{e.name}.json'
            old = _read_plan(path)
            if old is not None and old.get('input_hash') == digest:
                records[e.name] = old
                print(f'plan_parts: {e.name}: already planned ({path}), not planned again',
                      flush=True)
            else:
                if old is not None:
                    print(f'plan_parts: {e.name}: inputs changed since {path}, planning again',
                          flush=True)
                part = part_from_stain(prepared.mesh, prepared.stain)
                planner = make_planner(planner_cfg, cell)
                planner.executor = executor
                t0 = time.perf_counter()
                plan = planner.plan(part)
                wall = time.perf_counter() - t0
                records[e.name] = plan_record(e, plan, planner, part, digest, wall, where)
                _write_json(path, records[e.name])
                print(f'plan_parts: {e.name}: planned in {wall:.1f} s: {plan.summary()}',
                      flush=True)
            write_summary(out, [records[x.name] for x in entries if x.name in records],
                          [x.name for x in entries[k + 1:]])
    print(f'plan_parts: wrote {out / "summary.md"} and {out / "summary.csv"}', flush=True)
    return 0


def _read_plan(path: Path) -> dict | None:
    """The plan file at ``path``, or None if there is none (or it is not a plan file)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get('version') == FORMAT else None


if __name__ == '__main__':
    sys.exit(main())
