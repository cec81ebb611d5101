"""The trajectory generator's request and result documents (nodes/trajectory_request.py), without
ROS: what is refused and why, and the result's fields."""
import json

import numpy as np
import pytest

from cleaning_cell.nodes.trajectory_request import (
    RESULT_SCHEMA,
    SCHEMA_VERSION,
    parse_request,
    result_document,
)


@pytest.mark.parametrize('text,problem', [
    ('[1, 2]', 'request is not valid JSON: not a JSON object'),
    ('{"action": "pass"', 'request is not valid JSON: '),
    ('{"schema": "other"}', "schema 'other': expected 'cleaning_cell/trajectory_request'"),
    ('{"version": 2}', 'version 2: this node speaks version 1'),
    ('{"action": "fly"}', "action 'fly': expected one of ['pass', 'present', 'park']"),
    ('{"action": "pass", "setup_index": 0}', 'pass must be an integer, got None'),
    ('{"action": "pass", "setup_index": 0, "pass": 0}', 'pass must be >= 1, got 0'),
    ('{"action": "present", "setup_index": true}', 'setup_index must be an integer, got True'),
    ('{"action": "park", "view": -1}', 'view must be >= 0, got -1'),
])
def test_bad_requests_are_refused_with_the_reason(text, problem):
    _, why = parse_request(text)
    assert why.startswith(problem), why


def test_good_requests_and_their_result():
    for text in ('{"action": "park"}', '{"action": "present", "setup_index": 2}',
                 '{"request_id": "r1", "setup_index": 0, "pass": 1}'):
        req, why = parse_request(text)
        assert why == '' and req == json.loads(text)
    doc = result_document(req, 'refused', 'busy', duration=1.23456)
    assert doc == {'schema': RESULT_SCHEMA, 'version': SCHEMA_VERSION, 'request_id': 'r1',
                   'action': 'pass', 'setup_index': 0, 'pass': 1, 'outcome': 'refused',
                   'reason': 'busy', 'holder_moved': False, 'duration': 1.2346, 'commands': [],
                   'plan': None, 'swept_patch_ids': []}
    doc = result_document(req, 'succeeded', '', swept_ids=np.array([4, 9]))
    assert doc['swept_patch_ids'] == [4, 9] and json.loads(json.dumps(doc)) == doc
