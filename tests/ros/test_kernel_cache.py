"""The rod kernel's numba cache follows every kernel module (cosserat_sim.kernel_cache): an edit
to kernel_layout.py alone recompiles ``commit`` (defined in kernel.py, which did not change),
where numba on its own would load the old machine code. On a copy of the package, so the
suite's own cache is untouched."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cosserat_sim

PROBE = """
import json
import numpy as np
from cosserat_sim import kernel
xs = np.ones((kernel.STAGES_PER_INTERVAL, kernel.N_STAGE_VALUES))
xc, xp, xt = np.zeros_like(xs), np.zeros_like(xs), np.zeros_like(xs)
kernel.commit_static(xs, xc, xp, xt, 1)
stats = kernel.commit_static.stats
print(json.dumps({"file": kernel.__file__, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values())}))
"""


def _probe(root: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(root)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    env.pop("NUMBA_CACHE_DIR", None)
    proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                          text=True, timeout=300, cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_an_edit_to_one_kernel_module_recompiles_the_others(tmp_path):
    package = Path(cosserat_sim.__file__).resolve().parent
    copy = tmp_path / "cosserat_sim"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__", "ros"))
    first = _probe(tmp_path)
    assert first["file"].startswith(str(copy)) and first["misses"] == 1, first
    assert _probe(tmp_path)["hits"] == 1  # nothing changed: numba's cache is used
    layout = copy / "kernel_layout.py"
    layout.write_text(layout.read_text() + "\n# an edit elsewhere in the kernel\n")
    after = _probe(tmp_path)
    assert after["misses"] == 1 and after["hits"] == 0, after
    assert _probe(tmp_path)["hits"] == 1  # and cached again from then on
