"""The job report as one self-contained web page, ``report/index.html``: no network, no CDN; the
3D views are a small hand-written canvas renderer inlined in the page (painter's algorithm,
flat shading, drag to turn, wheel to zoom), the pictures are embedded as data URIs.

What it shows: the summary; the part in 3D before and after each round with the stain coloured
by passes left (perception's stain map, ``stain/patches``), that round's contact paths on it;
the setups in ``world`` (the part at each setup pose, its triangles coloured by the setup they
are assigned to, the contact paths); the observation, plan, setup and pass tables; the plots.

The 3D data come from the job's MCAP recording beside the report (``job.mcap``, written by
``record_job``): stain/patches per observation, plan/setups and plan/assignment per plan,
trajectory/markers (contact paths in world). Without a recording (the in-process job) the page
has everything else and says why there is no 3D view.

    python -m cleaning_cell.report_html --out report [--part NAME]    # (re)write index.html
"""
from __future__ import annotations

import argparse
import base64
import html
import json
import re
import sys
from pathlib import Path

import numpy as np

#: RGB of passes left 0, 1, 2, 3+ (0 = clean)
PASS_COLOURS = [(200, 200, 196), (242, 201, 76), (235, 124, 40), (196, 40, 40)]
#: setup colours (setup k -> SETUP_COLOURS[k % n])
SETUP_COLOURS = [(31, 119, 180), (44, 160, 44), (148, 103, 189), (23, 190, 207),
                 (227, 119, 194), (140, 86, 75)]


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode()


def _rgb_hex(c) -> str:
    return '#' + ''.join(f'{int(v):02x}' for v in c)


# ----------------------------------------------------------------------------- scene data
def _raw_messages(path: Path, topics: list[str]):
    """(topic, log_time ns, message) from an MCAP file, deserialised to the ROS classes."""
    from mcap.reader import make_reader  # noqa: PLC0415
    from rclpy.serialization import deserialize_message  # noqa: PLC0415

    from cleaning_cell.tools.msgdefs import message_class  # noqa: PLC0415

    classes: dict[str, type] = {}
    with open(path, 'rb') as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=topics,
                                                                     log_time_order=True):
            cls = classes.get(schema.name) or classes.setdefault(
                schema.name, message_class(schema.name))
            yield channel.topic, message.log_time, deserialize_message(message.data, cls)


def scene_from_recording(mcap: Path, mesh, state: dict) -> dict:
    """The 3D scene of a job from its recording: per observation the passes left per triangle
    (and the part pose), per plan the setup poses and the triangle -> setup assignment, per
    round the contact paths (world and part frame)."""
    from cleaning_cell import conversions as conv  # noqa: PLC0415

    n_faces = int(mesh.n_faces)
    stains, setups, assigns, markers, poses = [], [], [], [], []
    for topic, t, msg in _raw_messages(mcap, ['/stain/patches', '/plan/setups',
                                              '/plan/assignment', '/trajectory/markers',
                                              '/part/pose']):
        if topic == '/stain/patches':
            f = conv.fields_from_pointcloud2(msg)
            p = np.zeros(n_faces, np.uint8)
            ids = np.asarray(f['triangle_id'], np.int64)
            ok = (ids >= 0) & (ids < n_faces)
            p[ids[ok]] = np.asarray(f['passes'])[ok]
            stains.append((t, p))
        elif topic == '/plan/setups':
            setups.append((t, conv.matrices_from_pose_array(msg)))
        elif topic == '/plan/assignment':
            f = conv.fields_from_pointcloud2(msg)
            a = np.full(n_faces, -2, np.int16)          # -2: not stained when planned
            ids = np.asarray(f['triangle_id'], np.int64)
            ok = (ids >= 0) & (ids < n_faces)
            a[ids[ok]] = np.asarray(f['setup_index'])[ok]
            assigns.append((t, a))
        elif topic == '/part/pose':
            poses.append((t, conv.matrix_from_pose(msg.pose)))
        else:
            paths = []
            for m in msg.markers:
                hit = re.match(r'setup(\d+)/pass(\d+)/contact$', m.ns)
                if hit and m.type == m.LINE_STRIP and len(m.points) >= 2:
                    pts = np.array([[q.x, q.y, q.z] for q in m.points], float)
                    paths.append((int(hit.group(1)), int(hit.group(2)), pts))
            markers.append((t, paths))
    obs = state.get('observations', [])
    views = max(1, int(state.get('settings', {}).get('views', 1) or 1))
    # perception publishes a stain map per accepted view; an observation's is its last view's
    if len(stains) >= len(obs) * views and obs:
        picked = [stains[(j + 1) * views - 1] for j in range(len(obs))]
    else:
        picked = stains[-len(obs):] if obs else stains
    observations = []
    for j, (t, p) in enumerate(picked):
        pose = [T for tp, T in poses if tp <= t]
        observations.append({'t': t, 'passes': p, 'T_world_part': pose[-1] if pose else None,
                             'round': obs[j]['round'] if j < len(obs) else j})
    plans = []
    for r, (t, Ts) in enumerate(setups):
        a = [aa for ta, aa in assigns if ta <= t + int(5e9)]
        plans.append({'t': t, 'setups': Ts, 'assignment': a[min(r, len(a) - 1)] if a else None})
    rounds = []
    for r in range(max(0, len(observations) - 1) if observations else 0):
        t0 = observations[r]['t']
        t1 = observations[r + 1]['t']
        plan = [p for p in plans if t0 <= p['t'] <= t1]
        plan = plan[-1] if plan else None
        mk = [paths for tm, paths in markers if t0 <= tm <= t1]
        paths_world = mk[-1] if mk else []
        paths_part = []
        if plan is not None:
            for k, i, pts in paths_world:
                if k < len(plan['setups']):
                    Ti = np.linalg.inv(plan['setups'][k])
                    paths_part.append((k, i, pts @ Ti[:3, :3].T + Ti[:3, 3]))
        rounds.append({'round': observations[r]['round'], 'before': observations[r],
                       'after': observations[r + 1], 'plan': plan,
                       'paths_world': paths_world, 'paths_part': paths_part})
    return {'observations': observations, 'plans': plans, 'rounds': rounds}


def _scene_json(mesh, scene: dict) -> dict:
    """What the page's renderer reads: base64 arrays (float32 vertices, uint32 faces, uint8
    colours per face) and paths."""
    V = np.asarray(mesh.vertices, np.float32)
    F = np.asarray(mesh.faces, np.uint32)
    pal = np.array(PASS_COLOURS, np.uint8)
    spal = np.array(SETUP_COLOURS, np.uint8)

    def colours(p):
        return pal[np.minimum(np.asarray(p, int), len(pal) - 1)]

    def path_list(paths):
        return [{'setup': int(k), 'pass': int(i), 'colour': _rgb_hex(spal[k % len(spal)]),
                 'pts': _b64(np.asarray(pts, np.float32))} for k, i, pts in paths]

    def facing(passes) -> dict:
        """The initial view of a part: looking at the stain (along its mean outward normal)."""
        sel = np.asarray(passes) > 0
        if not sel.any():
            return {'yaw': 0.7, 'pitch': 0.9}
        d = (np.asarray(mesh.face_normals)[sel] * np.asarray(mesh.face_areas)[sel, None]).sum(0)
        n = np.linalg.norm(d)
        if n < 1e-12:
            return {'yaw': 0.7, 'pitch': 0.9}
        d = d / n                                     # towards the viewer
        return {'yaw': float(np.arctan2(-d[0], -d[1])),
                'pitch': float(np.arcsin(np.clip(d[2], -1.0, 1.0)))}

    views = []
    for rd in scene['rounds']:
        look = facing(rd['before']['passes'])
        for tag in ('before', 'after'):
            o = rd[tag]
            views.append({'id': f'round{rd["round"]}-{tag}', 'group': 'part',
                          'title': f'round {rd["round"]} {tag}: '
                                   f'{int((o["passes"] > 0).sum())} stained triangles',
                          'colours': _b64(colours(o['passes'])),
                          'paths': path_list(rd['paths_part']), 'instances': [], **look})
    if not scene['rounds'] and scene['observations']:
        o = scene['observations'][-1]
        views.append({'id': 'last', 'group': 'part', 'title': 'last observation',
                      'colours': _b64(colours(o['passes'])), 'paths': [], 'instances': [],
                      **facing(o['passes'])})
    # the setups in world: the part at each setup pose, coloured by assignment
    for rd in scene['rounds']:
        plan = rd['plan']
        if plan is None:
            continue
        inst = []
        for k, T in enumerate(plan['setups']):
            c = np.tile(np.array(PASS_COLOURS[0], np.uint8), (len(F), 1))
            if plan['assignment'] is not None:
                a = plan['assignment']
                c[a >= 0] = (150, 150, 150)
                c[a == k] = spal[k % len(spal)]
                c[a == -1] = (20, 20, 20)                 # uncoverable
            inst.append({'T': np.asarray(T, float).ravel().tolist(), 'colours': _b64(c),
                         'label': f'setup {k + 1}'})
        views.append({'id': f'setups-round{rd["round"]}', 'group': 'world',
                      'title': f'round {rd["round"]}: {len(plan["setups"])} setup(s) in world',
                      'colours': None, 'paths': path_list(rd['paths_world']),
                      'instances': inst, 'yaw': 0.5, 'pitch': 0.6})
    return {'vertices': _b64(V), 'faces': _b64(F), 'n_vertices': len(V), 'n_faces': len(F),
            'views': views}


# ----------------------------------------------------------------------------- page
def _table(tid: str, head: list[str], rows: list[list]) -> str:
    th = ''.join(f'<th>{html.escape(str(h))}</th>' for h in head)
    body = ''.join('<tr>' + ''.join(f'<td>{html.escape(str(c))}</td>' for c in r) + '</tr>'
                   for r in rows)
    return f'<table id="{tid}"><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>'


def _f(v, fmt: str) -> str:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return ''
    return '' if v != v else format(v, fmt)


def _rpy_deg(T: np.ndarray) -> tuple[float, float, float]:
    R = np.asarray(T)[:3, :3]
    pitch = np.arcsin(-np.clip(R[2, 0], -1, 1))
    return (float(np.degrees(np.arctan2(R[2, 1], R[2, 2]))), float(np.degrees(pitch)),
            float(np.degrees(np.arctan2(R[1, 0], R[0, 0]))))


def tables(state: dict, scene: dict | None) -> dict[str, str]:
    obs = [[j, o.get('round', ''), o.get('n_stained', ''),
            _f(o.get('stained_area_m2', float('nan')) * 1e4, '.2f'),
            _f((o.get('evaluation') or {}).get('area_needing_a_pass_cm2'), '.2f'),
            _f((o.get('evaluation') or {}).get('paint_volume_left', float('nan')) * 100, '.1f'),
            _f(o.get('c_p'), '.4f'),
            _f((o.get('evaluation') or {}).get('pose_error_mm'), '.2f')]
           for j, o in enumerate(state.get('observations', []))]
    plans = [[p.get('round', ''), len(p.get('passes', [])), p.get('passes', ''),
              p.get('patches', ''), p.get('uncoverable', ''), _f(p.get('cost_s'), '.1f'),
              p.get('summary', ''), _f(p.get('planning_time'), '.1f')]
             for p in state.get('plans', [])]
    passes = []
    for p in state.get('passes', []):
        planned = sum(1 for c in p.get('commands', []) if c.get('method') not in ('', 'straight'))
        passes.append([p.get('round', ''), int(p.get('setup_index', -1)) + 1,
                       p.get('pass_number', ''), p.get('n_targets', ''),
                       _f(p.get('coverage'), '.3f'), p.get('segments', ''),
                       p.get('outcome', ''), _f(p.get('contact_time', 0), '.1f'),
                       _f(p.get('peak_force', 0), '.1f'), planned, p.get('reason', '')])
    setups = []
    if scene:
        for rd in scene['rounds']:
            if rd['plan'] is None:
                continue
            for k, T in enumerate(rd['plan']['setups']):
                a = rd['plan']['assignment']
                setups.append([rd['round'], k + 1, *(f'{v:.3f}' for v in np.asarray(T)[:3, 3]),
                               *(f'{v:.1f}' for v in _rpy_deg(T)),
                               int((a == k).sum()) if a is not None else '',
                               len([1 for kk, _i, _p in rd['paths_world'] if kk == k])])
    return {
        'observations': _table('observations', ['#', 'round', 'stained seen', 'area seen cm²',
                                                'area truth cm²', 'paint left %', 'C_p',
                                                'pose error mm'], obs),
        'plans': _table('plans', ['round', 'setups', 'passes per setup', 'patches per setup',
                                  'uncoverable', 'T s', 'planner', 'planning s'], plans),
        'setups': _table('setups', ['round', 'setup', 'x m', 'y m', 'z m', 'roll °',
                                    'pitch °', 'yaw °', 'triangles', 'contact paths'], setups),
        'passes': _table('passes', ['round', 'setup', 'pass', 'patches', 'coverage (planned)',
                                    'segments', 'outcome', 'contact s', 'peak N',
                                    'free moves planned', 'reason'], passes)}


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return (f'<figure><img alt="{html.escape(path.name)}" src="data:image/png;base64,{data}">'
            f'<figcaption>{html.escape(path.name)}</figcaption></figure>')


def _area_plot(state: dict) -> str:
    """Stained area per observation as an inline SVG (seen, and ground truth when recorded)."""
    obs = state.get('observations', [])
    if not obs:
        return ''
    seen = [o.get('stained_area_m2', 0.0) * 1e4 for o in obs]
    truth = [(o.get('evaluation') or {}).get('area_needing_a_pass_cm2') for o in obs]
    truth = truth if all(t is not None for t in truth) else None
    top = max(seen + (truth or [])) or 1.0
    W, H, m = 520, 260, 48

    def xy(j, v):
        x = m + (W - 2 * m) * (j / max(1, len(obs) - 1))
        return x, H - m - (H - 2 * m) * (v / top)
    parts = [f'<svg id="area-plot" width="{W}" height="{H}" viewBox="0 0 {W} {H}" '
             f'xmlns="http://www.w3.org/2000/svg" role="img">',
             f'<line x1="{m}" y1="{H - m}" x2="{W - m}" y2="{H - m}" stroke="#444"/>',
             f'<line x1="{m}" y1="{m}" x2="{m}" y2="{H - m}" stroke="#444"/>',
             f'<text x="{W / 2}" y="{H - 12}" text-anchor="middle">observation</text>',
             f'<text x="14" y="{H / 2}" transform="rotate(-90 14 {H / 2})" '
             f'text-anchor="middle">stained area cm²</text>',
             f'<text x="{m - 6}" y="{m + 4}" text-anchor="end">{top:.0f}</text>',
             f'<text x="{m - 6}" y="{H - m + 4}" text-anchor="end">0</text>']
    for vals, colour, name, dash in ((seen, '#1f77b4', 'seen by perception', ''),
                                     (truth, '#d62728', 'ground truth (sim)', '6 4')):
        if not vals:
            continue
        pts = ' '.join('{:.1f},{:.1f}'.format(*xy(j, v)) for j, v in enumerate(vals))
        parts.append(f'<polyline points="{pts}" fill="none" stroke="{colour}" '
                     f'stroke-width="2" stroke-dasharray="{dash}"/>')
        for j, v in enumerate(vals):
            x, y = xy(j, v)
            parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3.5" fill="{colour}"/>')
        ly = m + (14 if colour == '#1f77b4' else 30)
        parts.append(f'<text x="{W - m}" y="{ly}" text-anchor="end" fill="{colour}">'
                     f'{name}</text>')
    parts.append('</svg>')
    return ''.join(parts)


_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;color:#222;max-width:1400px}
h1{font-size:1.5em}h2{margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:8px 0;font-size:.9em}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f2f2f2}
td:last-child{text-align:left}.views{display:flex;flex-wrap:wrap;gap:14px}
.view{border:1px solid #ccc;padding:6px;background:#fafafa}
.view canvas{display:block;cursor:grab;background:#fff}.legend span{display:inline-block;
width:14px;height:14px;margin:0 4px 0 12px;vertical-align:middle;border:1px solid #999}
figure{display:inline-block;margin:8px}img{max-width:640px}.note{color:#666}
"""

# The renderer: orthographic camera, faces sorted far to near, flat shading with a two-sided
# light; paths drawn on top. One scene (vertices, faces) shared by every view; a view has
# per-face colours (part frame) or instances (a 4x4 pose and colours each, world frame).
_JS = r"""
(function(){
'use strict';
function dec(b64, Type){const s=atob(b64);const u=new Uint8Array(s.length);
  for(let i=0;i<s.length;i++)u[i]=s.charCodeAt(i);return new Type(u.buffer);}
const data=JSON.parse(document.getElementById('scene-data').textContent);
if(!data||!data.views){return;}
const V=dec(data.vertices,Float32Array), F=dec(data.faces,Uint32Array);
const nf=data.n_faces;
function transformed(T){ // vertices under a row-major 4x4
  if(!T)return V; const out=new Float32Array(V.length);
  for(let i=0;i<V.length;i+=3){const x=V[i],y=V[i+1],z=V[i+2];
    out[i]=T[0]*x+T[1]*y+T[2]*z+T[3];out[i+1]=T[4]*x+T[5]*y+T[6]*z+T[7];
    out[i+2]=T[8]*x+T[9]*y+T[10]*z+T[11];}
  return out;}
function View(canvas, view){
  this.c=canvas; this.ctx=canvas.getContext('2d'); this.zoom=1;
  this.yaw=(view.yaw!==undefined)?view.yaw:0.7;
  this.pitch=(view.pitch!==undefined)?view.pitch:0.9;
  this.layers=[];
  if(view.instances&&view.instances.length){
    for(const ins of view.instances)
      this.layers.push({P:transformed(ins.T),C:dec(ins.colours,Uint8Array)});
  }else{this.layers.push({P:V,C:dec(view.colours,Uint8Array)});}
  this.paths=(view.paths||[]).map(p=>({pts:dec(p.pts,Float32Array),colour:p.colour}));
  let lo=[1e9,1e9,1e9],hi=[-1e9,-1e9,-1e9];
  for(const L of this.layers)for(let i=0;i<L.P.length;i+=3)for(let a=0;a<3;a++){
    lo[a]=Math.min(lo[a],L.P[i+a]);hi[a]=Math.max(hi[a],L.P[i+a]);}
  this.centre=[0,1,2].map(a=>(lo[a]+hi[a])/2);
  this.radius=Math.max(1e-6,Math.hypot(hi[0]-lo[0],hi[1]-lo[1],hi[2]-lo[2])/2);
  const self=this;let drag=null;
  canvas.addEventListener('mousedown',e=>{drag=[e.clientX,e.clientY];});
  window.addEventListener('mouseup',()=>{drag=null;});
  canvas.addEventListener('mousemove',e=>{if(!drag)return;
    self.yaw+=(e.clientX-drag[0])*0.01;self.pitch+=(e.clientY-drag[1])*0.01;
    drag=[e.clientX,e.clientY];self.draw();});
  canvas.addEventListener('wheel',e=>{e.preventDefault();
    self.zoom*=Math.exp(-e.deltaY*0.001);self.draw();},{passive:false});
  this.draw();}
View.prototype.rot=function(){ // world z up -> screen: yaw about z, then pitch about x
  const cy=Math.cos(this.yaw),sy=Math.sin(this.yaw);
  const cp=Math.cos(this.pitch),sp=Math.sin(this.pitch);
  return [cy,-sy,0, sy*cp,cy*cp,-sp, sy*sp,cy*sp,cp];};
View.prototype.draw=function(){
  const ctx=this.ctx,w=this.c.width,h=this.c.height,R=this.rot(),c=this.centre;
  const s=this.zoom*0.6*Math.min(w,h)/this.radius;
  ctx.fillStyle='#ffffff';ctx.fillRect(0,0,w,h);
  const proj=(x,y,z,o)=>{x-=c[0];y-=c[1];z-=c[2];
    o[0]=w/2+s*(R[0]*x+R[1]*y+R[2]*z);o[1]=h/2-s*(R[6]*x+R[7]*y+R[8]*z);
    o[2]=R[3]*x+R[4]*y+R[5]*z;};
  const faces=[];
  for(let l=0;l<this.layers.length;l++){const L=this.layers[l],P=L.P;
    const S=new Float32Array(P.length);const o=[0,0,0];
    for(let i=0;i<P.length;i+=3){proj(P[i],P[i+1],P[i+2],o);S[i]=o[0];S[i+1]=o[1];S[i+2]=o[2];}
    L.S=S;for(let f=0;f<nf;f++)faces.push(l*nf+f);}
  const depth=new Float32Array(faces.length);
  for(let j=0;j<faces.length;j++){const l=Math.floor(faces[j]/nf),f=faces[j]%nf,S=this.layers[l].S;
    depth[j]=S[3*F[3*f]+2]+S[3*F[3*f+1]+2]+S[3*F[3*f+2]+2];}
  const order=new Uint32Array(faces.length);for(let j=0;j<order.length;j++)order[j]=j;
  order.sort((a,b)=>depth[b]-depth[a]);   // far (large depth along view) first
  for(const j of order){const l=Math.floor(faces[j]/nf),f=faces[j]%nf,L=this.layers[l],S=L.S;
    const a=3*F[3*f],b=3*F[3*f+1],d=3*F[3*f+2];
    const ux=S[b]-S[a],uy=S[b+1]-S[a+1],vx=S[d]-S[a],vy=S[d+1]-S[a+1];
    const cr=ux*vy-uy*vx;const area=Math.abs(cr);
    const P=L.P;const e1=[P[b]-P[a],P[b+1]-P[a+1],P[b+2]-P[a+2]];
    const e2=[P[d]-P[a],P[d+1]-P[a+1],P[d+2]-P[a+2]];
    const n=[e1[1]*e2[2]-e1[2]*e2[1],e1[2]*e2[0]-e1[0]*e2[2],e1[0]*e2[1]-e1[1]*e2[0]];
    const nl=Math.hypot(n[0],n[1],n[2])||1;const ny=(R[3]*n[0]+R[4]*n[1]+R[5]*n[2])/nl;
    const k=0.35+0.65*Math.abs(ny);
    const C=L.C;
    ctx.fillStyle='rgb('+Math.round(C[3*f]*k)+','+Math.round(C[3*f+1]*k)+','
      +Math.round(C[3*f+2]*k)+')';
    ctx.strokeStyle=ctx.fillStyle;ctx.lineWidth=area<2?0.6:0.4;
    ctx.beginPath();ctx.moveTo(S[a],S[a+1]);ctx.lineTo(S[b],S[b+1]);ctx.lineTo(S[d],S[d+1]);
    ctx.closePath();ctx.fill();ctx.stroke();}
  const o=[0,0,0];ctx.lineWidth=2;
  for(const p of this.paths){ctx.strokeStyle=p.colour;ctx.beginPath();
    for(let i=0;i<p.pts.length;i+=3){proj(p.pts[i],p.pts[i+1],p.pts[i+2],o);
      if(i===0)ctx.moveTo(o[0],o[1]);else ctx.lineTo(o[0],o[1]);}
    ctx.stroke();}
  this.c.dataset.drawn=String((+this.c.dataset.drawn||0)+1);};
window.cleaningCellViews=[];
for(const view of data.views){const el=document.getElementById('view-'+view.id);
  if(el)window.cleaningCellViews.push(new View(el,view));}
document.body.dataset.views=String(window.cleaningCellViews.length);
})();
"""


def render(state: dict, summary: dict, part: str, mesh=None, scene: dict | None = None,
           pictures: list[Path] = (), note: str = '') -> str:
    """The page as a string."""
    s = summary or {}
    first = (s.get('true_area_needing_a_pass_cm2') or {}).get('first', float('nan'))
    last = (s.get('true_area_needing_a_pass_cm2') or {}).get('last', float('nan'))
    frac = s.get('true_stained_area_removed_fraction', float('nan'))
    head = (f'<p><b>{html.escape(str(state.get("end_reason", "")))}</b></p>'
            f'<p id="summary">Ground truth (evaluation only): stained area needing a pass '
            f'{_f(first, ".1f")} → {_f(last, ".1f")} cm², <b>{_f(frac * 100, ".1f")} % '
            f'removed</b>. {s.get("passes", len(state.get("passes", [])))} passes, '
            f'{s.get("motions", "")} motions; robot time {_f(s.get("robot_time_s"), ".1f")} s '
            f'(contact {_f(s.get("contact_time_s"), ".1f")} s), cleaning rate '
            f'{_f(s.get("cleaning_rate_cm2_s"), ".3f")} cm²/s, wall '
            f'{_f(s.get("wall_time_s"), ".0f")} s. Stops by reason: '
            f'{html.escape(str(s.get("stops_by_reason") or "none"))}; refusals: '
            f'{html.escape(str(s.get("refusals_by_reason") or "none"))}.</p>')
    t = tables(state, scene)
    if mesh is not None and scene is not None:
        sj = _scene_json(mesh, scene)
        legend = ('<p class="legend">passes left:' + ''.join(
            f'<span style="background:{_rgb_hex(c)}"></span>{lab}' for c, lab in zip(
                PASS_COLOURS, ('0 (clean)', '1', '2', '3+'), strict=True)) +
            ' &nbsp; contact paths and setups:' + ''.join(
                f'<span style="background:{_rgb_hex(c)}"></span>setup {k + 1}'
                for k, c in enumerate(SETUP_COLOURS[:3])) + '</p>')
        part_views = ''.join(
            f'<div class="view"><div>{html.escape(v["title"])}</div><canvas id="view-{v["id"]}"'
            f' class="view3d" width="440" height="360"></canvas></div>'
            for v in sj['views'] if v['group'] == 'part')
        world_views = ''.join(
            f'<div class="view"><div>{html.escape(v["title"])}</div><canvas id="view-{v["id"]}"'
            f' class="view3d" width="560" height="420"></canvas></div>'
            for v in sj['views'] if v['group'] == 'world')
        three_d = (f'<h2>The part, before and after each round</h2>{legend}'
                   f'<p class="note">Part frame; the stain is what perception saw '
                   f'(stain/patches), the lines the round\'s contact paths. Drag to turn, '
                   f'wheel to zoom.</p><div class="views">{part_views}</div>'
                   f'<h2>Setups in world</h2><p class="note">The part at each setup pose, its '
                   f'triangles coloured by the setup they are assigned to (black: '
                   f'uncoverable), the contact paths in world.</p>'
                   f'<div class="views">{world_views or "<p>no plan recorded</p>"}</div>')
        data = json.dumps(sj).replace('</', '<\\/')     # never ends the script element
    else:
        three_d = (f'<h2>The part in 3D</h2><p class="note" id="no-3d">No 3D view: '
                   f'{html.escape(note or "no recording of the job")}</p>')
        data = 'null'
    pics = ''.join(_img(p) for p in pictures if Path(p).is_file())
    return ('<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
            f'<title>Cleaning job report: {html.escape(part)}</title>'
            '<link rel="icon" href="data:,">'
            f'<style>{_CSS}</style></head><body>'
            f'<h1>Cleaning job report: {html.escape(part)}</h1>{head}{three_d}'
            f'<h2>Observations</h2>{t["observations"]}<h2>Plans</h2>{t["plans"]}'
            f'<h2>Setups</h2>{t["setups"]}<h2>Passes</h2>{t["passes"]}'
            f'<h2>Plots</h2>{_area_plot(state)}{pics}'
            f'<script type="application/json" id="scene-data">{data}'
            f'</script><script>{_JS}</script></body></html>')


def write_html(out: str | Path, state: dict | None = None, summary: dict | None = None,
               part: str | None = None, mesh=None, recording: str | Path | None = None,
               part_folder: str | Path | None = None) -> Path:
    """Write ``out/index.html`` from the job state (default ``out/job/state.json``), the
    summary (``out/summary.json``), the pictures in ``out`` and, when there is one, the job's
    recording (default ``out/job.mcap``) for the 3D views; the mesh is the parts.yaml part's,
    or a prepared ``part_folder``'s. Returns the page's path."""
    out = Path(out)
    if state is None:
        state = json.loads((out / 'job' / 'state.json').read_text())
    if summary is None:
        f = out / 'summary.json'
        summary = json.loads(f.read_text()) if f.is_file() else {}
    part = part or summary.get('part') or state.get('settings', {}).get('part') or ''
    recording = Path(recording) if recording else out / 'job.mcap'
    scene, note = None, ''
    if recording.is_file():
        try:
            from cleaning_cell.tools.recorder import summary as mcap_summary  # noqa: PLC0415
            mcap_summary(recording)            # a finished file (else ValueError)
            if mesh is None:
                from cleaning_cell.configured import node_part_mesh  # noqa: PLC0415
                mesh = node_part_mesh(part_folder=str(part_folder or ''), part=part)
            scene = scene_from_recording(recording, mesh, state)
            if not scene['observations']:
                scene, note = None, f'{recording.name} has no stain/patches'
        except Exception as exc:  # noqa: BLE001 - the page is written without 3D, saying why
            scene, note = None, f'{recording.name} could not be read: {exc}'
    else:
        note = (f'no recording ({recording.name}) beside the report: the graph job '
                f'(scripts/run_job.sh) records one')
    pics = [out / n for n in ('camera.png', 'stain_area.png')]
    page = render(state, summary, part, mesh if scene else None, scene, pics, note)
    path = out / 'index.html'
    path.write_text(page)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='report_html', description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='report', help='the report folder (default: report)')
    ap.add_argument('--part', default=None, help='part name (default: from summary.json)')
    ap.add_argument('--recording', default=None, help='MCAP file (default: OUT/job.mcap)')
    ap.add_argument('--part-folder', default=None, help='the prepared part folder the job ran '
                    'on (prepare_part; default: the parts.yaml part)')
    args = ap.parse_args(argv)
    try:
        path = write_html(args.out, part=args.part, recording=args.recording,
                          part_folder=args.part_folder)
    except (OSError, ValueError) as exc:
        print(f'report_html: {exc}', file=sys.stderr)
        return 2
    print(f'report: {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
