"""The web report (cleaning_cell/report_html.py) in a real browser: headless Chromium (Debian's
``chromium``, installed by scripts/setup_env.sh) driven by playwright with the system browser.
A job folder is made here: a job state of two observations, one plan of two setups and three
passes, and its MCAP recording (stain/patches per observation, plan/setups, plan/assignment,
trajectory/markers, part/pose) on the demo part's mesh; report.write_report writes report.md
and index.html. The page loads with no console error, every 3D canvas shows the part (pixels
not the background), the tables have the job's rows; a screenshot is kept (path printed)."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = os.environ.get('CLEANING_CELL_CHROMIUM', '/usr/bin/chromium')
ARTIFACTS = Path(os.environ.get('CLEANING_CELL_ARTIFACTS',
                                Path(tempfile.gettempdir()) / 'cleaning_cell_artifacts'))
PART = 'demo_bowl_single'


def _state() -> dict:
    ev = lambda a, v: {'area_needing_a_pass_cm2': a, 'paint_volume_left': v,  # noqa: E731
                       'pose_error_mm': 0.4, 'pose_error_deg': 0.1}
    obs = [{'round': 0, 'n_stained': 300, 'stained_area_m2': 0.0090, 'c_p': 0.0,
            'T_world_part': np.eye(4).tolist(), 'evaluation': ev(88.0, 1.0), 'views': []},
           {'round': 1, 'n_stained': 40, 'stained_area_m2': 0.0011, 'c_p': 0.61,
            'T_world_part': np.eye(4).tolist(), 'evaluation': ev(9.5, 0.08), 'views': []}]
    plans = [{'round': 0, 'passes': [2, 1], 'patches': [200, 100], 'uncoverable': 3,
              'uncoverable_area_m2': 1e-5, 'cost_s': 61.5, 'summary': 'bnb: 2 setups',
              'planning_time': 2.5}]
    passes = [{'round': 0, 'setup_index': k, 'pass_number': i, 'n_targets': 100,
               'coverage': 0.93, 'segments': 4, 'outcome': 'succeeded', 'contact_time': 9.0,
               'peak_force': 11.0, 'commands': [{'outcome': 'succeeded', 'duration': 10.0,
                                                 'method': 'straight'}]}
              for k, i in ((0, 1), (0, 2), (1, 1))]
    return {'schema': 'cleaning_cell/job_state', 'version': 1, 'settings': {'views': 1,
                                                                            'part': PART},
            'observations': obs, 'plans': plans, 'passes': passes, 'commands': [],
            'end_reason': 'round budget spent (1 rounds) with 11.00 cm^2 of stain seen',
            'clean': False, 'round': 1, 'events': []}


def _record(path: Path, mesh) -> None:
    """The recording a graph job of that state leaves (what the report reads for 3D)."""
    from geometry_msgs.msg import Point
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import Marker, MarkerArray

    from cleaning_cell import conversions as conv
    from cleaning_cell.core.geometry.transforms import make_transform
    from cleaning_cell.tools.recorder import McapSink

    rng = np.random.default_rng(1)
    F = mesh.n_faces
    ids0 = np.sort(rng.choice(F, 300, replace=False))
    passes0 = rng.integers(1, 4, 300).astype(np.uint8)
    ids1 = ids0[:40]
    T_part = make_transform((0.1, 0.55, 0.45), (0.3, 0.0, 0.2))
    setups = [make_transform((0.1, 0.55, 0.45), (0.3, 0.0, 0.2)),
              make_transform((0.0, 0.6, 0.5), (-0.6, 0.4, 1.2))]
    sink = McapSink(path)
    types = {'/stain/patches': 'sensor_msgs/msg/PointCloud2',
             '/plan/assignment': 'sensor_msgs/msg/PointCloud2',
             '/plan/setups': 'geometry_msgs/msg/PoseArray',
             '/part/pose': 'geometry_msgs/msg/PoseStamped',
             '/trajectory/markers': 'visualization_msgs/msg/MarkerArray'}
    for topic, ty in types.items():
        sink.channel(topic, ty)

    def patches(ids, passes):
        c = mesh.face_centroids[ids].astype(np.float32)
        return conv.pointcloud2_from_fields({
            'x': c[:, 0], 'y': c[:, 1], 'z': c[:, 2], 'triangle_id': ids.astype(np.uint32),
            'passes': passes.astype(np.uint8), 'observed': np.ones(len(ids), np.uint8)}, 'part')

    s = int(1e9)
    sink.write('/part/pose', serialize_message(conv.pose_stamped_from_matrix(T_part)), 1 * s)
    sink.write('/stain/patches', serialize_message(patches(ids0, passes0)), 1 * s + 1)
    sink.write('/plan/setups', serialize_message(conv.pose_array_from_matrices(setups)), 2 * s)
    assign = conv.pointcloud2_from_fields({
        'x': np.zeros(300, np.float32), 'y': np.zeros(300, np.float32),
        'z': np.zeros(300, np.float32), 'triangle_id': ids0.astype(np.uint32),
        'setup_index': np.where(np.arange(300) < 200, 0, 1).astype(np.int32) - (
            np.arange(300) >= 297).astype(np.int32) * 2,
        'passes': passes0}, 'part')
    sink.write('/plan/assignment', serialize_message(assign), 2 * s + 1)
    arr = MarkerArray(markers=[Marker(action=Marker.DELETEALL)])
    for k, i in ((0, 1), (0, 2), (1, 1)):
        pts = mesh.face_centroids[ids0[(0 if k == 0 else 200) + 20 * i:][:30]]
        pts = pts @ setups[k][:3, :3].T + setups[k][:3, 3]
        m = Marker(ns=f'setup{k}/pass{i}/contact', id=0, type=Marker.LINE_STRIP)
        m.header.frame_id = 'world'
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in pts]
        arr.markers.append(m)
    sink.write('/trajectory/markers', serialize_message(arr), 3 * s)
    sink.write('/stain/patches', serialize_message(
        patches(ids1, np.ones(40, np.uint8))), 4 * s)
    sink.close()


@pytest.fixture(scope='module')
def job_folder(tmp_path_factory):
    from cleaning_cell.configured import node_part_mesh
    from cleaning_cell.report import summarise, write_report

    out = tmp_path_factory.mktemp('web_report') / 'report'
    (out / 'job').mkdir(parents=True)
    state = _state()
    (out / 'job' / 'state.json').write_text(json.dumps(state))
    mesh = node_part_mesh(part=PART)
    _record(out / 'job.mcap', mesh)
    rgb = (np.random.default_rng(0).random((48, 64, 3)) * 255).astype(np.uint8)
    write_report(out, state, PART, 12.0, [('round 0', rgb), ('round 1', rgb)], ['a log line'])
    if not (out / 'index.html').is_file():           # report.py without the html call yet
        from cleaning_cell.report_html import write_html
        write_html(out, state, summarise(state, PART, 12.0), PART, mesh)
    return out


def test_page_is_self_contained(job_folder):
    page = (job_folder / 'index.html').read_text()
    assert 'http://' not in page.replace('http://www.w3.org/2000/svg', '') \
        and 'https://' not in page, 'the page must not load anything from the network'
    assert '<script src' not in page and '<link rel="stylesheet"' not in page
    assert 'id="view-round0-before"' in page and 'id="view-round0-after"' in page
    assert 'id="view-setups-round0"' in page


def test_page_in_headless_chromium(job_folder):
    if not Path(CHROMIUM).is_file():
        pytest.fail(f'{CHROMIUM} is missing: bash scripts/setup_env.sh installs Debian\'s '
                    'chromium (apt-get install -y chromium)')
    from playwright.sync_api import sync_playwright

    errors: list[str] = []
    shot = job_folder / 'web_report.png'
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=['--no-sandbox', '--disable-gpu'])
        try:
            page = browser.new_page(viewport={'width': 1400, 'height': 1000})
            page.on('console', lambda m: errors.append(f'console.{m.type}: {m.text}')
                    if m.type == 'error' else None)
            page.on('pageerror', lambda e: errors.append(f'page error: {e}'))
            page.on('requestfailed', lambda r: errors.append(f'request failed: {r.url}'))
            page.goto((job_folder / 'index.html').resolve().as_uri(), wait_until='load')
            page.wait_for_function('document.body.dataset.views !== undefined', timeout=30000)
            n_views = int(page.evaluate('document.body.dataset.views'))
            # every 3D canvas drew the part: a good share of its pixels are not background
            fractions = page.evaluate('''() => [...document.querySelectorAll('canvas.view3d')]
              .map(c => { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height)
                .data; let n = 0; for (let i = 0; i < d.length; i += 4)
                  if (d[i] < 245 || d[i + 1] < 245 || d[i + 2] < 245) n++;
                return [c.id, n / (c.width * c.height), c.dataset.drawn]; })''')
            # the stain colours appear in the 'before' view (passes left 1..3)
            stain_px = page.evaluate('''() => { const c = document.getElementById(
              'view-round0-before'); const d = c.getContext('2d').getImageData(0, 0, c.width,
              c.height).data; let n = 0; for (let i = 0; i < d.length; i += 4)
              if (d[i] > d[i + 2] + 60) n++; return n; }''')
            rows = {t: page.locator(f'table#{t} tbody tr').count()
                    for t in ('observations', 'plans', 'setups', 'passes')}
            # dragging turns the view (it draws again)
            box = page.locator('#view-round0-before').bounding_box()
            page.mouse.move(box['x'] + 100, box['y'] + 100)
            page.mouse.down()
            page.mouse.move(box['x'] + 180, box['y'] + 130)
            page.mouse.up()
            drawn = page.evaluate("document.getElementById('view-round0-before').dataset.drawn")
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    kept = ARTIFACTS / 'web_report.png'
    shutil.copy(shot, kept)
    print(f'web report screenshot: {kept}  (page: {job_folder / "index.html"})')
    print('canvas coverage:', fractions)
    assert not errors, errors
    assert n_views == 3 == len(fractions), fractions      # round 0 before/after + setups
    for cid, frac, _drawn in fractions:
        assert frac > 0.03, (cid, frac)
    assert stain_px > 200, stain_px
    assert rows == {'observations': 2, 'plans': 1, 'setups': 2, 'passes': 3}, rows
    assert int(drawn) >= 2
    assert shot.stat().st_size > 20_000
