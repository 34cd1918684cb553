"""docs/foxglove_layout.json: it parses, and every topic its panels name is one the view serves."""
from __future__ import annotations

import json
from pathlib import Path

from robot_control.bag.tf import TF_NAME
from robot_control.nodes.foxglove_view import TIP_PATHS_NAME, VIEW_TOPICS

LAYOUT = Path(__file__).resolve().parents[1] / 'docs' / 'foxglove_layout.json'


def test_the_layout_names_only_served_topics() -> None:
    layout = json.loads(LAYOUT.read_text())
    served = {'/' + n for n in [*VIEW_TOPICS, TF_NAME, TIP_PATHS_NAME]}
    panels = layout['configById']
    named = set()
    for cfg in panels.values():
        named |= {p['value'].split('.')[0] for p in cfg.get('paths', [])}
        named |= set(cfg.get('topics', {}))
        named |= {layer['topic'] for layer in cfg.get('layers', {}).values() if layer.get('topic')}
    assert named and named <= served, named - served
    assert {'3D!arm', 'Plot!position_error', 'Plot!torque'} <= set(panels)

    def leaves(node: object) -> set[str]:
        return {node} if isinstance(node, str) else leaves(node['first']) | leaves(node['second'])
    assert leaves(layout['layout']) == set(panels)   # every panel is placed, and only those
