# A trajectory file for `soft-arm run trajectory --reference FILE` (reference_gen.trajectory).
#
# Keyframes in time of the strain field [vx vy vz ux uy uz]: v dimensionless (vz = 1 is the
# unstretched length), u in 1/m (curvatures ux, uy about the local x and y axes, twist uz).
# Between keyframes the reference follows the minimum-jerk (quintic) path with zero rate and
# acceleration at every keyframe, so it is C2 in time. A trajectory starts at rest at t = 0
# (an implicit undeformed keyframe there) and holds its last keyframe until `duration`.
#
# per: segment (each value: one number for every segment, or a list of n_segments numbers,
#      segment 1 at the base) or node (a number, or a list of N numbers, nodes 1..N).
# Components not listed in a keyframe are undeformed there (vx = vy = 0, vz = 1, u = 0).
# Each keyframe must stay within the arm's actuator limits: |u| r0 <= max_actuator_strain and
# |v - v*| <= max_actuator_strain (r0 the undeformed radius), and |v| > 0.
#
# The same in CSV: a header `t,segment,ux,uy` (or `t,node,...`), then one row per segment (node)
# and keyframe; every keyframe lists every segment (node).
#
# This one, on the hydrogel arm (L = 45 mm, 8 segments): the arm curls in x, sweeps over to y
# with a travelling bend, twists, and comes back straight.
per: segment
duration: 16.0          # s
keyframes:
  - t: 2.0              # s: bend the base half in x (about 0.34 rad over the arm)
    ux: [15, 15, 15, 15, 0, 0, 0, 0]
  - t: 5.0              # the bend travels to the tip half, and turns towards y
    ux: [0, 0, 0, 0, 15, 15, 15, 15]
    uy: [0, 0, 10, 10, 10, 10, 0, 0]
  - t: 8.0              # all of it in y, with a twist that grows towards the tip
    uy: 12
    uz: [0, 5, 10, 15, 20, 25, 30, 35]
  - t: 11.0             # straight again
    uy: 0
