"""Node j's command shapes the whole interval it owns (DESIGN.md section 2): an active strain,
interpolated linearly within the node's own segment, applied as K(s) K_j^-1 sigma_j. On a tapered
arm, a held command then gives the reference strain *field* between the nodes, so the shape (not
only the node strains) follows: checked against the closed-form tip twist of a linear torsion
field and against the reference backbone of the bending field, which jumps at the segment
boundary L/2. The plant is also checked to import nothing of the controllers or references."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from arm_interface.description import ArmDescription, Environment, Material
from cosserat_sim.simulator import RodSimulator
from soft_arm.shape import reference_backbone, rotation_angle, rotations_from_quaternions

X_STAR = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


def tapered_arm() -> ArmDescription:
    """Table I's hydrogel geometry (taper 6:1), no gravity or fluid: only the actuation acts."""
    return ArmDescription(name="hydrogel", length=0.045, base_radius=3e-3, tip_radius=0.5e-3,
                          material=Material(density=1300.0, youngs_modulus=0.6e6),
                          environment=Environment(gravity=(0.0, 0.0, 0.0)), n_nodes=80,
                          n_segments=8)


def hold(arm: ArmDescription, field, profile: str) -> RodSimulator:
    """Static hold of the strain field(s) (M,) -> (M, 6) by each node's feedforward stress
    sigma_j = K_j (xbar_j - x*), with the plant's own sections at the nodes."""
    sim = RodSimulator(arm, actuation_profile=profile)
    s = arm.arc_length(np.arange(arm.n_nodes + 1))
    props = sim.section_properties_at_nodes()
    stiffness = np.hstack([props.shear_extension_stiffness, props.bending_torsion_stiffness])
    sim.set_actuation(stiffness * (field(s) - X_STAR))
    sim.solve_static()
    return sim


class _Field:
    """Duck-typed scenario for reference_backbone: a fixed strain field on an arm."""

    def __init__(self, arm, field):
        self.arm, self._field = arm, field

    def strain_field(self, t, s):
        x = self._field(np.asarray(s, dtype=float))
        return x if np.ndim(t) == 0 else np.broadcast_to(x, (np.size(t),) + x.shape)


def torsion_field(arm):
    def field(s):
        x = np.tile(X_STAR, (np.size(s), 1))
        x[:, 5] = 60.0 * np.asarray(s) / arm.length
        return x
    return field


def test_linear_twist_field_gives_the_exact_tip_twist():
    """uz = 60 s/L (the torsion scenario at t = 0) on the 6:1 taper: the tip twist is
    int uz ds = 30 L = 1.35 rad. Interpolated active strain: exact (to solver tolerance); the
    stress held over each interval (the former plant) twists the thin distal intervals too far
    and the thick proximal ones too little; measured -4.3 % in the torsion scenario."""
    arm = tapered_arm()
    exact = 30.0 * arm.length
    twist = {}
    for profile in ("interpolated", "active_strain", "node"):
        sim = hold(arm, torsion_field(arm), profile)
        R = rotations_from_quaternions(sim.quaternions[-1])
        twist[profile] = float(np.arctan2(R[1, 0], R[0, 0]))
        np.testing.assert_allclose(sim.strains[1:, 5], torsion_field(arm)(
            arm.arc_length(np.arange(1, arm.n_nodes + 1)))[:, 5], rtol=1e-8)  # nodes exact in all
    print("\n[interval actuation] tip twist / exact: " + ", ".join(
        f"{k} {v / exact - 1:+.2e}" for k, v in twist.items()))
    assert twist["interpolated"] == pytest.approx(exact, rel=1e-8)
    assert abs(twist["active_strain"] / exact - 1.0) > 1e-3  # a staircase of node strains
    assert abs(twist["node"] / exact - 1.0) > 1e-2


def test_bending_field_with_a_jump_at_the_segment_boundary_is_held_in_shape():
    """The bending field (ux, uy linear in s on each half, jumping at L/2, a segment boundary) is
    never interpolated across the boundary: the held backbone equals the reference backbone
    integrated finely from the field."""
    arm = tapered_arm()
    half = arm.length / 2.0

    def field(s):
        s = np.asarray(s, dtype=float)
        x = np.tile(X_STAR, (s.size, 1))
        # the node convention: s <= L/2 (nodes up to N/2) on the first branch
        shape = np.where(s <= half * (1 + 1e-12), s / arm.length, (s - arm.length) / arm.length)
        x[:, 3], x[:, 4] = 30.0 * shape * 0.6, 40.0 * shape * 0.8
        return x

    ref_p, ref_r = reference_backbone(_Field(arm, field), np.array([0.0]), substeps=16)
    errors = {}
    for profile in ("interpolated", "node"):
        sim = hold(arm, field, profile)
        R = rotations_from_quaternions(sim.quaternions[-1])
        angle = float(np.degrees(rotation_angle(R.T @ ref_r[0, -1])))
        backbone = float(np.linalg.norm(sim.positions - ref_p[0], axis=1).max() / arm.length)
        errors[profile] = (angle, backbone)
    print(f"\n[interval actuation] bending hold: tip angle deg / backbone L: {errors}")
    assert errors["interpolated"][0] < 1e-5 and errors["interpolated"][1] < 1e-7
    assert errors["node"][0] > 0.1


def test_the_plant_imports_no_controller_and_no_reference():
    """The simulator is hardware's stand-in: importing and running it loads neither
    segment_controller nor reference_gen."""
    probe = ("import sys\n"
             "import numpy as np\n"
             "from arm_interface.config import load_arm\n"
             "from cosserat_sim.simulator import RodSimulator\n"
             "sim = RodSimulator(load_arm('hydrogel'))\n"
             "sim.solve_static(); sim.step()\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] in "
             "('segment_controller', 'reference_gen', 'soft_arm')))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=300, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
