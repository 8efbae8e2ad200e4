# detokenizer_node for the Franka Panda (limits come from vlas_description's panda.yaml).
detokenizer_node:
  ros__parameters:
    robot: panda
    control_rate_hz: 125.0
    action_rate_hz: 10.0        # policy steps per second
    chunk_timeout_s: 1.0
    # vocab_size: defaults to vlas_policy.action_tokens.DEFAULT_VOCAB_SIZE (the model's);
    # set it only for a checkpoint with another vocabulary (e.g. 32000).
    limit_scale: 1.0
    max_chunk_steps: 64
    max_joint_step_rad: 0.5
    resync_threshold_rad: 0.05
    resync_still_s: 0.2         # ... only once the joint states show the arm still this long
    jump_threshold_rad: 0.1     # a jump past the velocity limits (a sim reset): hold there
    realtime_priority: 0        # e.g. 10: SCHED_FIFO control loop (needs CAP_SYS_NICE)
