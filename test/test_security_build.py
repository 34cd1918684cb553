"""Issue 9 item 4: the shipped Fast DDS has no DDS Security (static evidence, no DDS started).

The README says the stack cannot run SROS2 (DDS Security) with the pinned wheels, and keeps
other participants out with a private loopback domain instead. These tests pin the evidence
for that statement on the installed libraries, so that a wheel upgrade that brings DDS
Security fails here and says so, rather than leaving the README wrong. The live refusal (an
SROS2 environment on a real node) is in test/stack/test_security.py.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

# What Fast DDS's builtin security plugins are named in a library built with -DSECURITY=ON
# (rmw_fastrtps passes these names as dds.sec.*.plugin properties).
BUILTIN_PLUGINS = (b'builtin.PKI-DH', b'builtin.Access-Permissions', b'builtin.AES-GCM-GMAC')
# rmw_fastrtps_shared_cpp's participant.cpp, compiled only when HAVE_SECURITY is 0.
RMW_NO_SECURITY = b"This Fast DDS version doesn't have the security libraries"
UPGRADE_HINT = ('this Fast DDS may have DDS Security now: build the secure mode of issue 9 item 4 '
                'and update the README')


def _venv_file(*parts: str) -> Path:
    path = Path(sys.prefix, *parts)
    if not path.exists():
        pytest.skip(f'{path} not installed here (not the pip venv of .ci/setup)')
    return path


def test_fastdds_config_header_says_security_is_off() -> None:
    text = _venv_file('include', 'fastrtps', 'config.h').read_text()
    assert '#define HAVE_SECURITY 0' in text, UPGRADE_HINT
    # OpenSSL is linked for TLS over TCP, not for DDS Security.
    assert '#define TLS_FOUND 1' in text


def test_fastdds_library_has_no_builtin_security_plugins() -> None:
    data = _venv_file('lib', 'libfastrtps.so').read_bytes()
    assert b'PID_IDENTITY_TOKEN but security is disabled' in data  # the HAVE_SECURITY=0 branch
    found = [p.decode() for p in BUILTIN_PLUGINS if p in data]
    assert found == [], f'{UPGRADE_HINT} (found {found})'


def test_rmw_was_built_without_security() -> None:
    data = _venv_file('lib', 'librmw_fastrtps_shared_cpp.so').read_bytes()
    assert RMW_NO_SECURITY in data, UPGRADE_HINT
    assert b'builtin.PKI-DH' not in data, UPGRADE_HINT
