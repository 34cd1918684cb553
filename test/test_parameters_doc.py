"""docs/parameters.md is generated from robot_control/params/parameters.yaml: it must be current."""
from __future__ import annotations

from robot_control.params import docs
from robot_control.params.schema import SCHEMA


def test_the_parameters_page_is_current() -> None:
    assert docs.DOC_PATH.is_file(), f'{docs.DOC_PATH} is missing: run `{docs.REGENERATE}`'
    assert docs.DOC_PATH.read_text() == docs.parameters_markdown(), \
        f'docs/parameters.md is stale (parameters.yaml changed): run `{docs.REGENERATE}` and commit it'


def test_the_page_lists_every_parameter_once() -> None:
    text = docs.parameters_markdown()
    for name in SCHEMA:
        assert text.count(f'| `{name}` |') == 1, name
    assert '| `plant.rate_hz` | double | `200.0` | read-only | sim_plant, trajectory_publisher*, ' in text
    assert '| `plant.damping` | double | `10.0` | live | sim_plant |' in text
