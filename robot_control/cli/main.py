"""robot-control: the user-facing command (study, run, report, bag, topic, controller, view)."""
from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from robot_control.core.validation import ConfigError, ModelError, capped


def _cmd_study(a: argparse.Namespace) -> int:
    if a.name == 'five_axis_servo':  # through the stack (lockstep runs), not offline
        from robot_control.studies.servo import format_servo_table, run_servo_study
        servo = run_servo_study(out=None if a.no_plots else Path(a.out or 'out/study'), config=a.config,
                                bags=a.bags)
        print(json.dumps(servo, indent=1) if a.json else format_servo_table(servo))
        return 0
    if a.name == 'identification':   # offline, on the three shipped arms
        from robot_control.studies.identification_study import (
            ROBOTS,
            format_identification_study,
            run_identification_study,
        )
        ident = run_identification_study(robots=a.robots or tuple(ROBOTS),
                                         out=None if a.no_plots else Path(a.out or 'out/identification'))
        print(json.dumps(ident, indent=1) if a.json else format_identification_study(ident))
        return 0
    if a.name == 'robustness':
        from robot_control.studies.robustness import LAWS, LEVELS, format_robustness, run_robustness
        from robot_control.studies.study import config_path
        out = Path(a.out or 'out/robustness')
        result = run_robustness(config_path('lecture_2r', a.config), levels=a.levels or LEVELS, runs=a.runs,
                                seed=a.seed, laws=a.laws or LAWS, out=None if a.no_plots else out,
                                method=a.method)
        print(json.dumps(result, indent=1) if a.json else format_robustness(result))
        return 0
    from robot_control.studies.study import format_table, run_study
    result = run_study(a.name, modes=a.modes, out=None if a.no_plots else Path(a.out or 'out/study'),
                       config=a.config, bags=a.bags)
    print(json.dumps(result, indent=1) if a.json else format_table(result))
    return 0


def _this_command() -> str:
    """How the user ran us, to repeat in a hint: `.venv/bin/robot-control` as typed, else the
    console script's name (on PATH after `. .venv/bin/activate` or a colcon install)."""
    argv0 = sys.argv[0] if sys.argv and sys.argv[0] else ''
    if Path(argv0).name == 'robot-control':
        return shlex.quote(argv0)
    return 'robot-control'


def _start_fork_server(allow_network: bool) -> None:
    """The nodes' fork server, started before anything heavy is imported: its own imports (numpy,
    rclpy, Pinocchio: 0.35 s) overlap the runner's, its parser's and its checks."""
    import os

    from robot_control.launch import NODES, forkserver
    from robot_control.ros import env as ros_env
    if forkserver.enabled(os.environ):
        forkserver.server_for(ros_env.ros_environment(1, allow_network=allow_network), list(NODES.values()))


def _cmd_run(a: argparse.Namespace) -> int:
    import faulthandler
    import os
    import signal
    try:  # `kill -USR1 PID`: where a run is stuck, every thread's stack on stderr
        faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
    except (AttributeError, ValueError, OSError):
        pass  # no stderr file to write to (an embedding caller's)

    from robot_control.ros import env as ros_env
    _start_fork_server(a.allow_network)   # started already by main(); here for other callers
    from robot_control.launch.runner import RunError, RunInterrupted, RunOptions, format_summary, run
    ignored = [] if a.allow_network else ros_env.ignored_settings()
    if ignored:  # the one line: what the user set, and that the run stays on this host anyway
        print(f'robot-control run: {", ".join(ignored)} ignored: the nodes stay on this host '
              f'(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); pass --allow-network to use the network',
              file=sys.stderr, flush=True)

    def on_start(d: int) -> None:
        ns = " namespace /" + a.namespace.strip("/") if a.namespace else ""
        if a.allow_network:
            rng = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip() or 'SUBNET'
            env = dict(os.environ, ROS_DOMAIN_ID=str(d), ROS_AUTOMATIC_DISCOVERY_RANGE=rng)
            # `robot-control topic` stays loopback-only: no inspect command to offer here
            print(f'robot-control run: domain {d}{ns}, discovery range {rng}\n'
                  f'robot-control run: {ros_env.network_warning(env).removeprefix("[WARN] robot_control: ")}',
                  file=sys.stderr, flush=True)
            return
        print(f'robot-control run: domain {d}{ns}; inspect it with: ROS_DOMAIN_ID={d} '
              f'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST {_this_command()} topic list', file=sys.stderr,
              flush=True)

    opts = RunOptions(config=Path(a.config), law=a.law, case=a.case, mode=a.mode,
                      bag=Path(a.bag) if a.bag else None, mass_error=a.mass_error, com_error=a.com_error,
                      error_sign=a.error_sign, model_file=Path(a.model_file) if a.model_file else None,
                      command_timeout=a.command_timeout,
                      compare_offline=not a.no_compare, realtime_priority=a.realtime_priority, rate_hz=a.rate,
                      namespace=a.namespace, remaps=tuple(a.remap),
                      domain_id=_domain(a.domain_id, a.allow_network), allow_network=a.allow_network,
                      on_start=on_start)
    import signal

    def _terminate(signum: int, frame: object) -> None:  # SIGTERM: stop as on Ctrl-C, bag finalised
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    # Ctrl-C and `kill -INT` stop the run, also when started from a script's `cmd &`, whose
    # children inherit SIGINT ignored (and Python then leaves it ignored)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        summary = run(opts)
    except RunInterrupted as exc:
        print(f'robot-control run: {capped(str(exc))}', file=sys.stderr)
        return 130
    except RunError as exc:
        print(f'robot-control run: {capped(str(exc))}', file=sys.stderr)
        return 1
    print(json.dumps(summary, indent=1) if a.json else format_summary(summary))
    if not summary['messages']['all_recorded']:
        print('robot-control run: the bag does not hold every published message', file=sys.stderr)
        return 1
    if summary['health']['degraded'] and not a.allow_degraded:
        print(f"robot-control run: {summary['health']['verdict']} (pass --allow-degraded to accept)",
              file=sys.stderr)
        return EXIT_DEGRADED
    return 0


#: A run that completed but crossed a health threshold (runner.health).
EXIT_DEGRADED = 3


def _domain(flag: int | None, allow_network: bool = False) -> int | None:
    """--domain-id, else the user's ROS_DOMAIN_ID (0 only with --allow-network), else None: the
    runner allocates one."""
    import os

    from robot_control.ros import env as ros_env
    value = flag if flag is not None else os.environ.get('ROS_DOMAIN_ID', '').strip() or None
    if value is None:
        return None
    try:
        return ros_env.validate_domain_id(value, allow_zero=allow_network)
    except ValueError as exc:
        raise ConfigError(f'{"--domain-id" if flag is not None else "ROS_DOMAIN_ID"}: {exc}') from None


def _cmd_report(a: argparse.Namespace) -> int:
    from robot_control.studies.report import main as report_main
    return report_main(a)


def _cmd_identify(a: argparse.Namespace) -> int:
    from robot_control.studies.identification import (
        IdentifyError,
        format_identification,
        identify_bags,
        write_model_file,
    )
    try:
        result, extra = identify_bags(a.bags, a.config, window=a.smooth, prior_weight=a.prior_weight)
    except IdentifyError as exc:
        print(f'robot-control identify: {capped(str(exc))}', file=sys.stderr)
        return 2
    write_model_file(a.out, extra['content'])
    print(format_identification(result, extra['prior'], extra['nominal']))
    print(f'wrote {a.out}: use it with -p controller.model_file:={a.out} (or in the params file)')
    return 0


def _cmd_bag(a: argparse.Namespace) -> int:
    from robot_control.cli.bag import main as bag_main
    return bag_main(a)


def _run_epilog(config: str | None) -> str:
    """What `run --help` lists: the laws, and the cases of the params file named before --help."""
    from robot_control.core.laws import LAWS, SERVO_LAWS
    from robot_control.params.config import (  # here: pinocchio loads only for --help
        load_params,
        param,
        plant_mode,
    )
    text = f'laws: {", ".join(LAWS)}'
    if config is None:
        return text + '\ncases: name a params file before --help to list its cases (run CONFIG --help)'
    try:
        cases = param(load_params(config, 'trajectory_publisher'), 'trajectory.cases', {})
        law = param(load_params(config, 'computed_torque_controller'), 'controller.law', '')
        mode = plant_mode(load_params(config, 'sim_plant'))
    except (ConfigError, OSError, ValueError) as exc:
        return text + f'\ncases: cannot read {config}: {exc}'
    # only the laws this file's plant takes: positions for the servo plant, efforts otherwise
    laws = [n for n in LAWS if (n in SERVO_LAWS) == (mode == 'servo')]
    other = '' if mode == 'servo' else f'; {", ".join(SERVO_LAWS)} need plant.mode servo in the params file'
    return (f'laws for its {mode} plant: {", ".join(laws)} (default in {config}: {law or "none"}{other})\n'
            f'cases in {config}: {", ".join(sorted(cases)) or "none"}')


def build_parser(run_config: str | None = None) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='robot-control', description=__doc__)
    sub = p.add_subparsers(dest='command', required=True)

    s = sub.add_parser('study',
                       help="reproduce the lecture's results tables, with plots (lecture_2r offline; "
                       "five_axis_servo: plain / PD-equivalent / model-based reference shaping through the "
                       "stack; "
                       "robustness: error against model uncertainty, per law; identification: prior, "
                       "identified and exact models, and the adaptive law)")
    s.add_argument('name', choices=['lecture_2r', 'five_axis_servo', 'robustness', 'identification'],
                   help='which study')
    s.add_argument('--config', default=None,
                   help='params file (default: config/<name>.yaml; robustness: config/lecture_2r.yaml)')
    s.add_argument('--modes', nargs='+', default=['sampled', 'continuous'], choices=['sampled', 'continuous'],
                   help='lecture_2r only (robustness is sampled)')
    s.add_argument('--out', default=None,
                   help='folder for the PNG plots (default: out/study, out/robustness, out/identification)')
    s.add_argument('--levels', nargs='+', type=float, default=None,
                   help='robustness: uncertainty levels as fractions (default: 0 0.05 ... 0.30)')
    s.add_argument('--runs', type=int, default=30,
                   help='robustness: seeded random models per level (default 30)')
    s.add_argument('--seed', type=int, default=0, help='robustness: seed of the draws')
    s.add_argument('--laws', nargs='+', default=None, help='robustness: laws (default: the six)')
    s.add_argument('--method', default='batched', choices=['batched', 'serial'],
                   help='robustness: vectorised across runs, or one run at a time (the baseline)')
    s.add_argument('--no-plots', action='store_true')
    s.add_argument('--robots', nargs='+', default=None, choices=['lecture_2r', 'five_axis', 'panda'],
                   help='identification: which arms (default: all three)')
    s.add_argument('--bags', default=None,
                   help="lecture_2r: a bag of each sampled run, in the stack's layout, in this new folder "
                   "(for Foxglove); five_axis_servo: keep the runs' bags in this folder")
    s.add_argument('--json', action='store_true', help='print the numbers as JSON')
    s.set_defaults(func=_cmd_study)

    r = sub.add_parser('run', help='run a case on the ROS 2 stack (four processes over DDS) and record it',
                       epilog=_run_epilog(run_config), formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument('config', help='params file, e.g. config/lecture_2r.yaml')
    r.add_argument('--law', default=None, help='control law (default: controller.law)')
    r.add_argument('--case', default=None, help='trajectory case, e.g. fast or slow')
    r.add_argument('--mode', default='lockstep', choices=['lockstep', 'realtime'])
    r.add_argument('--bag', default=None, help='bag directory to create')
    r.add_argument('--mass-error', type=float, default=None,
                   help='fractional mass error of the controller model')
    r.add_argument('--com-error', type=float, default=None,
                   help='fractional CG error of the controller model')
    r.add_argument('--model-file', default=None, metavar='FILE',
                   help="the controller's model from robot-control identify (controller.model_file)")
    r.add_argument('--error-sign', type=float, default=None, choices=[-1.0, 1.0])
    r.add_argument('--command-timeout', type=float, default=None, help='plant command timeout (s, wall)')
    r.add_argument('--no-compare', action='store_true', help='skip the offline comparison')
    r.add_argument('--allow-degraded', action='store_true',
                   help='exit 0 even when the run crossed a health threshold (else exit 3)')
    r.add_argument('--realtime-priority', type=int, default=None,
                   help='SCHED_FIFO priority of the plant and controller '
                        '(default: 50 in realtime, 0 in lockstep; 0: off)')
    r.add_argument('--rate', type=float, default=None, help='control rate in Hz (default: plant.rate_hz)')
    r.add_argument('--namespace', default=None, help='run the whole stack in this namespace (e.g. arm1)')
    r.add_argument('--remap', action='append', default=[], metavar='FROM:=TO', help='a remap for every node')
    r.add_argument('--domain-id', type=int, default=None,
                   help='DDS domain (default: $ROS_DOMAIN_ID if set, else a free one); 0 is refused')
    r.add_argument('--allow-network', action='store_true',
                   help='let DDS leave this host: keep $ROS_AUTOMATIC_DISCOVERY_RANGE (unset: SUBNET) and '
                        '$ROS_STATIC_PEERS, accept domain 0, UDP on every interface '
                        '(one warning line names them); default: loopback only on a private domain')
    r.add_argument('--json', action='store_true')
    r.set_defaults(func=_cmd_run)

    rp = sub.add_parser('report', help='tables and plots from bags')
    rp.add_argument('bags', nargs='+')
    rp.add_argument('--out', default='out/report')
    rp.add_argument('--config', default=None, help='params file of the robot (for tip errors)')
    rp.add_argument('--log', action='store_true', help='log-scale error plots')
    rp.add_argument('--json', action='store_true')
    rp.set_defaults(func=_cmd_report)

    i = sub.add_parser('identify', help="the arm's dynamic parameters from bags of its runs (a model file)")
    i.add_argument('bags', nargs='+', help='bags of runs with the plant (an excitation case is best)')
    i.add_argument('--config', required=True,
                   help="params file of the robot (the prior: its controller's model)")
    i.add_argument('--out', default='out/model.yaml', help='the model file to write')
    i.add_argument('--smooth', type=int, default=0, metavar='N',
                   help='zero-phase smoothing of the states over N samples (odd, >= 5) against encoder noise')
    i.add_argument('--prior-weight', type=float, default=1e-3,
                   help="the prior's pull on what the data leave free (default 1e-3)")
    i.set_defaults(func=_cmd_identify)

    b = sub.add_parser('bag', help='info, reindex, play')
    b.add_argument('verb', choices=['info', 'reindex', 'play'])
    b.add_argument('bag')
    b.add_argument('rest', nargs=argparse.REMAINDER)
    b.set_defaults(func=_cmd_bag)

    t = sub.add_parser('topic', help='list, echo, hz, info (like ros2 topic)', add_help=False)
    t.add_argument('rest', nargs=argparse.REMAINDER)
    t.set_defaults(func=lambda a: __import__('robot_control.ros.topic_tool', fromlist=['main']).main(a.rest))

    v = sub.add_parser('view', help='a live Foxglove view of a running stack (WebSocket, port 8765)',
                       add_help=False)
    v.add_argument('rest', nargs=argparse.REMAINDER)
    v.set_defaults(func=lambda a: __import__('robot_control.nodes.foxglove_view',
                                             fromlist=['main']).main(a.rest))

    c = sub.add_parser('controller',
                       help='list | activate NAME | deactivate NAME | send-trajectory FILE.yaml',
                       add_help=False)
    c.add_argument('rest', nargs=argparse.REMAINDER)
    c.set_defaults(func=lambda a: __import__('robot_control.ros.controller_tool',
                                             fromlist=['main']).main(a.rest))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['topic']:  # its own parser, --help included (argparse would take --help for ours)
        from robot_control.ros.topic_tool import main as topic_main
        return topic_main(argv[1:])
    if argv[:1] == ['view']:  # the live Foxglove view: its own parser
        from robot_control.nodes.foxglove_view import main as view_main
        return view_main(argv[1:])
    if argv[:1] == ['controller']:  # the same: its own parser and exit codes (2: bad arguments or file)
        from robot_control.ros.controller_tool import main as controller_main
        return controller_main(argv[1:])
    run_config = None
    if argv[:1] == ['run'] and {'-h', '--help'} & set(argv):
        run_config = next((a for a in argv[1:] if not a.startswith('-')), None)
    elif argv[:1] == ['run']:
        _start_fork_server('--allow-network' in argv)
    args = build_parser(run_config).parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ConfigError, ModelError, ValueError, OSError, RuntimeError) as exc:
        print(f'robot-control {args.command}: {capped(str(exc))}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'robot-control {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
