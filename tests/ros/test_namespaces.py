"""Two arms on one ROS domain, each in its own namespace set only by ``-r __ns:=`` (no
``namespace`` parameter): both runs complete, each bag holds its own arm's topics alone, each
report is its own, and the strains equal a run of one arm alone to 1e-9."""
from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from ros_support import child_env as _env
from ros_support import stop_nodes

N_NODES = 40
DURATION_S = 10.0  # 100 lockstep steps
ARMS = ("/left", "/right")


def _without_namespace_parameter(argv: list[str]) -> list[str]:
    out = []
    for a in argv:
        if a.startswith("namespace:="):
            out.pop()  # its "-p"
            continue
        out.append(a)
    return out


def _start(tmp: Path, env: dict, namespace: str, run_key: str) -> dict[str, subprocess.Popen]:
    from soft_arm.launcher import LaunchSettings, keyed_env, node_commands

    settings = LaunchSettings(scenario="bending", n_nodes=N_NODES, duration=DURATION_S,
                              namespace=namespace, startup_timeout_s=120.0)
    procs = {}
    for name, argv in node_commands(settings, 8, tmp / "bag"):
        argv = _without_namespace_parameter(argv)
        assert f"__ns:={namespace}" in argv
        with open(tmp / f"{name}.log", "w") as log:
            procs[name] = subprocess.Popen(argv, env=keyed_env(name, env, run_key), stdout=log,
                                           stderr=subprocess.STDOUT, start_new_session=True)
    return procs


def _run(tmp: Path, domain_id: int, namespaces: tuple[str, ...]) -> dict[str, dict]:
    from arm_interface import command_auth

    env = _env(domain_id)
    runs = {}
    try:
        for ns in namespaces:
            (tmp / ns.strip("/")).mkdir()
            runs[ns] = _start(tmp / ns.strip("/"), env, ns, command_auth.new_run_key())
        end = time.monotonic() + 300
        while any(r["simulator"].poll() is None for r in runs.values()):
            assert time.monotonic() < end, "a simulator still runs"
            time.sleep(0.1)
        time.sleep(0.5)  # the recorders' readers may still hold the last samples
    finally:
        codes = {ns: stop_nodes(procs) for ns, procs in runs.items()}
    return {ns: {"codes": codes[ns], "dir": tmp / ns.strip("/")} for ns in namespaces}


def _topics(bag: Path) -> set[str]:
    from mcap.reader import make_reader

    (path,) = list(bag.glob("*.mcap"))
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return {c.topic for c in summary.channels.values()}


@pytest.fixture(scope="module")
def arms(tmp_path_factory, domain_ids):
    together = _run(tmp_path_factory.mktemp("together"), domain_ids(), ARMS)
    alone = _run(tmp_path_factory.mktemp("alone"), domain_ids(), ("/solo",))
    return together, alone["/solo"]


def test_two_namespaced_arms_on_one_domain_run_side_by_side(arms):
    from soft_arm.report import read_series, write_report

    together, alone = arms
    for ns, run in [*together.items(), ("/solo", alone)]:
        bad = {n: c for n, c in run["codes"].items() if c != 0}
        assert not bad, {n: (run["dir"] / f"{n}.log").read_text()[-1500:] for n in bad}
    reference = read_series(alone["dir"] / "bag", namespace="/solo").strain
    for ns, run in together.items():
        bag = run["dir"] / "bag"
        topics = _topics(bag)
        mine = {t for t in topics if t.startswith(ns + "/")}
        assert {f"{ns}/segment_{k}/{kind}" for k in range(1, 9)
                for kind in ("state", "command", "reference")} <= mine
        others = [t for t in topics if t.startswith(tuple(a + "/" for a in ARMS if a != ns))]
        assert not others, others
        metrics = write_report(bag, run["dir"] / "report", namespace=ns, figures=False)
        assert metrics["complete"] is True and metrics["stopped_with_error"] is None
        series = read_series(bag, namespace=ns)
        assert series.strain.shape == reference.shape
        diff = float(np.nanmax(np.abs(series.strain - reference)))
        print(f"{ns}: strains against the arm alone, max |diff| = {diff:.3g}")
        assert diff <= 1e-9
