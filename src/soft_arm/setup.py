"""Packaging of soft_arm (ament_python), for colcon and for pip.

colcon installs the console scripts into lib/<pkg> (setup.cfg). pip puts them in bin/ and ignores
setup.cfg there, so the same executables also ship as wrappers in lib/<pkg> via data_files.
Either way `ros2 run <pkg> <exe>` finds them once the prefix is on AMENT_PREFIX_PATH
(DESIGN.md section 7).
"""
import os
import xml.etree.ElementTree as ET
from glob import glob

from setuptools import find_packages, setup
from setuptools.dist import Distribution

try:  # setuptools >= 69 has its own; older ones take distutils' (setuptools' copy of it)
    from setuptools.command.install_data import install_data
except ImportError:
    from distutils.command.install_data import install_data

PACKAGE = "soft_arm"
os.chdir(os.path.dirname(os.path.abspath(__file__)))  # data_files paths are relative to here
VERSION = ET.parse("package.xml").getroot().findtext("version").strip()

#: executable name -> entry point (module:function)
EXECUTABLES = {
    "report": "soft_arm.report:main",  # `ros2 run soft_arm report BAG`
}
#: console scripts that pip puts on PATH only (colcon: lib/<pkg> too)
COMMANDS = {"soft-arm": "soft_arm.cli:main"}

DATA_FILES = [
    ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
    (f"share/{PACKAGE}", ["package.xml"]),
]
if EXECUTABLES:
    DATA_FILES.append((f"lib/{PACKAGE}", [f"resource/scripts/{exe}" for exe in EXECUTABLES]))
LAUNCH_FILES = sorted(glob("launch/*.launch.py"))
if LAUNCH_FILES:
    DATA_FILES.append((f"share/{PACKAGE}/launch", LAUNCH_FILES))


class InstallData(install_data):
    """Skips the lib/<pkg> wrappers where the console scripts already land (colcon)."""

    def run(self) -> None:
        install = self.get_finalized_command("install")
        lib_dir = os.path.join(self.install_dir, "lib", PACKAGE)
        if os.path.normpath(install.install_scripts) == os.path.normpath(lib_dir):
            self.data_files = [(d, f) for d, f in self.data_files if d != f"lib/{PACKAGE}"]
        super().run()


class EditableDataDistribution(Distribution):
    """setuptools' editable_wheel asks has_data(), which only has_data_files() answers: without
    this an editable install leaves out every data file (the ament index marker, package.xml,
    the lib/<pkg> wrappers)."""

    def has_data(self) -> bool:
        return bool(self.has_data_files())


setup(
    name=PACKAGE,
    version=VERSION,
    description="soft-arm: ROS 2 control stack for soft continuum arms (CLI, experiments, "
                "metrics, figures)",
    license="Apache-2.0",
    python_requires=">=3.11",
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    data_files=DATA_FILES,
    # the sibling packages install from this repository (make venv, colcon); not named here so
    # pip never looks for them on an index
    install_requires=["numpy", "scipy", "pyyaml", "matplotlib", "tqdm"],
    zip_safe=False,
    entry_points={"console_scripts": [f"{exe} = {target}"
                                      for exe, target in {**COMMANDS, **EXECUTABLES}.items()]},
    cmdclass={"install_data": InstallData},
    distclass=EditableDataDistribution,
)
