"""plan_parts: three built-in parts planned into one plan file each and a summary table; killed
after the first part, the same command resumes without planning that part again."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cleaning_cell.tools.plan_parts import main

ROOT = Path(__file__).resolve().parents[1]
PARTS = ['saddle_panel', 'elliptic_dome', 'demo_bowl_single']
QUICK = ['--set', 'sampling.method=fine_uniform', '--set', 'sampling.fine_step=0.5',
         '--set', 'sampling.fine_step_deg=120', '--set', 'search.confirm=none']


def command(out: Path, *extra: str) -> list[str]:
    return [sys.executable, '-m', 'cleaning_cell.tools.plan_parts', '--parts', ','.join(PARTS),
            '--out', str(out), *QUICK, *extra]


def wait_for(cond, timeout: float, what: str, proc=None):
    t0 = time.monotonic()
    while not cond():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f'plan_parts ended ({proc.returncode}) before {what}')
        if time.monotonic() - t0 > timeout:
            pytest.fail(f'no {what} within {timeout} s')
        time.sleep(0.05)


@pytest.mark.slow
def test_plan_parts_writes_the_table_and_resumes_after_a_kill(tmp_path):
    out = tmp_path / 'plans'
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log1 = open(tmp_path / 'run1.log', 'w')
    proc = subprocess.Popen(command(out), cwd=ROOT, env=env, stdout=log1,
                            stderr=subprocess.STDOUT)
    first = out / 'plans' / f'{PARTS[0]}.json'
    try:
        wait_for(first.exists, 300, 'first plan file', proc)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    log1.close()
    done_before = {p.stem for p in (out / 'plans').glob('*.json')}
    assert PARTS[0] in done_before and len(done_before) < 3
    stat = first.stat()
    record = json.loads(first.read_text())
    assert record['part'] == PARTS[0] and record['n_setups'] >= 1
    assert record['setups'][0]['patch_ids'] and record['patches'] == 600
    assert not list((out / 'plans').glob('.*.tmp'))       # no half-written file left

    # the restart, on two local worker processes: part 1 is not planned again
    run2 = subprocess.run(command(out, '--executor', 'processes', '--workers', '2'), cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=600)
    assert run2.returncode == 0, run2.stderr[-2000:]
    lines = run2.stdout.splitlines()
    assert f'plan_parts: {PARTS[0]}: already planned ({first}), not planned again' in lines
    assert not any(line.startswith(f'plan_parts: {PARTS[0]}: planned') for line in lines)
    for name in PARTS[1:]:
        if name not in done_before:
            assert any(line.startswith(f'plan_parts: {name}: planned in ') for line in lines)
    after = first.stat()
    assert (after.st_ino, after.st_mtime_ns) == (stat.st_ino, stat.st_mtime_ns)

    rows = list(csv.DictReader(open(out / 'summary.csv')))
    assert [r['part'] for r in rows] == PARTS
    for r in rows:
        plan = json.loads((out / 'plans' / f'{r["part"]}.json').read_text())
        assert int(r['setups']) == plan['n_setups'] >= 1
        assert float(r['T_s']) == pytest.approx(plan['cost_s'], abs=0.05)
        assert r['optimality'] == ('proved optimal' if plan['proved_optimal']
                                   else f'gap {plan["gap"]:.2%}')
        assert float(r['wall_s']) > 0
    md = (out / 'summary.md').read_text()
    assert md.count('\n| ') == 4 and 'Not planned yet' not in md     # header + 3 parts

    # a third run plans nothing
    run3 = subprocess.run(command(out), cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    assert run3.returncode == 0
    assert sum('not planned again' in line for line in run3.stdout.splitlines()) == 3


def test_bad_input_is_one_line_naming_it(tmp_path, capsys):
    assert main(['--parts', 'no_such_part', '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('plan_parts: ') and 'no_such_part' in err[0]
    assert main(['--parts', 'saddle_panel', '--out', str(tmp_path),
                 '--set', 'search.nope=1']) == 2
    assert "field 'search.nope' (from --set): no such field" in capsys.readouterr().err
    assert main(['--parts', 'saddle_panel', '--out', str(tmp_path),
                 '--executor', 'spark']) == 2
    assert "field 'executor.kind': value 'spark' not one of" in capsys.readouterr().err
    listing = tmp_path / 'cat.yaml'
    listing.write_text('parts:\n  - saddle_panel\n  - {name: x}\n')
    assert main(['--list', str(listing), '--out', str(tmp_path)]) == 2
    assert "field 'parts[1]': must be a part name or {name: ..., folder: ...}" in \
        capsys.readouterr().err
    assert main(['--parts', 'a,a', '--out', str(tmp_path)]) == 2
    assert "part names must be unique, ['a'] given twice" in capsys.readouterr().err
