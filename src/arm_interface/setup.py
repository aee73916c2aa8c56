"""Packaging of arm_interface (ament_python), for colcon and for pip.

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

PACKAGE = "arm_interface"
os.chdir(os.path.dirname(os.path.abspath(__file__)))  # data_files paths are relative to here
VERSION = ET.parse("package.xml").getroot().findtext("version").strip()

#: executable name -> entry point (module:function)
EXECUTABLES: dict[str, str] = {}

DATA_FILES = [
    ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
    (f"share/{PACKAGE}", ["package.xml"]),
]
if EXECUTABLES:
    DATA_FILES.append((f"lib/{PACKAGE}", [f"resource/scripts/{exe}" for exe in EXECUTABLES]))

# The presets and nodes.yaml live in this package (config/; the repository's config/ is a link to
# it), so a copy of src/ alone builds; installed under share/arm_interface/config, where
# load_arm() and the launch file find them.
ARM_PRESETS = sorted(glob("config/arms/*.yaml"))
if not ARM_PRESETS or not os.path.isfile("config/nodes.yaml"):
    raise SystemExit(f"{PACKAGE}: {os.path.abspath('config')} lacks arms/*.yaml or nodes.yaml: "
                     f"the package's arm presets and node parameters ship from there")
DATA_FILES += [
    (f"share/{PACKAGE}/config/arms", ARM_PRESETS),
    (f"share/{PACKAGE}/config", ["config/nodes.yaml"]),
    # example trajectory files (reference_gen.trajectory), documented in their own comments
    (f"share/{PACKAGE}/config/trajectories", sorted(glob("config/trajectories/*"))),
]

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
    description="soft-arm: arm description, presets, wire contract, rosbag2 MCAP bags",
    license="Apache-2.0",
    python_requires=">=3.11",
    packages=find_packages(include=[PACKAGE, PACKAGE + ".*"]),
    # the nodes' --help (node_help.py); the run's Fast DDS profile (dds_transport.py)
    package_data={PACKAGE: ["node_parameters.json", "fastdds_loopback_udp.xml"]},
    data_files=DATA_FILES,
    install_requires=['numpy', 'scipy', 'pyyaml', 'mcap'],
    zip_safe=False,
    entry_points={"console_scripts": [f"{exe} = {target}" for exe, target in EXECUTABLES.items()]},
    cmdclass={"install_data": InstallData},
    distclass=EditableDataDistribution,
)
