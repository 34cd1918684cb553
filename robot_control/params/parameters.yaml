# The stack's parameters: the one place each is defined (robot_control/params/schema.py loads it).
# Written as generate_parameter_library's YAML is (ros2_controllers). Per parameter:
#   type           double, int, bool, string, double_array, int_array, string_array; ours: string_list
#                  (a string or a list of strings), cpus (a CPU list), mapping (a nested section whose
#                  keys are free, e.g. the robot's joints or the trajectory's cases: its builder reads it)
#   default_value  absent: required or optional, the config builders decide
#   read_only      true: read once at start-up, a runtime set is refused ("read-only at runtime:
#                  restart the node"); false: live, may be set with set_parameters while the node runs
#                  and is in force from the next control step (in the nodes that take runtime sets:
#                  sim_plant and computed_torque_controller; the others refuse every set)
#   description    one line (folded) for the descriptor, the docs and the error messages
#   validation     all inclusive unless named otherwise: bounds<>: [lo, hi], gt<>: [lo] (exclusive),
#                  lt<>: [hi] (exclusive), one_of<>: [[...]], and for arrays element_bounds<>: [lo, hi]
#                  and element_gt<>: [lo]. Every double is finite.
#   nodes          the stack nodes that read it (a params file key no node of its section reads is
#                  an error with a "did you mean" hint)
#   declared_by    ours: the nodes that declare it with its default at start-up (absent: every node of
#                  `nodes`, when it has a default); the other readers take it from the params file when
#                  it is there (their config builders use the same default)
# docs/parameters.md is generated from this file: python -m robot_control.params.docs --write
case:
  type: string
  default_value: ''
  read_only: true
  description: 'Trajectory case from trajectory.cases (empty: trajectory.duration)'
  nodes: [sim_plant, trajectory_publisher]
robot:
  type: mapping
  read_only: true
  description: >-
    The robot model: a YAML chain (joints, gravity, tip, payload, one mapping per joint) or a URDF
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
robot_description:
  type: string
  read_only: true
  description: URDF text of the robot
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
trajectory:
  kind:
    type: string
    read_only: true
    description: >-
      joint or cartesian via points, or excitation: a Fourier series per joint about the first
      point, for identification (trajectory.harmonics, trajectory.excitation_seed)
    validation:
      one_of<>: [[joint, cartesian, excitation]]
    nodes: [sim_plant, trajectory_publisher]
  ik:
    type: string
    default_value: dls
    read_only: true
    declared_by: []
    description: IK for cartesian via points
    validation:
      one_of<>: [[planar_2r, dls]]
    nodes: [sim_plant, trajectory_publisher]
  elbow:
    type: int
    default_value: 1
    read_only: true
    declared_by: []
    description: Branch of the planar 2R IK
    validation:
      one_of<>: [[-1, 1]]
    nodes: [sim_plant, trajectory_publisher]
  task_axes:
    type: int_array
    default_value: [0, 1, 2]
    read_only: true
    declared_by: []
    description: Tip axes (0 x, 1 y, 2 z) of the cartesian task
    validation:
      element_bounds<>: [0, 2]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  points:
    type: double_array
    read_only: true
    description: Via points, flattened (rad, deg or m)
    validation:
      element_bounds<>: [-1.0e4, 1.0e4]
    nodes: [sim_plant, trajectory_publisher]
  time_scaling:
    type: string
    default_value: cubic
    read_only: true
    declared_by: []
    description: Time scaling per segment
    validation:
      one_of<>: [[cubic, quintic]]
    nodes: [sim_plant, trajectory_publisher]
  duration:
    type: double
    read_only: true
    description: Total duration (s) without a case
    validation:
      gt<>: [0.0]
      bounds<>: [0.0, 1.0e7]
    nodes: [sim_plant, trajectory_publisher]
  cases:
    type: mapping
    read_only: true
    description: >-
      Case name -> total duration (s), or -> a mapping of trajectory keys for that case (duration required;
      kind, points, ik_seed, ... override trajectory.*)
    validation:
      gt<>: [0.0]
      bounds<>: [0.0, 1.0e7]
    nodes: [sim_plant, trajectory_publisher]
  units:
    type: string
    default_value: rad
    read_only: true
    declared_by: []
    description: Joint via point units
    validation:
      one_of<>: [[rad, deg]]
    nodes: [sim_plant, trajectory_publisher]
  segment_durations:
    type: double_array
    read_only: true
    description: Relative segment durations (scaled to the total)
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e7]
    nodes: [sim_plant, trajectory_publisher]
  ik_seed:
    type: double_array
    read_only: true
    description: Damped least-squares IK start (rad)
    validation:
      element_bounds<>: [-1.0e3, 1.0e3]
    nodes: [sim_plant, trajectory_publisher]
  harmonics:
    type: int
    default_value: 5
    read_only: true
    declared_by: []
    description: 'Excitation: harmonics of the Fourier series (the base frequency is 1 / duration)'
    validation:
      bounds<>: [1, 20]
    nodes: [sim_plant, trajectory_publisher]
  excitation_seed:
    type: int
    default_value: 0
    read_only: true
    declared_by: []
    description: >-
      Excitation: seed of the coefficient draws; the best-conditioned of 10 draws within the
      limits is kept
    validation:
      bounds<>: [0, 2147483647]
    nodes: [sim_plant, trajectory_publisher]
  max_velocity:
    type: double
    default_value: 1.5
    read_only: true
    declared_by: []
    description: 'Excitation: joint speed bound (rad/s) where the robot states no velocity limit'
    validation:
      gt<>: [0.0]
      bounds<>: [0.0, 100.0]
    nodes: [sim_plant, trajectory_publisher]
controller:
  law:
    type: string
    read_only: false
    description: Control law
    validation:
      one_of<>: [[pd, pd_gravity, computed_torque, feedforward, cartesian_computed_torque,
                  adaptive_computed_torque, reference_shaping, reference_shaping_model, servo_plain,
                  servo_pd_equivalent, servo_model_based]]
    nodes: [computed_torque_controller, trajectory_publisher]
  natural_frequency:
    type: double_array
    read_only: false
    description: 'Per joint (rad/s): Kp = w^2'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e4]
    nodes: [computed_torque_controller, trajectory_publisher]
  damping_ratio:
    type: double_array
    read_only: false
    description: 'Per joint: Kv = 2 zeta w'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 100.0]
    nodes: [computed_torque_controller, trajectory_publisher]
  kp:
    type: double_array
    read_only: false
    description: Per joint position gains (instead of w, zeta)
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e9]
    nodes: [computed_torque_controller, trajectory_publisher]
  kv:
    type: double_array
    read_only: false
    description: Per joint velocity gains
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e6]
    nodes: [computed_torque_controller, trajectory_publisher]
  joint_inertia:
    type: double_array
    read_only: false
    description: >-
      Per joint (kg m^2): the inertia the gains are designed at; laws with alpha = I (pd, pd_gravity,
      reference_shaping*) use Kp J and Kv J
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e6]
    nodes: [computed_torque_controller, trajectory_publisher]
  task_natural_frequency:
    type: double_array
    read_only: false
    description: Per task axis (rad/s)
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e4]
    nodes: [computed_torque_controller, trajectory_publisher]
  task_damping_ratio:
    type: double_array
    read_only: false
    description: Per task axis
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 100.0]
    nodes: [computed_torque_controller, trajectory_publisher]
  adaptation:
    gamma:
      type: double
      default_value: 10.0
      read_only: true
      declared_by: [computed_torque_controller]
      description: >-
        adaptive_computed_torque: adaptation gain, Gamma = gamma diag((|theta_prior| + 1e-3)^2),
        each parameter relative to its prior (0: computed torque with the prior's Christoffel form)
      validation:
        bounds<>: [0.0, 1000.0]
      nodes: [computed_torque_controller, trajectory_publisher]
    freeze:
      type: bool
      default_value: false
      read_only: false
      declared_by: [computed_torque_controller]
      description: 'adaptive_computed_torque: keep the estimate as it is (true) or adapt (false)'
      nodes: [computed_torque_controller, trajectory_publisher]
    lambda:
      type: double_array
      default_value: [0.0]
      read_only: true
      declared_by: [computed_torque_controller]
      description: >-
        adaptive_computed_torque: Lambda per joint (1/s) in s = e' + Lambda e, each above 0 and
        below the joint's Kv (K_D = (Kv - Lambda) M_hat); [0.0]: from Kp and Kv, Lambda + k = Kv and
        Lambda k = Kp, so that the exact model gives computed torque's error dynamics
      validation:
        element_bounds<>: [0.0, 1.0e6]
      nodes: [computed_torque_controller, trajectory_publisher]
  model_file:
    type: string
    default_value: ''
    read_only: true
    description: >-
      The controller's model from `robot-control identify` (its parameters replace the robot
      section's inertias and friction; controller.model_error does not apply then); empty: none
    nodes: [computed_torque_controller, trajectory_publisher]
  model_error:
    mass:
      type: double
      default_value: 0.0
      read_only: false
      declared_by: []
      description: Mass error of the model (fraction)
      validation:
        gt<>: [-1.0]
        lt<>: [1.0]
      nodes: [computed_torque_controller, trajectory_publisher]
    com:
      type: double
      default_value: 0.0
      read_only: false
      declared_by: []
      description: CG error of the model (fraction)
      validation:
        gt<>: [-1.0]
        lt<>: [1.0]
      nodes: [computed_torque_controller, trajectory_publisher]
    sign:
      type: double
      default_value: 1.0
      read_only: false
      declared_by: []
      description: Sign of every error
      validation:
        one_of<>: [[-1.0, 1.0]]
      nodes: [computed_torque_controller, trajectory_publisher]
    seed:
      type: int
      read_only: false
      description: Draw a sign per body from this seed
      validation:
        bounds<>: [0, 2147483647]
      nodes: [computed_torque_controller, trajectory_publisher]
  allow_unstable_gains:
    type: bool
    default_value: false
    read_only: true
    description: >-
      Accept gains, damping and model error past the sampled stability limit (r Kv dt < 2 at
      the stack's rate, docs/safety.md); logged as a warning. Off: such a setting is refused
    nodes: [computed_torque_controller]
# the servo hardware of plant.mode servo (robot_control/core/servo.py); the servo_* laws shape its reference
servo:
  kp:
    type: double_array
    read_only: true
    description: 'Per joint: the legacy servo position gain (V/rad), V = Kp (theta* - theta) - Kv thetadot'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e6]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  kv:
    type: double_array
    read_only: true
    description: 'Per joint: its velocity gain (V s/rad)'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e6]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  motor_constant:
    type: double_array
    read_only: true
    description: 'Per joint: DC motor torque constant Kt (N m/A, = back-EMF constant V s/rad)'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 100.0]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  resistance:
    type: double_array
    read_only: true
    description: 'Per joint: armature resistance (ohm)'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e4]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  gear_ratio:
    type: double_array
    read_only: true
    description: 'Per joint: gear reduction N (motor turns per joint turn)'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e5]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  rotor_inertia:
    type: double_array
    read_only: true
    description: 'Per joint: rotor inertia at the motor (kg m^2); the joint sees N^2 J_m'
    validation:
      element_bounds<>: [0.0, 1.0]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  backlash:
    type: double_array
    read_only: true
    description: 'Per joint: gear backlash at the joint (rad), a dead zone on the position error; 0: none'
    validation:
      element_bounds<>: [0.0, 0.5]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  voltage_limit:
    type: double_array
    read_only: true
    description: 'Per joint: amplifier limit (V)'
    validation:
      element_gt<>: [0.0]
      element_bounds<>: [0.0, 1.0e4]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
plant:
  mode:
    type: string
    default_value: effort
    read_only: true
    declared_by: [sim_plant]
    description: >-
      effort: commands are joint efforts (effort_controller/commands); servo: position references
      (position_controller/commands) to the servo hardware (servo.*) inside the plant
    validation:
      one_of<>: [[effort, servo]]
    nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
  timing:
    type: string
    default_value: realtime
    read_only: true
    description: realtime (wall-clock timer) or lockstep (waits for each command)
    validation:
      one_of<>: [[realtime, lockstep]]
    nodes: [sim_plant]
  rate_hz:
    type: double
    default_value: 200.0
    read_only: true
    declared_by: [sim_plant]
    description: Integration and publishing rate (Hz)
    validation:
      bounds<>: [1.0, 10000.0]
    nodes: [sim_plant, trajectory_publisher, computed_torque_controller]
  substeps:
    type: int
    default_value: 10
    read_only: true
    description: RK4 substeps per period
    validation:
      bounds<>: [1, 1000]
    nodes: [sim_plant]
  duration:
    type: double
    default_value: 0.0
    read_only: true
    description: 'Stop after this many seconds of simulated time (0: run until stopped)'
    validation:
      bounds<>: [0.0, 1.0e7]
    nodes: [sim_plant]
  command_timeout:
    type: double
    default_value: 0.05
    read_only: false
    description: 'Lockstep: seconds (wall) to wait for a command before the safe action'
    validation:
      gt<>: [0.0]
      bounds<>: [0.0, 3600.0]
    nodes: [sim_plant]
  max_late_periods:
    type: int
    default_value: 3
    read_only: false
    description: 'Realtime: apply a command at most this many periods after its state'
    validation:
      bounds<>: [0, 100]
    nodes: [sim_plant]
  command_pairing:
    type: bool
    default_value: true
    read_only: true
    description: >-
      Take only commands that name a published state (false: any valid command answers the newest state, as a
      plain forward command controller)
    nodes: [sim_plant]
  start_timeout:
    type: double
    default_value: 10.0
    read_only: true
    description: 'Realtime: wait this long (s) for the command for state 0'
    validation:
      gt<>: [0.0]
      bounds<>: [0.0, 3600.0]
    nodes: [sim_plant]
  safe_action:
    type: string
    default_value: brake
    read_only: false
    description: brake | zero_effort | damping
    validation:
      one_of<>: [[brake, zero_effort, damping]]
    nodes: [sim_plant]
  damping:
    type: double
    default_value: 10.0
    read_only: false
    description: Damping (N m s/rad) for the damping safe action
    validation:
      bounds<>: [0.0, 1.0e6]
    nodes: [sim_plant]
  friction:
    type: bool
    default_value: true
    read_only: true
    description: Include the model friction in the plant
    nodes: [sim_plant]
  effort_limits:
    type: double_array
    default_value: [0.0]
    read_only: true
    description: 'Actuator limits (N m) per joint; [0.0]: the model''s limits'
    validation:
      element_bounds<>: [0.0, 1.0e9]
    nodes: [sim_plant]
  initial_positions:
    type: double_array
    read_only: true
    description: Initial joint positions (instead of the trajectory start)
    validation:
      element_bounds<>: [-1.0e6, 1.0e6]
    nodes: [sim_plant]
  encoder_noise:
    position_stddev:
      type: double
      default_value: 0.0
      read_only: true
      description: Gaussian noise on the published joint positions (rad; 0 none)
      validation:
        bounds<>: [0.0, 1.0]
      nodes: [sim_plant]
    velocity_stddev:
      type: double
      default_value: 0.0
      read_only: true
      description: Gaussian noise on the published joint velocities (rad/s; 0 none)
      validation:
        bounds<>: [0.0, 100.0]
      nodes: [sim_plant]
    resolution:
      type: double
      default_value: 0.0
      read_only: true
      description: Encoder quantum the published positions are rounded to (rad; 0 none)
      validation:
        bounds<>: [0.0, 1.0]
      nodes: [sim_plant]
    seed:
      type: int
      default_value: 0
      read_only: true
      description: 'Seed of the noise: state k draws from (seed, k), so the offline simulation draws the same'
      validation:
        bounds<>: [0, 2147483647]
      nodes: [sim_plant]
wait_for_subscribers:
  type: int
  default_value: 1
  read_only: true
  description: >-
    Plant: start stepping once this many subscribers match joint_states; controller: send nothing until this
    many match the command topic
  validation:
    bounds<>: [0, 1000]
  nodes: [sim_plant, computed_torque_controller]
wait_for_setpoint_subscribers:
  type: int
  default_value: 0
  read_only: true
  description: 'With announce_ready: and once this many setpoint readers matched our writer'
  validation:
    bounds<>: [0, 1000]
  nodes: [trajectory_publisher]
wait_for_clock_subscribers:
  type: int
  default_value: 0
  read_only: true
  description: 'Lockstep: and this many match /clock (a recorder too)'
  validation:
    bounds<>: [0, 1000]
  nodes: [sim_plant]
wait_for_ready:
  type: string_list
  default_value: ''
  read_only: true
  description: And a message on each of these topics (other nodes' ~/ready)
  nodes: [sim_plant]
wait_for_tracking_subscribers:
  type: int
  default_value: 0
  read_only: true
  description: And this many on ~/tracking_error (a recorder)
  validation:
    bounds<>: [0, 1000]
  nodes: [computed_torque_controller]
setpoint_timeout:
  type: double
  default_value: 0.05
  read_only: true
  description: A state newer than the newest setpoint by more than this (s) gets no command
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 3600.0]
  nodes: [computed_torque_controller]
handover:
  stop_at:
    type: int
    default_value: 0
    read_only: false
    description: >-
      Hand the command interface over at this state stamp (ns): answer the states stamped before
      it, then release the claim and deactivate (0: none). Set by `robot-control controller
      activate --switch-from`; refused unless active and the newest state is before it
    validation:
      bounds<>: [0, 9223372036854775807]
    nodes: [computed_torque_controller]
  start_at:
    type: int
    default_value: 0
    read_only: false
    description: >-
      Take the command interface over at this state stamp (ns): the next activation succeeds
      while the controller that stops there (handover.stop_at) still holds the claim, and the
      first state answered is the first stamped at or after it (0: none); a stamp already past
      takes over at the activation. Refused unless inactive
    validation:
      bounds<>: [0, 9223372036854775807]
    nodes: [computed_torque_controller]
max_state_jump:
  type: double
  default_value: 0.5
  read_only: true
  description: >-
    Refuse a state whose position moved more than this (rad per period) from the last state
    accepted, on a joint without a finite velocity limit (one with: 10x its limit per period)
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 1000.0]
  nodes: [computed_torque_controller]
max_setpoint_ahead:
  type: double
  default_value: 10.0
  read_only: true
  description: Drop setpoints stamped more than this (s) after the newest state
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 3600.0]
  nodes: [computed_torque_controller]
autostart:
  type: bool
  default_value: true
  read_only: true
  description: >-
    Lifecycle: configure and activate at start-up (false: configure only, inactive until activated)
  nodes: [computed_torque_controller]
activation_blend:
  type: double
  default_value: 0.5
  read_only: true
  description: On activation, start from the measured position and blend into the setpoints over this (s)
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 60.0]
  nodes: [computed_torque_controller]
max_setpoints:
  type: int
  default_value: 10000
  read_only: true
  description: Keep at most this many setpoints (a flood cannot grow memory)
  validation:
    bounds<>: [2, 10000000]
  nodes: [computed_torque_controller]
lookahead:
  type: double
  default_value: 0.2
  read_only: true
  description: Publish setpoints this many seconds ahead of the newest state
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 60.0]
  nodes: [trajectory_publisher]
start_delay:
  type: double
  default_value: 0.0
  read_only: true
  description: Hold the start point this long (s) after the first state, then move
  validation:
    bounds<>: [0.0, 3600.0]
  nodes: [trajectory_publisher]
publish_effort:
  type: bool
  default_value: false
  read_only: true
  description: Fill effort with the model torque (forced on for the feed-forward law)
  nodes: [trajectory_publisher]
poll_period:
  type: double
  default_value: 0.01
  read_only: true
  description: 'Once streaming, top up this often (s, wall time); 0: on every state'
  validation:
    bounds<>: [0.0, 15.0]
  nodes: [trajectory_publisher]
goal_min_period:
  type: double
  default_value: 0.1
  read_only: true
  description: >-
    Take at most one goal on ~/joint_trajectory per this (s of state time); goals sooner are
    rejected. 0.1: a 10 Hz replanner fits, a flood costs no checking
  validation:
    bounds<>: [0.0, 3600.0]
  nodes: [trajectory_publisher]
resume_ramp:
  type: double
  default_value: 0.5
  read_only: true
  description: After a feed hold, ramp trajectory time back to full rate over this (s)
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 3600.0]
  nodes: [trajectory_publisher]
resume_delay:
  type: double
  default_value: 0.05
  read_only: true
  description: After a feed hold, start the ramp this long (s) after the newest state
  validation:
    bounds<>: [0.0, 60.0]
  nodes: [trajectory_publisher]
constraints:  # joint_trajectory_controller's constraints, for goals on ~/joint_trajectory
  goal_time:
    type: double
    default_value: 0.0
    read_only: true
    description: 'A goal fails unless within goal_tolerance this long (s) after its end; 0: wait for ever'
    validation:
      bounds<>: [0.0, 3600.0]
    nodes: [trajectory_publisher]
  stopped_velocity_tolerance:
    type: double
    default_value: 0.01
    read_only: true
    description: 'A goal succeeds only with every |qd| at most this (rad/s or m/s); 0: not checked'
    validation:
      bounds<>: [0.0, 1.0e6]
    nodes: [trajectory_publisher]
  goal_tolerance:
    type: double_array
    default_value: [0.0]
    read_only: true
    description: 'Per joint in model order: |q - final point| for success; 0: not checked; [0.0]: none'
    validation:
      element_bounds<>: [0.0, 1.0e6]
    nodes: [trajectory_publisher]
  path_tolerance:
    type: double_array
    default_value: [0.0]
    read_only: true
    description: >-
      Per joint in model order: |q - q_d| along a goal, else it is aborted and the arm holds where it is; 0:
      not checked; [0.0]: none
    validation:
      element_bounds<>: [0.0, 1.0e6]
    nodes: [trajectory_publisher]
bag_path:
  type: string
  default_value: ''
  read_only: true
  description: Bag directory to create (must not exist)
  nodes: [bag_recorder]
topics:
  type: string_array
  # the stack topics but /clock (lockstep only), /diagnostics (wall time), the servo's position references
  # and ~/controller_state (see nodes/bag_recorder.py); the runner gives its own list
  default_value: [joint_states, effort_controller/commands, desired_trajectory, tracking_error, feed_hold,
                  /parameter_events, robot_description]
  read_only: true
  description: 'Topics to record: stack topics, relative (resolved in this node''s namespace) or absolute.
    With robot_description, /tf too: each state''s link transforms'
  nodes: [bag_recorder]
controller_name:
  type: string
  default_value: computed_torque_controller
  read_only: true
  description: Node name of the controller whose ~/tracking_error to record
  nodes: [bag_recorder]
flush_period:
  type: double
  default_value: 0.25
  read_only: true
  description: 'Close the open chunk this often (s): what a SIGKILL can lose'
  validation:
    gt<>: [0.0]
    bounds<>: [0.0, 3600.0]
  nodes: [bag_recorder]
batch_period:
  type: double
  default_value: 0.01
  read_only: true
  description: 'Take queued messages this often (s); 0: as each arrives'
  validation:
    bounds<>: [0.0, 10.0]
  nodes: [bag_recorder]
tf_frequency:
  type: double
  default_value: 200.0
  read_only: true
  description: 'The most /tf messages written per second of state time, as robot_state_publisher''s
    publish_frequency (a 1 kHz run: every 5th state); 0: one per recorded state'
  validation:
    bounds<>: [0.0, 10000.0]
  nodes: [bag_recorder]
stats_file:
  type: string
  default_value: ''
  read_only: true
  description: Write counts and timing here (JSON) on exit
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher, bag_recorder]
expected_counts_file:
  type: string
  default_value: ''
  read_only: true
  description: >-
    The runner's ending: once this JSON file of {topic: messages published} appears (the runner
    writes it when the publishers have stopped), the recorder takes messages until it holds that
    many of each, at most expected_counts_timeout, then finishes the bag and exits 0; empty: off
  nodes: [bag_recorder]
expected_counts_timeout:
  type: double
  default_value: 2.0
  read_only: true
  description: The longest the recorder waits for the messages of expected_counts_file (s)
  validation:
    bounds<>: [0.0, 20.0]
  nodes: [bag_recorder]
announce_ready:
  type: bool
  default_value: false
  read_only: true
  description: Publish ~/ready once every subscription has a matched publisher
  nodes: [computed_torque_controller, trajectory_publisher, bag_recorder]
realtime_priority:
  type: int
  default_value: 0
  read_only: true
  description: 'SCHED_FIFO priority 1-99 for every thread (0: normal scheduling)'
  validation:
    bounds<>: [0, 99]
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher, bag_recorder]
realtime_cpus:
  type: cpus
  default_value: ''
  read_only: true
  description: 'Pin the process to these CPUs (e.g. "1" or "0,1"; empty: any)'
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher, bag_recorder]
realtime_lock_memory:
  type: bool
  default_value: true
  read_only: true
  description: 'With realtime_priority: lock memory (mlockall)'
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher, bag_recorder]
warning_period:
  type: double
  default_value: 1.0
  read_only: true
  description: >-
    At most one warning line per kind of warning per this many seconds (of the node's clock: sim
    time under use_sim_time); the next line says how many were held back
  validation:
    bounds<>: [0.0, 3600.0]
  nodes: [sim_plant, computed_torque_controller, trajectory_publisher]
