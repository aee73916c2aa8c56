# ROS 2 parameters of every soft-arm node (rcl params file: --ros-args --params-file nodes.yaml).
# Keys are node names under any namespace ("/**/<node>"; the default namespace is /arm). Each
# parameter is set under exactly one key, never under both "/**" and a node key (DESIGN.md 7).
# The distributed system runs sampled timing: the command computed from the state at t_i is held
# over t_i -> t_{i+1}. The controllers' gains are the "integral" preset of segment_controller.law
# (p = 1, v = 0.5, i = 1/s): with the one-sample delay, p = v = 1 leaves a pole at z = -1
# (DESIGN.md 4), which v = 0.5 damps, and the integral removes the gravity/drag error that internal
# actuators cannot cancel. p = v = 1, i = 0 is the paper's law.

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
    output: out/bag             # rosbag2 directory (metadata.yaml + .mcap)
    use_sim_time: false         # its status carries the newest recorded /clock stamp

/**/segment_controller_1:
  ros__parameters:
    arm: hydrogel
    segment: 1
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_2:
  ros__parameters:
    arm: hydrogel
    segment: 2
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_3:
  ros__parameters:
    arm: hydrogel
    segment: 3
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_4:
  ros__parameters:
    arm: hydrogel
    segment: 4
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_5:
  ros__parameters:
    arm: hydrogel
    segment: 5
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_6:
  ros__parameters:
    arm: hydrogel
    segment: 6
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_7:
  ros__parameters:
    arm: hydrogel
    segment: 7
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step

/**/segment_controller_8:
  ros__parameters:
    arm: hydrogel
    segment: 8
    p1: 1.0                     # Kp1 = p1 Kse
    v1: 0.5                     # Kv1 = v1 Bse
    p2: 1.0                     # Kp2 = p2 Kbt
    v2: 0.5                     # Kv2 = v2 Bbt
    km1: 0.0                    # Km1 = km1 rho A
    km2: 0.0                    # Km2 = km2 rho J
    i1: 1.0                     # K_I1 = i1 Kse (1/s), not in the paper
    i2: 1.0                     # K_I2 = i2 Kbt (1/s)
    timing: sampled             # implicit timing exists in-process only
    use_sim_time: false         # keyed on state stamps: no /clock wake-up per step
