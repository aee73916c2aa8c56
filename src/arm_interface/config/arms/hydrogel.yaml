# Hydrogel arm of the paper (Doroudchi & Berman, Table I), underwater. SI units.
# Keys are the fields of arm_interface.description.ArmDescription / Material / Environment;
# arm_interface.config.load_arm() validates every value.
name: hydrogel
description: tapered hydrogel arm underwater (paper Table I)

# geometry (m): straight along +z at rest, clamped at s = 0, linear taper r_p -> r_d
length: 0.045
base_radius: 0.003
tip_radius: 0.0005

# material
density: 1300.0              # kg/m^3
youngs_modulus: 0.6e+6       # Pa
poisson_ratio: 0.5           # incompressible
shear_coefficient: 1.3333333333333333   # alpha_c = 4/3, circular section

# environment (paper eq. 22): buoyancy and square-law drag in water
gravity: [0.0, -9.81, 0.0]   # m/s^2, perpendicular to the arm: a horizontal cantilever
fluid_density: 1000.0        # kg/m^3
drag_coefficients: [1.2, 1.2, 0.1]   # cylinder normal x, normal y, axial z

# discretization
n_nodes: 80                  # N RK4 intervals, nodes 0..N
n_segments: 8                # 10 nodes per segment
dt: 0.1                      # s
bdf_alpha: 0.0               # 0 = BDF2

damping_time: null           # Kelvin-Voigt tau (s); null = 2 / f1 (first bending frequency)
actuation_model: active_stress   # or distributed_load (paper-literal eq. 10)
tip_mass: 0.0                # kg
# default actuator limits (simulator): the stress that holds this strain bound eps in the
# undeformed section, K_se0 eps (N) and K_bt0 eps / r0 (N m) per node; commands beyond are
# clamped. Above what the paper's scenarios need (shear: |v - v*| = 4, commands ~12 K_se0)
max_actuator_strain: 25.0
