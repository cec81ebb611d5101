"""The trajectory generator's request and result documents (JSON on std_msgs/String), schema
version 1. ROS-free: the node parses and answers with these; a client builds requests the same
way.

Request (``trajectory/execute``, std_msgs/String, JSON, schema version 1)::

    {"schema": "cleaning_cell/trajectory_request", "version": 1, "request_id": "r1",
     "action": "pass", "setup_index": 0, "pass": 1}

``action`` is ``pass`` (default; needs ``setup_index`` 0-based in the order of ``plan/setups``
and ``pass`` 1-based: pass k covers the setup's patches needing at least k passes),
``present`` (``setup_index``) or ``park``. Every request is acknowledged at once on
``trajectory/result`` with ``"outcome": "accepted"`` (or ``refused`` with the reason), then
answered with its final result; a request re-sent with the same ``request_id`` is answered
again, never executed twice. Result (``trajectory/result``, String, JSON)::

    {"schema": "cleaning_cell/trajectory_result", "version": 1, "request_id": "r1",
     "action": "pass", "setup_index": 0, "pass": 1,
     "outcome": "accepted" | "succeeded" | "partial" | "aborted" | "refused",
     "reason": "", "holder_moved": true, "duration": 12.3,
     "commands": [{"kind": "contact", "command": "cleaner/contact_path",
                   "outcome": "succeeded", "reason": "", "duration": 3.1, "peak_force": 10.4,
                   "method": "", "planning_time": 0.0, "contact_time": 3.0}],
     "plan": {"target_patches": 120, "contact_segments": 2, "repositioning_moves": 1,
              "contact_time": 20.1, "repositioning_time": 14.2, "coverage": 1.0,
              "target_area_m2": 0.001, "overlap_m2": 0.0004, "unreachable_patch_ids": [],
              "uncovered_patch_ids": [], "planning_time": 0.2, "notes": []},
     "swept_patch_ids": [12, 13, 40]}

``swept_patch_ids``: the triangles the tool footprint swept along the contact segments that ran
to their end (one pass over each): perception counts a stained triangle it does not see at the
next observation down by one pass per sweep instead of keeping its stale count.
``partial``: some motion failed and the pass went on after recovering (the reasons are listed).

A pass request may carry ``"process": {"speed": 0.02, ...}`` (process.yaml keys, any subset):
this pass's process parameters over the node's ``process.*`` (the job's adjustment, §X); a value
the driver would refuse or a normal force over the part's limit refuses the request.
"""
from __future__ import annotations

import json
from collections.abc import Sequence

from cleaning_cell.core.paths.pass_planner import PassPlan

REQUEST_SCHEMA = 'cleaning_cell/trajectory_request'
RESULT_SCHEMA = 'cleaning_cell/trajectory_result'
SCHEMA_VERSION = 1
#: request actions and the integer fields (with their minimum) each needs; OPTIONAL fields
#: may be left out (park: view 0, the holder's home)
ACTIONS = {'pass': (('setup_index', 0), ('pass', 1)), 'present': (('setup_index', 0),),
           'park': (('view', 0),)}
OPTIONAL = {'view'}


def parse_request(text: str) -> tuple[dict, str]:
    """(the request, '') from a request's JSON text, or (what could be read of it, the
    problem)."""
    try:
        req = json.loads(text)
        if not isinstance(req, dict):
            raise ValueError('not a JSON object')
    except ValueError as exc:
        return {'request_id': ''}, f'request is not valid JSON: {exc}'
    return req, check_request(req)


def check_request(req: dict) -> str:
    """'' if the request document is valid, else the problem."""
    if req.get('schema', REQUEST_SCHEMA) != REQUEST_SCHEMA:
        return f'schema {req.get("schema")!r}: expected {REQUEST_SCHEMA!r}'
    if req.get('version', SCHEMA_VERSION) != SCHEMA_VERSION:
        return f'version {req.get("version")!r}: this node speaks version {SCHEMA_VERSION}'
    action = req.get('action', 'pass')
    if action not in ACTIONS:
        return f'action {action!r}: expected one of {list(ACTIONS)}'
    for key, lo in ACTIONS[action]:
        if key in OPTIONAL and key not in req:
            continue
        v = req.get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            return f'{key} must be an integer, got {v!r}'
        if v < lo:
            return f'{key} must be >= {lo}, got {v}'
    if 'process' in req:
        from cleaning_cell.core.paths.oscillation import validate_process  # noqa: PLC0415

        proc = req['process']
        if action != 'pass' or not isinstance(proc, dict):
            return f'process: a mapping of process parameters on a pass request, got {proc!r}'
        try:
            validate_process(proc, 'request process')
        except ValueError as exc:
            return str(exc)
    return ''


def plan_summary(plan: PassPlan) -> dict:
    cov = plan.coverage
    return {'target_patches': int(plan.target_ids.size),
            'contact_segments': plan.n_segments,
            'repositioning_moves': plan.n_repositions,
            'contact_time': round(plan.contact_time, 4),
            'repositioning_time': round(plan.reposition_time, 4),
            'coverage': round(cov.coverage, 6),
            'target_area_m2': cov.target_area,
            'overlap_m2': cov.overlap_area,
            'unreachable_patch_ids': plan.unreachable_ids.tolist(),
            'uncovered_patch_ids': cov.uncovered_ids.tolist(),
            'planning_time': round(plan.planning_time, 4),
            'notes': list(plan.notes)}



def result_document(req: dict, outcome: str, reason: str, plan: PassPlan | None = None,
                    commands: list | None = None, holder_moved: bool = False,
                    duration: float = 0.0, swept_ids: Sequence[int] | None = None) -> dict:
    """The result of request ``req`` (schema above)."""
    return {'schema': RESULT_SCHEMA, 'version': SCHEMA_VERSION,
            'request_id': str(req.get('request_id', '')),
            'action': req.get('action', 'pass'),
            'setup_index': req.get('setup_index'), 'pass': req.get('pass'),
            'outcome': outcome, 'reason': reason, 'holder_moved': holder_moved,
            'duration': round(duration, 4), 'commands': commands or [],
            'plan': plan_summary(plan) if plan is not None else None,
            'swept_patch_ids': [] if swept_ids is None else [int(i) for i in swept_ids]}
