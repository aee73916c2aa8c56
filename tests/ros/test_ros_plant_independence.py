"""The plant is hardware's stand-in (DESIGN.md section 1): the simulator node imports neither
segment_controller nor reference_gen, and takes no scenario, reference or gain parameter."""
from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

CHECK = """
import sys
import cosserat_sim.ros.simulator_node as node
bad = sorted(m for m in sys.modules if m.split('.')[0] in ('segment_controller', 'reference_gen'))
print('IMPORTED', bad)
"""


def test_simulator_node_imports_no_controller_and_no_reference():
    proc = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "IMPORTED []" in proc.stdout, proc.stdout


def test_simulator_node_declares_no_scenario_or_gain_parameter():
    import inspect

    import cosserat_sim.ros.simulator_node as node
    from cosserat_sim.ros import sim_reporting

    text = inspect.getsource(node) + inspect.getsource(sim_reporting)
    for word in ('"scenario"', '"amplitude_scale"', '"gains"', "declare_gain_parameters",
                 "set_area_scale", "_hold_reference"):
        assert word not in text, word
