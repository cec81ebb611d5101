"""The trajectory generator's markers (visualization_msgs/MarkerArray, frame world): every
planned pass's contact paths (green) and repositioning moves (orange), and the oscillation
overlay (Fig. 3b, blue) over the contacts of the pass running."""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from cleaning_cell.core.paths.oscillation import ProcessParameters, overlay_pattern
from cleaning_cell.core.paths.pass_planner import PassPlan


def pass_markers(plans: dict[tuple[int, int], PassPlan], process: ProcessParameters,
                 current: tuple[int, int] | None = None) -> MarkerArray:
    """Markers of ``plans`` ((setup, pass) -> plan; namespaces ``setup<k>/pass<i>/...``), the
    oscillation of pass ``current`` drawn with ``process``; the first marker deletes all."""
    arr = MarkerArray(markers=[Marker(action=Marker.DELETEALL)])
    for (k, i), plan in sorted(plans.items(), key=lambda kv: kv[0]):
        ns = f'setup{k}/pass{i}'
        for j, m in enumerate(plan.motions):
            contact = m.kind == 'contact'
            color = (0.1, 0.8, 0.2, 1.0) if contact else (1.0, 0.55, 0.0, 0.6)
            arr.markers.append(line_strip(f'{ns}/{"contact" if contact else "reposition"}',
                                          j, m.T_world_tool[:, :3, 3],
                                          0.003 if contact else 0.0015, color))
        if current == (k, i):
            for j, m in enumerate(plan.contacts):
                ov = overlay_pattern(m.times, m.T_world_tool, process)
                arr.markers.append(line_strip(f'{ns}/oscillation', j, ov.points, 0.0008,
                                              (0.2, 0.4, 1.0, 0.9)))
    return arr


def line_strip(ns: str, mid: int, points: np.ndarray, width: float,
                rgba: tuple[float, float, float, float]) -> Marker:
    """A LINE_STRIP marker in world through ``points`` (N, 3), m."""
    m = Marker(ns=ns, id=int(mid), type=Marker.LINE_STRIP, action=Marker.ADD)
    m.header.frame_id = 'world'
    m.pose.orientation.w = 1.0
    m.scale.x = float(width)
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points]
    return m
