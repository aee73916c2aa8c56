"""Arm presets and node parameters: the values of DESIGN.md section 3 and one-line errors."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from arm_interface.config import (
    ConfigError,
    arm_to_config,
    available_presets,
    build_arm,
    load_arm,
    validate,
)
from arm_interface.description import first_bending_frequency

REPO = Path(__file__).resolve().parents[2]
HYDROGEL_YAML = REPO / "config" / "arms" / "hydrogel.yaml"


def test_presets_are_available():
    assert {"hydrogel", "silicone_paper", "silicone_rubber"} <= set(available_presets())


def test_hydrogel_preset_values():
    arm = load_arm("hydrogel")
    assert arm.name == "hydrogel"
    assert (arm.length, arm.base_radius, arm.tip_radius) == (0.045, 0.003, 0.0005)
    assert arm.material.density == 1300.0
    assert arm.material.youngs_modulus == 0.6e6
    assert arm.material.poisson_ratio == 0.5
    assert arm.material.shear_coefficient == pytest.approx(4.0 / 3.0, rel=1e-15)
    assert arm.environment.fluid_density == 1000.0
    assert arm.environment.drag_coefficients == (1.2, 1.2, 0.1)
    assert arm.environment.gravity == (0.0, -9.81, 0.0)
    # gravity is perpendicular to the undeformed arm (+z): a horizontal cantilever
    assert arm.environment.gravity[2] == 0.0
    assert (arm.n_nodes, arm.n_segments, arm.nodes_per_segment) == (80, 8, 10)
    assert arm.dt == 0.1 and arm.bdf_alpha == 0.0
    assert arm.actuation_model == "active_stress"
    assert arm.damping_time is None
    assert arm.resolved_damping_time == pytest.approx(2.0 / first_bending_frequency(arm))
    assert arm.tip_mass == 0.0


@pytest.mark.parametrize("name", ["hydrogel", "silicone_rubber"])
def test_tapered_bending_eigenvalue_is_the_rayleigh_quotient_of_inverse_iteration(
        name, monkeypatch):
    """The tapered beam's lowest w^2 of K q = w^2 M q (numpy, no scipy at start-up) against the
    Rayleigh quotient of 200 inverse iterations on the same matrices (error quadratic in the
    mode's); scipy.linalg.eigh agrees to its own rounding (8e-9 measured)."""
    import numpy as np
    from scipy.linalg import eigh

    from arm_interface import description

    captured = {}
    solve = description._lowest_generalized_eigenvalue

    def capture(k, m):
        captured["k"], captured["m"] = k, m
        return solve(k, m)

    monkeypatch.setattr(description, "_lowest_generalized_eigenvalue", capture)
    frequency = description.first_bending_frequency.__wrapped__(load_arm(name))
    k, m = captured["k"], captured["m"]
    q = np.ones(len(k))
    for _ in range(200):
        q = np.linalg.solve(k, m @ q)
        q /= np.linalg.norm(q)
    reference = (q @ k @ q) / (q @ m @ q)
    assert solve(k, m) == pytest.approx(reference, rel=1e-10)
    assert frequency == pytest.approx(math.sqrt(reference) / (2 * math.pi), rel=1e-10)
    assert (eigh(k, m, eigvals_only=True, subset_by_index=[0, 0])[0]
            == pytest.approx(reference, rel=1e-7))


def test_nearly_uniform_arm_meets_the_cantilever_formula():
    """The finite-element path (taper 1e-9) against beta_1 L = 1.8751 of a uniform cantilever."""
    from arm_interface import description

    uniform = load_arm("hydrogel").replace(tip_radius=0.003)
    tapered = uniform.replace(tip_radius=0.003 * (1 + 1e-9))
    assert description.first_bending_frequency(tapered) == pytest.approx(
        description.first_bending_frequency(uniform), rel=1e-6)


@pytest.mark.parametrize("name, density, modulus", [
    ("silicone_paper", 2330.0, 188e9),   # the paper's Table I (crystalline silicon's values)
    ("silicone_rubber", 1100.0, 1.5e6),
])
def test_silicone_presets_are_ten_times_larger_and_in_air(name, density, modulus):
    hydrogel, arm = load_arm("hydrogel"), load_arm(name)
    assert arm.name == name
    assert arm.material.density == density
    assert arm.material.youngs_modulus == modulus
    for field in ("length", "base_radius", "tip_radius"):
        assert getattr(arm, field) == pytest.approx(10 * getattr(hydrogel, field), rel=1e-12)
    assert arm.environment.fluid_density == 0.0
    assert arm.environment.drag_coefficients == (0.0, 0.0, 0.0)
    assert arm.environment.gravity == hydrogel.environment.gravity
    assert (arm.n_nodes, arm.n_segments, arm.dt) == (80, 8, 0.1)
    assert arm.actuation_model == "active_stress" and arm.damping_time is None


def test_load_by_path_and_overrides():
    by_path = load_arm(HYDROGEL_YAML)
    assert by_path == load_arm("hydrogel")
    arm = load_arm("hydrogel", n_nodes=40, dt=0.05, youngs_modulus=1e6, damping_time=0.2)
    assert (arm.n_nodes, arm.dt, arm.material.youngs_modulus, arm.damping_time) == (40, 0.05, 1e6,
                                                                                  0.2)
    assert arm.length == by_path.length


@pytest.mark.parametrize("name", ["hydrogel", "silicone_paper", "silicone_rubber"])
def test_arm_to_config_round_trips(name, tmp_path):
    arm = load_arm(name, damping_time=0.3, tip_mass=0.01)
    path = tmp_path / "copy.yaml"
    path.write_text(yaml.safe_dump(arm_to_config(arm)))
    assert load_arm(path) == arm
    assert build_arm(validate(arm_to_config(arm), "record")) == arm


def test_exponent_without_sign_is_a_number(tmp_path):
    # PyYAML's YAML 1.1 rule reads 1.5e6 as a string; presets are written by people.
    text = HYDROGEL_YAML.read_text().replace("0.6e+6", "1.5e6")
    assert "1.5e6" in text
    path = tmp_path / "plain_exponent.yaml"
    path.write_text(text)
    assert load_arm(path).material.youngs_modulus == 1.5e6


def test_tip_radius_larger_than_base_is_allowed(tmp_path):
    path = _variant(tmp_path, tip_radius=0.004)
    arm = load_arm(path)
    assert arm.tip_radius == 0.004 and math.isclose(float(arm.radius(arm.length)), 0.004)


# ---- bad configurations -----------------------------------------------------------------------
_DELETE = object()


def _variant(tmp_path: Path, **changes) -> Path:
    values = yaml.safe_load(HYDROGEL_YAML.read_text())
    for key, value in changes.items():
        if value is _DELETE:
            del values[key]
        else:
            values[key] = value
    path = tmp_path / "x.yaml"
    path.write_text(yaml.safe_dump(values))
    return path


BAD_CASES = [
    # (changes, key named in the message, fragment of what is expected)
    ({"youngs_modulus": _DELETE}, "youngs_modulus", "missing"),
    ({"youngs_modulous": 1e6}, "youngs_modulous", "unknown key (did you mean youngs_modulus?)"),
    ({"youngs_modulus": -1}, "youngs_modulus", "expected a number > 0 (Pa), got -1"),
    ({"youngs_modulus": 0}, "youngs_modulus", "> 0"),
    ({"density": "heavy"}, "density", "got 'heavy'"),
    ({"density": 0.0}, "density", "> 0 (kg/m^3)"),
    ({"density": True}, "density", "got True"),
    ({"length": 0.0}, "length", "> 0 (m)"),
    ({"base_radius": -0.003}, "base_radius", "> 0 (m)"),
    ({"tip_radius": 0.0}, "tip_radius", "> 0 (m)"),
    ({"poisson_ratio": 0.6}, "poisson_ratio", "(-1, 0.5]"),
    ({"poisson_ratio": -1.0}, "poisson_ratio", "(-1, 0.5]"),
    ({"dt": 0.0}, "dt", "> 0 (s)"),
    ({"dt": -0.1}, "dt", "> 0 (s)"),
    ({"dt": float("nan")}, "dt", "got nan"),
    ({"n_nodes": 81}, "n_nodes", "multiple of n_segments (8), got 81"),
    ({"n_nodes": 80.0}, "n_nodes", "an integer"),
    ({"n_segments": 0}, "n_segments", "an integer >= 1"),
    ({"actuation_model": "pneumatic"}, "actuation_model",
     "one of active_stress, distributed_load, got 'pneumatic'"),
    ({"bdf_alpha": 0.1}, "bdf_alpha", "[-0.5, 0]"),
    ({"bdf_alpha": -0.6}, "bdf_alpha", "[-0.5, 0]"),
    ({"gravity": [0.0, -9.81]}, "gravity", "a list of 3 numbers"),
    ({"drag_coefficients": [1.2, -1.0, 0.1]}, "drag_coefficients", ">= 0"),
    ({"fluid_density": -1.0}, "fluid_density", ">= 0"),
    ({"damping_time": 0.0}, "damping_time", "null (2/f1) or a number > 0 (s)"),
    ({"tip_mass": -0.1}, "tip_mass", ">= 0 (kg)"),
]


@pytest.mark.parametrize("changes, key, expected", BAD_CASES,
                         ids=[f"{c[1]}-{i}" for i, c in enumerate(BAD_CASES)])
def test_bad_config_gives_one_line_naming_the_key(tmp_path, changes, key, expected):
    path = _variant(tmp_path, **changes)
    with pytest.raises(ConfigError) as caught:
        load_arm(path)
    message = str(caught.value)
    assert "\n" not in message
    assert f"x.yaml: {key}: " in message
    assert expected in message
    assert caught.value.key == key
    assert isinstance(caught.value, ValueError)


def test_bad_override_names_the_key_and_the_override():
    with pytest.raises(ConfigError, match=r"hydrogel\.yaml \(override\): dt: expected a number "
                                          r"> 0 \(s\), got -0\.1$"):
        load_arm("hydrogel", dt=-0.1)
    with pytest.raises(ConfigError, match=r"\(override\): radius: unknown key"):
        load_arm("hydrogel", radius=0.01)


def test_unknown_preset_lists_the_available_ones():
    with pytest.raises(ConfigError) as caught:
        load_arm("granite")
    message = str(caught.value)
    assert "\n" not in message
    assert "'granite'" in message
    for name in ("hydrogel", "silicone_paper", "silicone_rubber"):
        assert name in message


@pytest.mark.parametrize("text, expected", [
    ("length: [0.045\n", "not valid YAML at line"),
    ("- 1\n- 2\n", "expected a mapping of arm keys, got list"),
    ("", "empty file"),
])
def test_unreadable_files_give_one_line(tmp_path, text, expected):
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        load_arm(path)
    assert "\n" not in str(caught.value)
    assert str(caught.value).split(": ")[0].endswith("broken.yaml")
    assert expected in str(caught.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such arm description file"):
        load_arm(tmp_path / "absent.yaml")


# ---- node parameters --------------------------------------------------------------------------
NODES_YAML = REPO / "config" / "nodes.yaml"
NODE_PARAMETERS = {
    "simulator": {"arm", "scenario", "mode", "command_timeout_s", "namespace"},
    "reference": {"arm", "scenario", "horizon_s"},
    "recorder": {"output"},
    **{f"segment_controller_{k}": {"arm", "segment", "p1", "v1", "p2", "v2", "km1", "km2",
                                   "timing"} for k in range(1, 9)},
}


def test_nodes_yaml_sets_every_parameter_under_one_node_key_only():
    document = yaml.safe_load(NODES_YAML.read_text())
    assert "/**" not in document, "a /** section next to node keys sets parameters twice"
    names = {key.removeprefix("/**/"): value["ros__parameters"] for key, value in document.items()}
    assert set(names) == set(NODE_PARAMETERS)
    from reference_gen.scenarios import SCENARIOS

    for node, required in NODE_PARAMETERS.items():
        parameters = names[node]
        assert required <= set(parameters), f"{node} lacks {required - set(parameters)}"
        if "arm" in parameters:
            load_arm(parameters["arm"])  # a preset that exists and validates
        if "scenario" in parameters:
            assert parameters["scenario"] in SCENARIOS
    assert names["simulator"]["mode"] in ("lockstep", "realtime")
    for k in range(1, 9):
        controller = names[f"segment_controller_{k}"]
        assert controller["segment"] == k
        assert controller["timing"] == "sampled"
        # the library's default gains (sampled timing: v < 1 damps the z = -1 pole that the
        # one-sample delay gives p = v = 1, DESIGN.md 4)
        from segment_controller.law import DEFAULT_GAINS, GAIN_PRESETS

        default = GAIN_PRESETS[DEFAULT_GAINS]
        for key in ("p1", "v1", "p2", "v2", "i1", "i2", "km1", "km2"):
            assert controller[key] == getattr(default, key), key
        assert controller["v1"] < 1.0 and controller["v2"] < 1.0


def test_rcl_accepts_nodes_yaml(ros_env):
    """rcl parses the file and hands each node (in the /arm namespace) its own parameters."""
    script = (
        "import sys, json, rclpy\n"
        "from rclpy.node import Node\n"
        "rclpy.init(args=sys.argv)\n"
        "out = {}\n"
        "for name in ('simulator', 'reference', 'recorder', 'segment_controller_5'):\n"
        "    node = Node(name, namespace='/arm', "
        "automatically_declare_parameters_from_overrides=True)\n"
        "    out[name] = {k: p.value for k, p in node.get_parameters_by_prefix('').items()}\n"
        "    node.destroy_node()\n"
        "rclpy.shutdown()\n"
        "print(json.dumps(out))\n"
    )
    result = subprocess.run([sys.executable, "-c", script, "--ros-args", "--params-file",
                             str(NODES_YAML)], env=ros_env, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    import json

    parameters = json.loads(result.stdout.strip().splitlines()[-1])
    assert parameters["simulator"]["mode"] == "lockstep"
    assert parameters["segment_controller_5"]["segment"] == 5
    assert parameters["reference"]["use_sim_time"] is True
    assert parameters["simulator"]["use_sim_time"] is False
