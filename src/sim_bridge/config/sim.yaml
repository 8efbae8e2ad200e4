# sim_node defaults: `--ros-args --params-file share/sim_bridge/config/sim.yaml`.
sim_node:
  ros__parameters:
    robot: ur5              # ur5 | panda
    gui: false
    seed: 0
    task: ""                # a task family (lift, place_tray, ..., two_stage) or "" for none
    physics_rate_hz: 240.0
    control_rate_hz: 120.0
    camera_rate_hz: 10.0
    camera_width: 128
    camera_height: 128
    joint_state_rate_hz: 50.0
    scene_state_rate_hz: 2.0
    max_catch_up_s: 0.025   # sim time per tick at most: slower than real time, never in bursts
