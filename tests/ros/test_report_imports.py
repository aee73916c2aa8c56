"""Dependencies point one way (shared interface -> ... -> plant -> tools): `soft-arm report`
reads a bag through the shared package and imports neither the plant (cosserat_sim) nor numba,
so a machine that only analyses bags needs neither (issue 21)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytest.importorskip("rclpy")

from synthetic_runs import write_run  # noqa: E402

CHECK = """
import json, sys
from soft_arm.cli import main
code = main(["report", sys.argv[1], "--out", sys.argv[2], "--allow-no-scenario", *sys.argv[3:]])
roots = sorted({m.split('.')[0] for m in sys.modules} & {'cosserat_sim', 'numba'})
print(json.dumps({"code": code, "imported": roots}))
"""


@pytest.mark.parametrize("figures", [False, True], ids=["metrics", "figures"])
def test_report_imports_neither_the_plant_nor_numba(tmp_path, figures):
    write_run(tmp_path / "bag")
    flags = [] if figures else ["--no-figures"]
    proc = subprocess.run([sys.executable, "-c", CHECK, str(tmp_path / "bag"),
                           str(tmp_path / "report"), *flags],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result == {"code": 0, "imported": []}, (result, proc.stderr[-2000:])
    assert (tmp_path / "report" / "metrics.json").exists()
