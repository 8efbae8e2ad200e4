# ur5_driver_stub: UR5 limits come from vlas_description's ur5.yaml.
ur5_driver_stub:
  ros__parameters:
    standalone: true              # emulate the arm on /joint_states (false: the sim publishes them)
    watchdog_s: 0.2
    velocity_tolerance: 0.5
    control_rate_hz: 125.0
    state_rate_hz: 125.0
    tracking_time_constant_s: 0.03
