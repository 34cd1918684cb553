"""One active controller per command interface (docs/lifecycle.md): the claim topic.

Lockstep stacks on the lecture's 2R arm with a second controller (pd_gravity, another node
name): activating it while the stack's controller is active is refused with one line that
names the active one, by `robot-control controller activate` and by the lifecycle service;
`--switch-from` still switches; a claim left by a killed controller does not block.
"""
from __future__ import annotations

import signal
import time

import pytest
from support.stack import CONFIG
from test_controller_cli import cli

from robot_control.ros.messages import command_stamp
from robot_control.ros.names import CLAIM_LEASE, claim_refusal
from robot_control.testing import Stack

CTL = 'computed_torque_controller'
SECOND = 'pd_gravity_controller'
STATE_WAIT = 120.0
REFUSAL = claim_refusal(f'/{CTL}', 'effort_controller/commands')


def test_activating_a_second_controller_is_refused_while_one_is_active(tmp_path) -> None:
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               duration=0.0, work_dir=tmp_path / 'w') as stack:
        node = stack.node
        stack.add_controller(SECOND, 'pd_gravity')
        stack.states.wait_count(100, STATE_WAIT, 'states')
        # the attack: a second activation, by the CLI and by the lifecycle service
        r = cli(stack, 'activate', SECOND)
        assert r.returncode == 1 and r.stderr.splitlines() == [
            f'robot-control controller: /{SECOND}: {REFUSAL}'], r.stderr
        assert not node.change_state(SECOND, 'activate')
        assert (node.lifecycle_state(CTL), node.lifecycle_state(SECOND)) == ('active', 'inactive')
        # the active one keeps commanding, one command per state
        n = len(stack.commands)
        stack.commands.wait_count(n + 50, STATE_WAIT, 'commands after the refusals')
        # a switch still works
        r = cli(stack, 'activate', SECOND, '--switch-from', CTL)
        assert r.returncode == 0 and f'/{CTL} deactivated, /{SECOND} activated' in r.stdout, r.stderr
        assert (node.lifecycle_state(CTL), node.lifecycle_state(SECOND)) == ('inactive', 'active')
        # and the other way round: the old one is refused now
        r = cli(stack, 'activate', CTL)
        assert r.returncode == 1 and claim_refusal(f'/{SECOND}', 'effort_controller/commands') in r.stderr
        n = len(stack.commands)
        stack.commands.wait_count(n + 50, STATE_WAIT, 'commands of the second controller')
        stack.stop()
        plant, second, ctl = stack.stats['sim_plant'], stack.stats[SECOND], stack.stats[CTL]
        stamps = [command_stamp(c) for c in stack.commands.msgs]
        log = (tmp_path / 'w' / f'{SECOND}.log').read_text()
        ctl_log = (tmp_path / 'w' / f'{CTL}.log').read_text()
    print(f"plant: {plant['states']} states, {plant['commands']} commands, "
          f"{plant['unpaired_commands']} unpaired")
    assert plant['unpaired_commands'] == 0
    assert len(set(stamps)) == len(stamps)
    # each attempt refused, one line per refusal in the refused node's log. A request can be refused
    # twice: a client without a reply in 2 s asks the state, and sends it again (L45: the new node
    # first waited out its discovery age, so the CLI's request was refused, re-sent, refused again)
    assert second['activations'] == 1 and second['activations_refused'] >= 2
    assert log.count(REFUSAL) == second['activations_refused']
    assert ctl['activations_refused'] >= 1 and ctl['claims_lost'] == 0 == second['claims_lost']
    refused_ctl = claim_refusal(f'/{SECOND}', 'effort_controller/commands')
    assert ctl_log.count(refused_ctl) == ctl['activations_refused']


def test_a_claim_left_by_a_killed_controller_does_not_block(tmp_path) -> None:
    with Stack(CONFIG, case='fast', law='computed_torque', mode='lockstep', mass_error=0.10, com_error=0.05,
               duration=0.0, command_timeout=0.2, work_dir=tmp_path / 'w') as stack:
        node = stack.node
        stack.add_controller(SECOND, 'pd_gravity')
        # at once, while discovery may still be under way: the commands it sees stand for the claim
        assert not node.change_state(SECOND, 'activate')        # held
        stack.procs[CTL].send_signal(signal.SIGKILL)            # no release: its claim stays latched
        stack.procs[CTL].wait()
        t0 = time.monotonic()
        # the graph keeps a killed node for 20 s (Fast DDS lease); the claim's lease is 2 s
        time.sleep(CLAIM_LEASE + 0.2)
        assert node.change_state(SECOND, 'activate'), 'the dead claim blocked the activation'
        took = time.monotonic() - t0
        n = len(stack.commands)
        stack.commands.wait_count(n + 50, STATE_WAIT, 'commands of the second controller')
        stack.stop()
        plant = stack.stats['sim_plant']
    print(f"activated {took:.2f} s after the kill; plant: {plant['timeouts']} timeouts, "
          f"{plant['unpaired_commands']} unpaired")
    assert plant['unpaired_commands'] == 0 and stack.stats[SECOND]['activations'] == 1


if __name__ == '__main__':
    raise SystemExit(pytest.main([__file__, '-x', '-q', '-s']))
