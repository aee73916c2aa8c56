"""Short closed loops: eight SegmentControllers, each fed only its own segment's slice, driving
RodSimulator in both timings (DESIGN.md section 4, docs/interfaces.md)."""
from __future__ import annotations

import numpy as np
import pytest

from arm_interface.description import ArmDescription, Environment, Material
from cosserat_sim.simulator import RodSimulator
from reference_gen.scenarios import SegmentReference, get_scenario
from segment_controller.law import ControlGains, SegmentController
from soft_arm.metrics import nrmse

N = 40


def hydrogel(**changes) -> ArmDescription:
    """Table I's hydrogel arm underwater (buoyancy and drag), N = 40."""
    arm = ArmDescription(name="hydrogel", length=0.045, base_radius=0.003, tip_radius=0.0005,
                         material=Material(density=1300.0, youngs_modulus=0.6e6),
                         environment=Environment(gravity=(0.0, -9.81, 0.0), fluid_density=1000.0,
                                                 drag_coefficients=(1.2, 1.2, 0.1)),
                         n_nodes=N)
    return arm.replace(**changes)


class Loop:
    """The closed loop: the simulator sees whole-arm arrays, each controller only its slice."""

    def __init__(self, arm: ArmDescription, gains: ControlGains, timing: str):
        self.arm, self.timing = arm, timing
        self.sim = RodSimulator(arm)
        self.controllers = [SegmentController(arm.segment(k), gains, timing)
                            for k in range(1, arm.n_segments + 1)]

    def actuate(self, now: SegmentReference, nxt: SegmentReference) -> None:
        """Actuation acting in the solve at nxt.t; the state is the simulator's at now.t."""
        shape = (self.arm.n_nodes + 1, 6)
        offset, strain_gain, rate_gain = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        x, xt = self.sim.strains, self.sim.strain_rates
        for ctl in self.controllers:
            rows = list(ctl.nodes)
            own_now, own_next = now.select(ctl.nodes), nxt.select(ctl.nodes)
            if self.timing == "implicit":
                offset[rows], strain_gain[rows], rate_gain[rows] = ctl.affine_law(
                    own_next, strain_now=x[rows], reference_now=own_now)
            else:
                offset[rows] = ctl.command(x[rows], xt[rows], own_now, own_next)
        if self.timing == "implicit":
            self.sim.set_actuation(offset, strain_gain, rate_gain)
        else:
            self.sim.set_actuation(offset)

    def start(self, reference: SegmentReference) -> None:
        """Equilibrium on the reference at t_0, at rest (the controllers' history starts there
        too): the law evaluated at the reference strain itself (whose sections are the plant's
        at that equilibrium), then a static solve (the plant's sections follow its own stretch)."""
        if self.timing == "implicit":
            shape = (self.arm.n_nodes + 1, 6)
            offset, strain_gain, rate_gain = np.zeros(shape), np.zeros(shape), np.zeros(shape)
            for ctl in self.controllers:
                rows = list(ctl.nodes)
                offset[rows], strain_gain[rows], rate_gain[rows] = ctl.affine_law(
                    reference.select(ctl.nodes))
            self.sim.set_actuation(offset, strain_gain, rate_gain)
        else:
            offset = np.zeros((self.arm.n_nodes + 1, 6))
            for ctl in self.controllers:
                own = reference.select(ctl.nodes)
                offset[list(ctl.nodes)] = ctl.command(own.strain, np.zeros_like(own.strain),
                                                      own, own)
            self.sim.set_actuation(offset)
        report = self.sim.solve_static()
        assert report.status.name == "CONVERGED"


def run_scenario(name: str, timing: str, gains: ControlGains, duration: float):
    scenario = get_scenario(name, hydrogel(), duration=duration)
    arm = scenario.arm
    loop = Loop(arm, gains, timing)
    loop.start(scenario.arm_reference(0.0))
    strains, refs = [], []
    for i in range(int(round(duration / arm.dt))):
        now, nxt = scenario.arm_reference(i * arm.dt), scenario.arm_reference((i + 1) * arm.dt)
        loop.actuate(now, nxt)
        assert loop.sim.step().status.name == "CONVERGED"
        strains.append(loop.sim.strains[1:])
        refs.append(nxt.strain[1:])
    return nrmse(np.array(strains), np.array(refs), np.arange(1, arm.n_nodes + 1))


@pytest.mark.parametrize("timing", ["implicit", "sampled"])
def test_bending_tracks_in_both_timings(timing):
    """Bending, N = 40, 20 s, p = v = 1. uy (no gravity along it) is held by the feedforward
    (measured 0.005-0.006 %); ux carries the buoyant weight's sag, which internal actuators
    cannot cancel and feedback divides by (1 + p) (measured 5.2 %; the paper reports 5.0 %)."""
    result = run_scenario("bending", timing, ControlGains(), 20.0)
    assert set(result) == {"ux", "uy"}
    assert result["uy"].mean_percent < 0.1
    assert result["ux"].mean_percent < 7.0


def test_gravity_error_is_divided_by_one_plus_p():
    """Feedforward only (p = v = 0) leaves the whole gravity sag; p = 1 halves it."""
    ff = run_scenario("bending", "implicit", ControlGains(p1=0, v1=0, p2=0, v2=0), 20.0)
    pd = run_scenario("bending", "implicit", ControlGains(), 20.0)
    ratio = ff["ux"].mean_percent / pd["ux"].mean_percent
    assert ratio == pytest.approx(2.0, rel=0.05)


def constant_reference(arm: ArmDescription) -> SegmentReference:
    """A frozen reference with every kind of strain: shear (area != A0), extension, bending,
    torsion. Rates and accelerations are zero."""
    nodes = np.arange(arm.n_nodes + 1)
    shear = get_scenario("shear", arm, amplitude_scale=0.1).arm_reference(0.4).strain
    bending = get_scenario("bending", arm).arm_reference(20.0).strain
    torsion = get_scenario("torsion", arm).arm_reference(10.0).strain
    strain = np.zeros((len(nodes), 6))
    strain[:, 0:2] = shear[:, 0:2]
    strain[:, 2] = 1.1
    strain[:, 3:5] = bending[:, 3:5]
    strain[:, 5] = torsion[:, 5]
    zero = np.zeros_like(strain)
    area = 1.0 / np.linalg.norm(strain[:, :3], axis=1)
    return SegmentReference(0.0, tuple(nodes), strain, zero, zero, area)


@pytest.mark.parametrize("timing", ["implicit", "sampled"])
def test_feedforward_only_holds_a_constant_reference_exactly(timing):
    """No gravity, no fluid: the inverse constitutive law alone holds the reference strain at
    every node to solver tolerance, through the dynamic steps too (rates BDF-consistent)."""
    arm = hydrogel(environment=Environment(gravity=(0.0, 0.0, 0.0)))
    ref = constant_reference(arm)
    loop = Loop(arm, ControlGains(p1=0, v1=0, p2=0, v2=0), timing)
    loop.start(ref)
    scale = np.abs(ref.strain[1:]).max()
    errors = [np.abs(loop.sim.strains[1:] - ref.strain[1:]).max()]
    for i in range(10):
        now = SegmentReference(i * arm.dt, ref.nodes, ref.strain, ref.strain_rate,
                               ref.strain_accel, ref.area_scale)
        nxt = SegmentReference((i + 1) * arm.dt, ref.nodes, ref.strain, ref.strain_rate,
                               ref.strain_accel, ref.area_scale)
        loop.actuate(now, nxt)
        assert loop.sim.step().status.name == "CONVERGED"
        errors.append(np.abs(loop.sim.strains[1:] - ref.strain[1:]).max())
    assert max(errors) < 1e-8 * scale, errors
    # and the arm really is deformed (not a trivially straight rod): an S-shape off the z axis
    off_axis = np.linalg.norm(loop.sim.positions[:, :2], axis=1).max()
    assert off_axis > 0.05 * arm.length
    assert loop.sim.positions[-1, 2] > 1.05 * arm.length  # extended by vz = 1.1


@pytest.mark.parametrize("timing", ["implicit", "sampled"])
def test_feedforward_tracks_fast_shear_with_bdf_consistent_rates(timing):
    """Shear (omega dt = 2.2), feedforward only: the law's BDF reference rates match the plant's
    damping exactly, so only the loads it does not feed forward are left, and of those nearly
    only the arm's own inertia (its mass conserved at rho A0 per reference length): the
    translational acceleration of the rod beyond the node's own, which no local law feeds
    forward, about 0.32 % NRMSE here with or without gravity and fluid (with a negligible mass
    the same loop holds the reference some fifty times closer). The bound allows 10 % over it.
    Measured for contrast, not asserted: analytic rates give 35 % (they differ from the BDF rate
    by order one at omega dt = 2.2), and the reference fed one step late gives 64 %."""
    result = run_scenario("shear", timing, ControlGains(p1=0, v1=0, p2=0, v2=0), 3.0)
    assert set(result) == {"vx", "vy"}
    figures = (result["vx"].mean_percent, result["vy"].mean_percent)
    print(f"\n[shear feedforward, {timing}] vx / vy {figures[0]:.4f} / {figures[1]:.4f} %")
    assert max(figures) < 0.35, figures
