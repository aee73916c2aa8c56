# A real silicone-rubber arm (rho ~ 1100 kg/m^3, E ~ 1.5 MPa), 10x the hydrogel arm's size, in
# air (no buoyancy, no drag). SI units.
name: silicone_rubber
description: silicone-rubber arm, 10x hydrogel size, in air

length: 0.45
base_radius: 0.03
tip_radius: 0.005

density: 1100.0
youngs_modulus: 1.5e+6
poisson_ratio: 0.5
shear_coefficient: 1.3333333333333333

gravity: [0.0, -9.81, 0.0]
fluid_density: 0.0
drag_coefficients: [0.0, 0.0, 0.0]

n_nodes: 80
n_segments: 8
dt: 0.1
bdf_alpha: 0.0

damping_time: null
actuation_model: active_stress
tip_mass: 0.0
# default actuator limits (simulator): the stress that holds this strain bound eps in the
# undeformed section, K_se0 eps (N) and K_bt0 eps / r0 (N m) per node; commands beyond are
# clamped. Above what the paper's scenarios need (shear: |v - v*| = 4, commands ~12 K_se0)
max_actuator_strain: 25.0
