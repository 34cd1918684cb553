"""docs/parameters.md, generated from the schema (robot_control/params/parameters.yaml).

    python -m robot_control.params.docs > docs/parameters.md    (or: --write)

test/test_parameters_doc.py fails when the committed page is not what this writes.
"""
from __future__ import annotations

import sys
from pathlib import Path

import yaml

from robot_control.params.schema import SCHEMA, SCHEMA_FILE, STACK_NODES, Spec

__all__ = ['DOC_PATH', 'REGENERATE', 'parameters_markdown', 'main']

#: Where the page lives in the repository.
DOC_PATH = Path(__file__).resolve().parents[2] / 'docs' / 'parameters.md'
REGENERATE = 'python -m robot_control.params.docs --write'

_TITLES = {'': 'Node settings', 'trajectory': 'trajectory: the reference motion',
           'controller': 'controller: the control law',
           'servo': 'servo: the servo hardware (plant.mode servo)',
           'plant': 'plant: the simulated arm (sim_plant)',
           'constraints': "constraints: goals on ~/joint_trajectory (joint_trajectory_controller's)"}


def _cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def _default(s: Spec) -> str:
    if not s.has_default:
        return '(none)'
    text = yaml.safe_dump(s.default, default_flow_style=True, width=10 ** 6).strip()
    text = text.removesuffix('...').strip()
    return f'`{text}`'


def _declared(s: Spec) -> str:
    nodes = []
    for n in s.nodes:
        nodes.append(n if s.declared_in(n) or not s.has_default else f'{n}*')
    return ', '.join(nodes)


def _section(name: str) -> str:
    return name.split('.', 1)[0] if '.' in name else ''


def parameters_markdown() -> str:
    """The page: a table per section, from the schema, in the file's order."""
    sections: dict[str, list[Spec]] = {}
    for name, s in SCHEMA.items():
        sections.setdefault(_section(name), []).append(s)
    out = [
        '# Parameters',
        '',
        f'<!-- Generated from robot_control/params/{SCHEMA_FILE.name}: do not edit; run `{REGENERATE}`. -->',
        '',
        f'Every parameter of the stack nodes ({", ".join(STACK_NODES)}), as '
        f'`robot_control/params/{SCHEMA_FILE.name}` defines it: one entry per parameter, in '
        "generate_parameter_library's layout. The same params file configures every node and the offline "
        'tools; a key that no node of its section reads is refused with a "did you mean" hint.',
        '',
        '- **read-only**: read once at start-up; a runtime set (`ros2 param set`, set_parameters) is refused '
        'with "read-only at runtime: restart the node". **live**: may be set while the node runs, checked '
        'by the schema and then by the node (the law is rebuilt), in force from the next control step, '
        'in the nodes that take runtime sets (sim_plant, computed_torque_controller); '
        'the others refuse every set.',
        '- **nodes**: the nodes that read it. A node marked `*` does not declare it: it reads it from the '
        'params file when it is there, else the same default.',
        '- **validation**: `[lo, hi]` inclusive, `(lo, hi)` exclusive; for arrays each element. Every double '
        'is finite. `mapping`: a nested section whose keys are free (the robot, the cases).',
        '',
    ]
    for key, specs in sections.items():
        out += [f'## {_TITLES.get(key, key)}', '',
                '| name | type | default | read-only/live | nodes | validation | description |',
                '|---|---|---|---|---|---|---|']
        for s in specs:
            cells = [f'`{s.name}`', s.type, _default(s), 'read-only' if s.read_only else 'live', _declared(s),
                     s.range_text(), s.description]
            out.append('| ' + ' | '.join(_cell(c) for c in cells) + ' |')
        out.append('')
    return '\n'.join(out)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    text = parameters_markdown()
    if args == ['--write']:
        DOC_PATH.write_text(text)
        print(f'wrote {DOC_PATH}')
    elif not args:
        sys.stdout.write(text)
    else:
        print(f'usage: python -m robot_control.params.docs [--write]   ({DOC_PATH.name}: stdout, or written)',
              file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
