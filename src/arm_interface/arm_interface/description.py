"""Arm description: geometry, material, environment and discretization of a segmented soft arm.

Everything is SI: lengths in m, densities in kg/m^3, moduli in Pa, times in s, accelerations in
m/s^2. Nodes are numbered 0..N along the arc length (node 0 is the clamped base, node N the free
tip, node j sits at s = j*L/N). Segments are numbered 1..n_segments from base to tip; segment k
owns nodes (k-1)*N/n_segments + 1 .. k*N/n_segments.

This module imports no ROS and no numba: the simulator, the controllers and a hardware driver all
read the same description.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

ActuationModel = Literal["active_stress", "distributed_load"]
ACTUATION_MODELS: tuple[str, ...] = ("active_stress", "distributed_load")

#: Euler-Bernoulli first cantilever eigenvalue (beta_1 L).
CANTILEVER_BETA1_L = 1.8751040687119611


@dataclass(frozen=True)
class Material:
    """Linear-elastic, isotropic rod material."""

    density: float  #: rho, kg/m^3
    youngs_modulus: float  #: E, Pa
    poisson_ratio: float = 0.5  #: nu (0.5: incompressible)
    shear_coefficient: float = 4.0 / 3.0  #: alpha_c (4/3 circular, 3/2 rectangular)

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)), Pa."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))


@dataclass(frozen=True)
class Environment:
    """Loads from the surroundings (paper eq. 22)."""

    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)  #: global frame, m/s^2
    fluid_density: float = 0.0  #: rho_w, kg/m^3 (0 in air: no buoyancy, no drag)
    #: square-law drag coefficients (normal x, normal y, axial z) of a cylinder; the drag per unit
    #: length is -R (1/2 rho_w D diag(c)) (q * |q|), D the local diameter.
    drag_coefficients: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ArmDescription:
    """A soft continuum arm: a (tapered) circular Cosserat rod clamped at s = 0 along global z.

    The undeformed arm is straight along the global z axis, local frame = global frame at rest
    (v* = (0, 0, 1), u* = 0).
    """

    name: str
    length: float  #: L, m
    base_radius: float  #: r_p, m (radius at s = 0)
    tip_radius: float  #: r_d, m (radius at s = L); linear taper in between
    material: Material
    environment: Environment = field(default_factory=Environment)
    n_nodes: int = 80  #: N: number of RK4 intervals; nodes 0..N
    n_segments: int = 8  #: independently actuated segments
    dt: float = 0.1  #: time step, s
    bdf_alpha: float = 0.0  #: BDF-alpha parameter (0 = BDF2), in [-0.5, 0]
    #: Kelvin-Voigt damping time tau (s): B_se = tau K_se, B_bt = tau K_bt. None: 2 / f1 with f1
    #: the first Euler-Bernoulli cantilever bending frequency of this arm (Hz).
    damping_time: float | None = None
    actuation_model: str = "active_stress"
    tip_mass: float = 0.0  #: point mass at the tip, kg (moves with the tip, feels gravity)
    #: strain bound eps of the simulator's default actuator limits: K_se0 eps (N) and
    #: K_bt0 eps / r0 (N m) per node (cosserat_sim.ros.simulator_node)
    max_actuator_strain: float = 25.0

    # ---- discretization -------------------------------------------------------------------
    @property
    def ds(self) -> float:
        """Node spacing L/N, m."""
        return self.length / self.n_nodes

    @property
    def nodes_per_segment(self) -> int:
        return self.n_nodes // self.n_segments

    def arc_length(self, nodes) -> np.ndarray:
        """Arc length s (m) of node indices (array-like of int)."""
        return np.asarray(nodes, dtype=float) * self.ds

    def segment_nodes(self, segment: int) -> np.ndarray:
        """Global node indices (1..N) owned by segment 1..n_segments."""
        if not 1 <= segment <= self.n_segments:
            raise ValueError(f"segment must be in 1..{self.n_segments}, got {segment}")
        n = self.nodes_per_segment
        return np.arange((segment - 1) * n + 1, segment * n + 1)

    def segment_of_node(self, node: int) -> int:
        """Segment (1..n_segments) owning node 1..N."""
        if not 1 <= node <= self.n_nodes:
            raise ValueError(f"node must be in 1..{self.n_nodes}, got {node}")
        return (node - 1) // self.nodes_per_segment + 1

    # ---- geometry and damping -------------------------------------------------------------
    def radius(self, s) -> np.ndarray:
        """Undeformed radius r(s) (m) at arc length s (m): linear from base_radius to tip_radius."""
        s = np.asarray(s, dtype=float)
        return self.base_radius + (self.tip_radius - self.base_radius) * (s / self.length)

    def first_bending_frequency(self) -> float:
        """First cantilever bending frequency f1 (Hz), Euler-Bernoulli.

        Uniform arm: the closed form (1.8751^2 / 2 pi) sqrt(EI / (rho A L^4)). Tapered arm: a
        Rayleigh-Ritz estimate with Hermite cubic beam elements (40 elements), which converges
        to the Euler-Bernoulli eigenvalue of the tapered beam.
        """
        return first_bending_frequency(self)

    @property
    def resolved_damping_time(self) -> float:
        """tau (s): damping_time, or 2 / f1 when not configured (DESIGN.md section 2)."""
        if self.damping_time is not None:
            return float(self.damping_time)
        return 2.0 / self.first_bending_frequency()

    def segment(self, segment: int) -> "SegmentDescription":
        """What the controller of one segment is allowed to know: its own sections only."""
        nodes = self.segment_nodes(segment)
        s = self.arc_length(nodes)
        return SegmentDescription(
            segment=segment,
            nodes=tuple(int(j) for j in nodes),
            arc_length=tuple(float(x) for x in s),
            radius=tuple(float(r) for r in self.radius(s)),
            material=self.material,
            damping_time=self.resolved_damping_time,
            dt=self.dt,
            bdf_alpha=self.bdf_alpha,
            actuation_model=self.actuation_model,
        )

    def replace(self, **changes) -> "ArmDescription":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class SegmentDescription:
    """One segment's own cross-sections: all a decentralized controller is given."""

    segment: int  #: 1..n_segments
    nodes: tuple[int, ...]  #: global node indices
    arc_length: tuple[float, ...]  #: s of each node, m
    radius: tuple[float, ...]  #: undeformed radius of each node, m
    material: Material
    damping_time: float  #: tau, s
    dt: float  #: control/simulation step, s
    bdf_alpha: float
    actuation_model: str


@dataclass(frozen=True)
class SectionProperties:
    """Cross-section properties at M points. Every array has leading dimension M.

    Stiffness and damping matrices are diagonal in the local frame and stored as their
    diagonals, components ordered (x, y, z).
    """

    area: np.ndarray  #: (M,) A, m^2
    second_moment: np.ndarray  #: (M,) I, m^4 (polar moment J_polar = 2 I)
    shear_extension_stiffness: np.ndarray  #: (M, 3) K_se = diag(aG A, aG A, E A), N
    bending_torsion_stiffness: np.ndarray  #: (M, 3) K_bt = diag(E I, E I, G 2I), N m^2
    shear_extension_damping: np.ndarray  #: (M, 3) B_se = tau K_se, N s
    bending_torsion_damping: np.ndarray  #: (M, 3) B_bt = tau K_bt, N m^2 s
    mass_per_length: np.ndarray  #: (M,) rho A0 per unit *reference* length, kg/m (conserved)
    inertia_per_length: np.ndarray  #: (M, 3) rho diag(I, I, 2I) A0/A per reference length, kg m


def section_properties(
    material: Material, radius, damping_time: float, area_scale=1.0
) -> SectionProperties:
    """Section properties of circular sections of undeformed radius ``radius`` (m, shape (M,)).

    ``area_scale`` (shape (M,) or scalar) multiplies the undeformed area A0 = pi r^2 (an
    incompressible section stretched by |v| has A/A0 = 1/|v|); the radius scales isotropically, so
    I and J scale with area_scale^2. Mass is conserved: per unit *reference* length the mass stays
    rho A0 whatever A does, and the rotary inertia per reference length is that mass times the
    section's squared radius of gyration, rho diag(I, I, 2I) / area_scale = rho diag(I0, I0, 2 I0)
    area_scale. The area change enters the stiffness, the damping and the rotary inertia only.
    """
    r = np.atleast_1d(np.asarray(radius, dtype=float))
    scale = np.broadcast_to(np.asarray(area_scale, dtype=float), r.shape)
    area = math.pi * r**2 * scale
    second_moment = 0.25 * math.pi * r**4 * scale**2
    E, G, a = material.youngs_modulus, material.shear_modulus, material.shear_coefficient
    kse = np.stack([a * G * area, a * G * area, E * area], axis=1)
    kbt = np.stack([E * second_moment, E * second_moment, 2.0 * G * second_moment], axis=1)
    rho = material.density
    return SectionProperties(
        area=area,
        second_moment=second_moment,
        shear_extension_stiffness=kse,
        bending_torsion_stiffness=kbt,
        shear_extension_damping=damping_time * kse,
        bending_torsion_damping=damping_time * kbt,
        mass_per_length=rho * math.pi * r**2,
        inertia_per_length=rho / scale[:, None] * np.stack(
            [second_moment, second_moment, 2 * second_moment], 1),
    )


def segment_section_properties(segment: SegmentDescription, area_scale=1.0) -> SectionProperties:
    """Section properties at a segment's own nodes (shape (n_nodes_in_segment,))."""
    return section_properties(segment.material, segment.radius, segment.damping_time, area_scale)


@functools.lru_cache(maxsize=64)
def first_bending_frequency(arm: ArmDescription, n_elements: int = 40) -> float:
    """First Euler-Bernoulli cantilever bending frequency (Hz) of a (tapered) arm (cached: the
    description is immutable). Hermite cubics converge as h^4 in the eigenvalue: 40 elements
    are within 1e-6 of the converged value for the presets."""
    E, rho = arm.material.youngs_modulus, arm.material.density
    if math.isclose(arm.base_radius, arm.tip_radius, rel_tol=1e-12):
        r = arm.base_radius
        EI, rhoA = E * 0.25 * math.pi * r**4, rho * math.pi * r**2
        omega = CANTILEVER_BETA1_L**2 * math.sqrt(EI / (rhoA * arm.length**4))
        return omega / (2.0 * math.pi)
    h = arm.length / n_elements
    ndof = 2 * (n_elements + 1)
    K = np.zeros((ndof, ndof))
    M = np.zeros((ndof, ndof))
    gauss_x = np.array([-0.8611363115940526, -0.3399810435848563, 0.3399810435848563,
                        0.8611363115940526])
    gauss_w = np.array([0.3478548451374538, 0.6521451548625461, 0.6521451548625461,
                        0.3478548451374538])
    for e in range(n_elements):
        ke = np.zeros((4, 4))
        me = np.zeros((4, 4))
        for xg, wg in zip(gauss_x, gauss_w):
            xi = 0.5 * (xg + 1.0)
            r = float(arm.radius((e + xi) * h))
            EI, rhoA = E * 0.25 * math.pi * r**4, rho * math.pi * r**2
            N = np.array([1 - 3 * xi**2 + 2 * xi**3, h * (xi - 2 * xi**2 + xi**3),
                          3 * xi**2 - 2 * xi**3, h * (-(xi**2) + xi**3)])
            B = np.array([-6 + 12 * xi, h * (-4 + 6 * xi), 6 - 12 * xi, h * (-2 + 6 * xi)]) / h**2
            ke += 0.5 * wg * h * EI * np.outer(B, B)
            me += 0.5 * wg * h * rhoA * np.outer(N, N)
        idx = slice(2 * e, 2 * e + 4)
        K[idx, idx] += ke
        M[idx, idx] += me
    free = slice(2, ndof)
    return math.sqrt(_lowest_generalized_eigenvalue(K[free, free], M[free, free])) / (2.0 * math.pi)


def _lowest_generalized_eigenvalue(stiffness: np.ndarray, mass: np.ndarray) -> float:
    """Lowest w^2 of K q = w^2 M q (K and M symmetric positive definite): 1 / the largest
    eigenvalue of L^-1 M L^-T, L L^T = K. The largest eigenvalue of the inverse problem carries
    a rounding error relative to itself; the smallest of the direct one (scipy.linalg.eigh's)
    one relative to the largest, which the beam's spread of 1e8 makes 8e-9 here against 1e-12
    (the Rayleigh quotient of inverse iteration is the reference; tests/ros/test_config.py). And
    scipy.linalg cost every node process 0.43 CPU s to import at start-up."""
    lower = np.linalg.cholesky(stiffness)
    half = np.linalg.solve(lower, mass)  # L^-1 M; its transpose is M L^-T (M symmetric)
    reduced = np.linalg.solve(lower, half.T)
    return 1.0 / float(np.linalg.eigvalsh(0.5 * (reduced + reduced.T))[-1])


@dataclass(frozen=True)
class BdfCoefficients:
    """BDF-alpha time-derivative coefficients (Till, Aloi & Rucker 2019).

    y_t(i) = c0 y(i) + c1 y(i-1) + c2 y(i-2) + d1 y_t(i-1); alpha = 0 is BDF2
    (c0 = 1.5/dt, c1 = -2/dt, c2 = 0.5/dt, d1 = 0). Units 1/s except d1 (dimensionless).
    """

    c0: float
    c1: float
    c2: float
    d1: float


def bdf_coefficients(dt: float, alpha: float = 0.0) -> BdfCoefficients:
    """Coefficients of the BDF-alpha family for step dt (s), alpha in [-0.5, 0]."""
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    if not -0.5 <= alpha <= 0.0:
        raise ValueError(f"bdf_alpha must be in [-0.5, 0], got {alpha}")
    return BdfCoefficients(
        c0=(1.5 + alpha) / (dt * (1.0 + alpha)),
        c1=-2.0 / dt,
        c2=(0.5 + alpha) / (dt * (1.0 + alpha)),
        d1=alpha / (1.0 + alpha),
    )
