# ROS 2 parameters of every soft-arm node (rcl params file: --ros-args --params-file nodes.yaml).
# Keys are node names under any namespace ("/**/<node>"; the default namespace is /arm). Each
# parameter is set under exactly one key, never under both "/**" and a node key (DESIGN.md 7).
# The distributed system runs sampled timing: the command computed from the state at t_i is held
# over t_i -> t_{i+1}, so the feedback gains stay below 1 (p = 1 is marginal, DESIGN.md 4) and the
# reference is fed forward.

/**/simulator:
  ros__parameters:
    arm: hydrogel               # preset name (config/arms) or path to an arm YAML
    scenario: bending           # bending | torsion | shear | extension (sets the area updates)
    mode: lockstep              # lockstep | realtime
    command_timeout_s: 1.0      # lockstep: wait for each segment's command, then zero stress
    namespace: /arm             # topics <namespace>/segment_<k>/...
    use_sim_time: false         # the simulator publishes /clock

/**/reference:
  ros__parameters:
    arm: hydrogel
    scenario: bending
    horizon_s: 2.0              # reference published this far ahead (transient-local)
    use_sim_time: true

/**/recorder:
  ros__parameters:
    output_dir: out/bag         # rosbag2 directory (metadata.yaml + .mcap)
    use_sim_time: true

/**/segment_controller_1:
  ros__parameters:
    arm: hydrogel
    segment: 1
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_2:
  ros__parameters:
    arm: hydrogel
    segment: 2
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_3:
  ros__parameters:
    arm: hydrogel
    segment: 3
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_4:
  ros__parameters:
    arm: hydrogel
    segment: 4
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_5:
  ros__parameters:
    arm: hydrogel
    segment: 5
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_6:
  ros__parameters:
    arm: hydrogel
    segment: 6
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_7:
  ros__parameters:
    arm: hydrogel
    segment: 7
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true

/**/segment_controller_8:
  ros__parameters:
    arm: hydrogel
    segment: 8
    p1: 0.5                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 0.5                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: true
