# policy_node parameters (vlas_policy.policy_node.PolicyParams documents each one).
policy_node:
  ros__parameters:
    checkpoint: ""          # '' = share/vlas_policy/checkpoints/default
    device: cpu
    chunk_size: 0           # 0 = the checkpoint's trained r (5)
    control_rate_hz: 10.0   # action steps per second (demos are recorded at 10 Hz)
    context_timeout_s: 1.5
    task_timeout_s: 60.0
    image_timeout_s: 1.0
    settle_speed: 0.05      # rad/s (m/s for fingers): the arm is at rest, its chunk has run
    settle_timeout_s: 0.5
    stop_patience: 3
    threads: 1              # torch: the other nodes share the cores (README: threads)
