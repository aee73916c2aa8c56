"""`soft-arm reproduce` on a shortened plan: both starts (rest, reference) per mode, the table
with the whole-run and shape columns, and the results summary (docs/results.md)."""
from __future__ import annotations

import json

from soft_arm.reproduce import main


def test_reproduce_writes_both_starts_and_the_summary(tmp_path):
    out = tmp_path / "rep"
    assert main(["--out", str(out), "--duration", "6", "--scenarios", "torsion", "--arms",
                 "hydrogel", "--no-figures", "--jobs", "1"]) == 0
    table = (out / "table.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| torsion | hydrogel")]
    starts = {line.split("|")[6].strip() for line in rows}
    assert starts == {"rest", "reference"}
    summary = (out / "summary.md").read_text().splitlines()
    assert summary[0].startswith("| scenario | component | paper %")
    torsion = [line for line in summary if line.startswith("| torsion | uz | 4.54")]
    assert len(torsion) == 1 and "✓" in torsion[0]
    results = json.loads((out / "results.json").read_text())
    rest = [r for r in results if r["name"] ==
            "torsion-hydrogel-active_stress-sampled-integral"][0]
    assert rest["mass_drift_relative"] == 0.0
    assert set(rest["shape"]) == {"backbone_max_error_percent_L", "backbone_rms_error_percent_L",
                                  "tip_position_error_max_mm", "tip_orientation_error_max_deg"}
    # from rest the whole run includes the ramp-in: worse than the scored window
    assert rest["nrmse_percent_whole_run"]["uz"] > rest["nrmse_percent"]["uz"]
