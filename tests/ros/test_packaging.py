"""Packaging: the pure libraries import no ROS, colcon builds the ament_python packages into the
layout `ros2 run` needs, pip installs give the same layout, package.xml is valid, `soft-arm`
dispatches (DESIGN.md section 7)."""
from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
AMENT_PACKAGES = ("arm_interface", "cosserat_sim", "segment_controller", "reference_gen",
                  "soft_arm")
EXECUTABLES = {
    "cosserat_sim": {"simulator": "cosserat_sim.ros.simulator_node:main",
                     "recorder": "cosserat_sim.ros.recorder_node:main",
                     "replay": "cosserat_sim.ros.replay_node:main"},
    "segment_controller": {"segment_controller": "segment_controller.ros.controller_node:main"},
    "reference_gen": {"reference": "reference_gen.ros.reference_node:main"},
    "soft_arm": {"report": "soft_arm.report:main"},
}
#: console scripts that are not ROS executables (pip: bin/ only; colcon: lib/<pkg> too)
COMMANDS = {"soft_arm": {"soft-arm": "soft_arm.cli:main"}}
#: modules that are the ROS side by design (besides every `<pkg>.ros` subpackage)
ROS_MODULES = {"arm_interface.ros_wire", "soft_arm.conformance", "soft_arm.conformance_harness",
               "soft_arm.launcher"}
BIN = Path(sys.executable).parent


def _library_modules(package: str) -> list[str]:
    """Every module of ``package`` outside its ROS parts, found on disk (nothing is imported)."""
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.submodule_search_locations, f"{package} is not importable"
    root = Path(list(spec.submodule_search_locations)[0])
    modules = []
    for path in sorted(root.rglob("*.py")):
        parts = (package, *path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        name = ".".join(parts)
        if "ros" in parts[1:] or name in ROS_MODULES or "__pycache__" in path.parts:
            continue
        modules.append(name)
    return modules


def _import_in_subprocess(modules: list[str], forbidden: str) -> dict:
    script = textwrap.dedent(f"""
        import importlib, json, sys
        culprit, errors = None, {{}}
        for name in {modules!r}:
            try:
                importlib.import_module(name)
            except Exception as error:
                errors[name] = f"{{type(error).__name__}}: {{error}}"
            if culprit is None and {forbidden!r} in sys.modules:
                culprit = name
        print(json.dumps({{"culprit": culprit, "errors": errors}}))
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                            timeout=300, cwd=REPO)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_library_modules_import_no_rclpy():
    modules = [m for p in AMENT_PACKAGES for m in _library_modules(p)]
    assert "arm_interface.config" in modules and "soft_arm.cli" in modules
    report = _import_in_subprocess(modules, "rclpy")
    assert not report["errors"], f"library modules failed to import: {report['errors']}"
    assert report["culprit"] is None, f"importing {report['culprit']} imported rclpy"


def test_arm_interface_imports_no_numba():
    report = _import_in_subprocess(_library_modules("arm_interface"), "numba")
    assert not report["errors"], report["errors"]
    assert report["culprit"] is None, f"importing {report['culprit']} imported numba"


# ---- package.xml ------------------------------------------------------------------------------
@pytest.mark.parametrize("package", AMENT_PACKAGES)
def test_package_xml_is_valid_format_3_ament_python(package):
    from catkin_pkg.package import parse_package

    manifest = parse_package(str(REPO / "src" / package / "package.xml"))
    manifest.validate()
    assert manifest.name == package
    assert manifest.package_format == 3
    assert manifest.get_build_type() == "ament_python"
    exec_depends = {dep.name for dep in manifest.exec_depends}
    assert {"rclpy", "python3-numpy"} <= exec_depends
    if package != "arm_interface":
        assert "arm_interface" in exec_depends
    assert (REPO / "src" / package / "resource" / package).is_file()


# ---- colcon -----------------------------------------------------------------------------------
def _colcon() -> str:
    colcon = BIN / "colcon"
    if not colcon.exists():
        pytest.fail(f"{colcon} not found: colcon-common-extensions is in requirements.txt "
                    "(run `make venv`)")
    return str(colcon)


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    """The five ament packages built by colcon from a copy of src/ alone (no config/ beside it:
    each package ships what it installs); the install prefix lies outside that copy, as in a
    separate ROS workspace."""
    base = tmp_path_factory.mktemp("colcon")
    workspace = base / "ws"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "install", "log")
    shutil.copytree(REPO / "src", workspace / "src", ignore=ignore)
    assert not (workspace / "config").exists()
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    env.pop("AMENT_PREFIX_PATH", None)
    listing = subprocess.run([_colcon(), "list", "-t"], cwd=workspace, env=env,
                             capture_output=True, text=True, timeout=120)
    assert listing.returncode == 0, listing.stderr
    types = {line.split("\t")[0]: line.split("\t")[-1] for line in listing.stdout.splitlines()}
    for package in AMENT_PACKAGES:
        assert types.get(package) == "(ros.ament_python)", listing.stdout
    build = subprocess.run(
        [_colcon(), "build", "--merge-install", "--build-base", str(base / "build"),
         "--install-base", str(base / "install"), "--packages-select", *AMENT_PACKAGES,
         "--event-handlers", "console_direct-"],
        cwd=workspace, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return base / "install"


def test_colcon_installs_the_ros2_run_layout(colcon_install):
    for package in AMENT_PACKAGES:
        assert (colcon_install / "share/ament_index/resource_index/packages" / package).is_file()
        assert (colcon_install / "share" / package / "package.xml").read_text() == \
            (REPO / "src" / package / "package.xml").read_text()
        for exe, target in EXECUTABLES.get(package, {}).items():
            path = colcon_install / "lib" / package / exe
            assert path.is_file() and os.access(path, os.X_OK), path
            text = path.read_text()
            # colcon keeps setuptools' console script (the interpreter that built it)
            assert text.startswith("#!") and "python" in text.splitlines()[0]
            assert f"'console_scripts', '{exe}'" in text
    for preset in (REPO / "config" / "arms").glob("*.yaml"):
        installed = colcon_install / "share/arm_interface/config/arms" / preset.name
        assert installed.read_text() == preset.read_text()
    for launch in (REPO / "src/soft_arm/launch").glob("*.launch.py"):
        assert (colcon_install / "share/soft_arm/launch" / launch.name).is_file()
    # one nodes.yaml, shipped by arm_interface; the launch file loads it from there
    assert (colcon_install / "share/arm_interface/config/nodes.yaml").read_text() == \
        (REPO / "config/nodes.yaml").read_text()
    # soft-arm itself lands in lib/soft_arm too (colcon puts every console script there)
    assert (colcon_install / "lib/soft_arm/soft-arm").is_file()


def test_ament_index_finds_colcon_executables(colcon_install):
    """What `ros2 run <pkg> <exe>` does: prefix from the ament index, then lib/<pkg>/<exe>."""
    script = textwrap.dedent(f"""
        import json, os
        from ament_index_python.packages import get_package_prefix
        out = {{}}
        for package in {list(EXECUTABLES)!r}:
            prefix = get_package_prefix(package)
            lib = os.path.join(prefix, "lib", package)
            out[package] = [prefix, sorted(f for f in os.listdir(lib)
                                           if os.access(os.path.join(lib, f), os.X_OK))]
        print(json.dumps(out))
    """)
    env = {**os.environ, "AMENT_PREFIX_PATH": str(colcon_install)}
    result = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout.strip().splitlines()[-1])
    for package, executables in EXECUTABLES.items():
        prefix, listed = found[package]
        assert Path(prefix) == colcon_install
        assert listed == sorted({**executables, **COMMANDS.get(package, {})})


def test_ros2_run_soft_arm_report(colcon_install, tmp_path):
    """`ros2 run soft_arm report` from the colcon install (no checkout on the path): it runs and
    refuses a directory that is not a bag with one line and exit 2."""
    site = next(colcon_install.glob("lib/python3*/site-packages"))
    env = {**os.environ, "AMENT_PREFIX_PATH": str(colcon_install), "PYTHONPATH": str(site)}
    report = colcon_install / "lib/soft_arm/report"
    result = subprocess.run([str(report), str(tmp_path)], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().startswith("soft-arm report: error: cannot read")
    assert "holds no .mcap file" in result.stderr and "Traceback" not in result.stderr


def test_installed_arm_interface_finds_presets_in_share(colcon_install, tmp_path):
    """From an install (no checkout around it), load_arm reads share/arm_interface/config/arms."""
    site = next(colcon_install.glob("lib/python3*/site-packages"))
    script = textwrap.dedent("""
        import json
        import arm_interface.config as config
        arm = config.load_arm("silicone_rubber")
        print(json.dumps({"module": config.__file__, "dirs": [str(d) for d in config.preset_dirs()],
                          "presets": config.available_presets(), "E": arm.material.youngs_modulus}))
    """)
    env = {key: value for key, value in os.environ.items() if key != "AMENT_PREFIX_PATH"}
    env["PYTHONPATH"] = str(site)
    result = subprocess.run([sys.executable, "-c", script], env=env, cwd=tmp_path,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(found["module"]).is_relative_to(site), found["module"]
    assert Path(found["dirs"][0]) == colcon_install / "share/arm_interface/config/arms"
    assert {"hydrogel", "silicone_paper", "silicone_rubber"} <= set(found["presets"])
    assert found["E"] == 1.5e6


# ---- pip install (the venv the tests run in) --------------------------------------------------
def _installed(package: str) -> importlib.metadata.Distribution:
    try:
        return importlib.metadata.distribution(package)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f"{package} is not pip-installed in {sys.prefix} (run `make venv`)")


@pytest.mark.parametrize("package", AMENT_PACKAGES)
def test_pip_install_gives_the_ros2_run_layout(package):
    dist = _installed(package)
    prefix = Path(sys.prefix)
    assert (prefix / "share/ament_index/resource_index/packages" / package).is_file()
    assert (prefix / "share" / package / "package.xml").is_file()
    assert dist.version == _manifest_version(package)
    console = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
    assert console == {**EXECUTABLES.get(package, {}), **COMMANDS.get(package, {})}
    console = EXECUTABLES.get(package, {})
    for exe, target in console.items():
        wrapper = prefix / "lib" / package / exe
        assert wrapper.is_file() and os.access(wrapper, os.X_OK), wrapper
        module, function = target.split(":")
        assert f"from {module} import {function}\n" in wrapper.read_text()
        assert (BIN / exe).is_file()  # pip's own console script


def _manifest_version(package: str) -> str:
    import xml.etree.ElementTree as ET

    return ET.parse(REPO / "src" / package / "package.xml").getroot().findtext("version")


@pytest.mark.parametrize("with_interpreter", [True, False])
def test_wrapper_runs_the_prefix_interpreter(tmp_path, with_interpreter):
    """The lib/<pkg>/<exe> wrapper hands itself and its arguments to <prefix>/bin/python when
    the prefix has one (a venv), else to python3 on PATH. Its last lines (the import of the node)
    are swapped for a print so that no node starts."""
    source = (REPO / "src/reference_gen/resource/scripts/reference").read_text()
    head, sep, _ = source.partition("import sys\n")
    assert sep, "wrapper layout changed"
    prefix = tmp_path / "prefix"
    wrapper = prefix / "lib" / "reference_gen" / "reference"
    wrapper.parent.mkdir(parents=True)
    wrapper.write_text(head + "import json, sys\nprint(json.dumps([sys.executable, sys.argv]))\n")
    wrapper.chmod(0o755)
    fallback = tmp_path / "path_bin"
    fallback.mkdir()
    (fallback / "python3").symlink_to(sys.executable)
    if with_interpreter:
        (prefix / "bin").mkdir()
        (prefix / "bin" / "python").symlink_to(sys.executable)
    env = {**os.environ, "PATH": f"{fallback}{os.pathsep}/usr/bin:/bin"}
    result = subprocess.run([str(wrapper), "--ros-args", "-p", "a b:=1"], env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    executable, argv = json.loads(result.stdout)
    expected = prefix / "bin" / "python" if with_interpreter else fallback / "python3"
    assert Path(executable) == expected
    assert argv == [str(wrapper), "--ros-args", "-p", "a b:=1"]


# ---- the soft-arm command ---------------------------------------------------------------------
def _soft_arm() -> list[str]:
    command = BIN / "soft-arm"
    return [str(command)] if command.exists() else [sys.executable, "-m", "soft_arm.cli"]


def test_soft_arm_help_lists_every_command_on_one_line():
    from soft_arm.cli import COMMANDS

    result = subprocess.run([*_soft_arm(), "--help"], capture_output=True, text=True,
                            timeout=60, env={**os.environ, "COLUMNS": "60"})
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    for name, command in COMMANDS.items():
        assert any(line.split()[:1] == [name] and line.strip().endswith(command.help)
                   for line in lines), f"{name} not listed on one line:\n{result.stdout}"
    assert set(COMMANDS) == {"bench", "run", "reproduce", "robustness", "launch", "report",
                             "repair-bag", "conformance", "reach", "goal"}


def test_soft_arm_command_is_installed():
    _installed("soft_arm")
    entry = {ep.name: ep.value for ep in importlib.metadata.distribution("soft_arm").entry_points}
    assert entry == {"soft-arm": "soft_arm.cli:main", "report": "soft_arm.report:main"}
    assert (BIN / "soft-arm").is_file()


def _with_target(monkeypatch, tmp_path, module_source: str, name: str = "target_mod"):
    import soft_arm.cli as cli

    (tmp_path / f"{name}.py").write_text(textwrap.dedent(module_source))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.COMMANDS, "probe", cli.Command(name, "main", "a probe command"))
    return cli


def test_dispatch_passes_the_remaining_argv_and_the_status(monkeypatch, tmp_path, capsys):
    cli = _with_target(monkeypatch, tmp_path, """
        import json
        def main(argv):
            print(json.dumps(argv))
            return 3
    """)
    argv = ["--out", "out/a b", "-v", "--", "positional", "--help"]
    assert cli.main(["probe", *argv]) == 3
    assert json.loads(capsys.readouterr().out) == argv


def test_missing_target_module_is_a_clear_error(monkeypatch, tmp_path, capsys):
    import soft_arm.cli as cli

    monkeypatch.setitem(cli.COMMANDS, "probe",
                        cli.Command("soft_arm.no_such_module", "main", "absent"))
    assert cli.main(["probe", "--x"]) == 2
    error = capsys.readouterr().err
    assert "soft-arm probe: not available: module soft_arm.no_such_module is not installed" in error


def test_missing_dependency_of_a_target_is_not_masked(monkeypatch, tmp_path):
    cli = _with_target(monkeypatch, tmp_path, """
        import no_such_dependency_of_the_target
        def main(argv):
            return 0
    """, name="broken_target")
    with pytest.raises(ModuleNotFoundError, match="no_such_dependency_of_the_target"):
        cli.main(["probe"])


def test_unknown_command_lists_the_commands():
    result = subprocess.run([*_soft_arm(), "frobnicate"], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert "invalid choice: 'frobnicate'" in result.stderr and "repair-bag" in result.stderr
