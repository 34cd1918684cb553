"""msgdefs: full ros2msg definitions in rosbag2's layout, checked against rosbags and RIHS01."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from robot_control.bag import msgdefs
from robot_control.bag.msgdefs import MessageDefinitionError, message_definition, type_description_hash

DELIM = '=' * 80


def _share(pkg: str, name: str) -> str:
    path = Path(sys.prefix) / 'share' / pkg / 'msg' / f'{name}.msg'
    return path.read_text('utf-8')


def _sections(text: str) -> list[str]:
    """Names after each delimiter, in order."""
    lines = text.split('\n')
    return [lines[i + 1][len('MSG: '):] for i, line in enumerate(lines) if line == DELIM]


def test_joint_state_layout_matches_rosbag2() -> None:
    text = message_definition('sensor_msgs/msg/JointState')
    # Own text first, verbatim, then each dependency once, depth first in sorted order.
    own = _share('sensor_msgs', 'JointState')
    header = _share('std_msgs', 'Header')
    time_ = _share('builtin_interfaces', 'Time')
    expected = (own + f'\n{DELIM}\nMSG: std_msgs/Header\n' + header
                + f'\n{DELIM}\nMSG: builtin_interfaces/Time\n' + time_)
    assert text == expected
    assert 'MSG: std_msgs/Header\n' in text
    assert 'MSG: builtin_interfaces/Time\n' in text
    assert _sections(text) == ['std_msgs/Header', 'builtin_interfaces/Time']


@pytest.mark.parametrize('type_name', [
    'sensor_msgs/msg/JointState',
    'geometry_msgs/msg/PoseWithCovarianceStamped',
    'diagnostic_msgs/msg/DiagnosticArray',
    'trajectory_msgs/msg/JointTrajectory',
    'nav_msgs/msg/Odometry',
])
def test_definition_is_complete_per_rosbags_and_type_hash(type_name: str) -> None:
    text = message_definition(type_name)
    sections = _sections(text)
    assert len(sections) == len(set(sections)), 'a dependency appears twice'
    # rosbags parses the concatenated text; the types it builds must hash to the official
    # RIHS01 (only possible when every nested definition is present and correct).
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == type_description_hash(type_name)
    assert type_description_hash(type_name).startswith('RIHS01_')


def test_same_package_bare_reference_is_qualified() -> None:
    # DiagnosticArray.msg says 'DiagnosticStatus[] status' (no package).
    text = message_definition('diagnostic_msgs/msg/DiagnosticArray')
    assert 'MSG: diagnostic_msgs/DiagnosticStatus\n' in text
    assert 'MSG: diagnostic_msgs/KeyValue\n' in text


def test_dependencies_visited_in_sorted_depth_first_order() -> None:
    # rosbag2 walks a std::set (sorted) depth first: DiagnosticStatus before std_msgs/Header,
    # and KeyValue (needed by DiagnosticStatus) right after it.
    sections = _sections(message_definition('diagnostic_msgs/msg/DiagnosticArray'))
    assert sections == ['diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue',
                        'std_msgs/Header', 'builtin_interfaces/Time']


def test_missing_type_raises_lookup_error_naming_it() -> None:
    with pytest.raises(MessageDefinitionError, match='no_such_pkg/msg/Nope') as info:
        message_definition('no_such_pkg/msg/Nope')
    assert isinstance(info.value, LookupError)
    with pytest.raises(MessageDefinitionError, match='not a type'):
        message_definition('not a type')


def test_missing_dependency_names_root_type(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    msg_dir = tmp_path / 'share' / 'demo_pkg' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Broken.msg').write_text('demo_pkg/Missing part\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    msgdefs.clear_cache()
    try:
        with pytest.raises(MessageDefinitionError) as info:
            message_definition('demo_pkg/msg/Broken')
        assert 'demo_pkg/msg/Broken' in str(info.value)
        assert 'demo_pkg/Missing' in str(info.value)
    finally:
        msgdefs.clear_cache()


def test_ament_prefix_path_is_searched_first(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    msg_dir = tmp_path / 'share' / 'demo_pkg' / 'msg'
    msg_dir.mkdir(parents=True)
    (msg_dir / 'Outer.msg').write_text('# outer\nInner[3] inner\nstd_msgs/Header header\n')
    (msg_dir / 'Inner.msg').write_text('float64 x\nint32 FOO=1\n')
    # An override of a standard package must win over sys.prefix.
    std_dir = tmp_path / 'share' / 'std_msgs' / 'msg'
    std_dir.mkdir(parents=True)
    (std_dir / 'Header.msg').write_text('uint32 overridden\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    msgdefs.clear_cache()
    try:
        text = message_definition('demo_pkg/msg/Outer')
        assert text == ('# outer\nInner[3] inner\nstd_msgs/Header header\n'
                        f'\n{DELIM}\nMSG: demo_pkg/Inner\nfloat64 x\nint32 FOO=1\n'
                        f'\n{DELIM}\nMSG: std_msgs/Header\nuint32 overridden\n')
        assert msgdefs.interface_prefixes()[0] == tmp_path
    finally:
        msgdefs.clear_cache()


def test_results_are_cached() -> None:
    first = message_definition('sensor_msgs/msg/JointState')
    assert message_definition('sensor_msgs/msg/JointState') is first


def test_type_hash_empty_when_unknown() -> None:
    assert type_description_hash('no_such_pkg/msg/Nope') == ''
