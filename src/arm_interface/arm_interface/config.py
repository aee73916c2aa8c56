"""Arm presets (config/arms/*.yaml) and their validation.

A preset is a flat YAML mapping whose keys are the fields of ``ArmDescription``, ``Material`` and
``Environment`` (see config/arms/hydrogel.yaml). ``load_arm`` validates every key and value and
raises ``ConfigError`` with one line naming the file, the key and what is expected, e.g.
``config/arms/x.yaml: youngs_modulus: expected a number > 0 (Pa), got -1``.

Presets are looked up in the repository's config/arms/ (source checkouts and editable installs)
and in the installed share/arm_interface/config/arms/ (pip or colcon installs). Imports no ROS.
"""
from __future__ import annotations

import difflib
import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

from arm_interface.description import (
    ACTUATION_MODELS,
    ArmDescription,
    Environment,
    Material,
)

PACKAGE = "arm_interface"
PRESET_SUFFIX = ".yaml"


class ConfigError(ValueError):
    """An arm description that is missing a key, has an unknown key or a bad value.

    ``str(error)`` is one line: ``<source>: <key>: <what is expected>, got <value>``.
    """

    def __init__(self, source: str, key: str | None, message: str):
        self.source = source
        self.key = key
        self.message = message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")

    def __reduce__(self):
        return (type(self), (self.source, self.key, self.message))


class ParameterError(ConfigError):
    """A bad node or command-line parameter (not a preset key).

    ``str(error)`` is one line: ``parameter '<name>': <what is expected>, got <value>``.
    """

    def __init__(self, name: str, message: str):
        self.name = name
        self.source, self.key, self.message = "parameter", name, message
        ValueError.__init__(self, f"parameter {name!r}: {message}")

    def __reduce__(self):
        return (type(self), (self.name, self.message))


# ---- schema -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Key:
    """One preset key: its kind, its physical constraint and how to say what is expected."""

    name: str
    kind: str  #: "number", "integer", "vector3", "text", "choice", "optional_number"
    expected: str  #: completes "expected ..."
    valid: Callable[[Any], bool] = lambda value: True
    required: bool = True
    default: Any = None


def _positive(x: float) -> bool:
    return x > 0.0


def _non_negative(x: float) -> bool:
    return x >= 0.0


_KEYS: tuple[_Key, ...] = (
    _Key("name", "text", "a non-empty string", lambda x: bool(x.strip()), required=False),
    _Key("description", "text", "a string", required=False, default=""),
    _Key("length", "number", "a number > 0 (m)", _positive),
    _Key("base_radius", "number", "a number > 0 (m)", _positive),
    _Key("tip_radius", "number", "a number > 0 (m)", _positive),
    _Key("density", "number", "a number > 0 (kg/m^3)", _positive),
    _Key("youngs_modulus", "number", "a number > 0 (Pa)", _positive),
    _Key("poisson_ratio", "number", "a number in (-1, 0.5]", lambda x: -1.0 < x <= 0.5),
    _Key("shear_coefficient", "number", "a number > 0 (alpha_c, 4/3 for a circle)", _positive),
    _Key("gravity", "vector3", "a list of 3 numbers (m/s^2)"),
    _Key("fluid_density", "number", "a number >= 0 (kg/m^3; 0 in air)", _non_negative),
    _Key("drag_coefficients", "vector3", "a list of 3 numbers >= 0 (normal x, normal y, axial z)",
         lambda v: all(c >= 0.0 for c in v)),
    _Key("n_nodes", "integer", "an integer >= 1 (number of RK4 intervals N)", lambda n: n >= 1),
    _Key("n_segments", "integer", "an integer >= 1", lambda n: n >= 1),
    _Key("dt", "number", "a number > 0 (s)", _positive),
    _Key("bdf_alpha", "number", "a number in [-0.5, 0] (0 = BDF2)", lambda x: -0.5 <= x <= 0.0),
    _Key("damping_time", "optional_number", "null (2/f1) or a number > 0 (s)",
         lambda x: x is None or x > 0.0),
    _Key("actuation_model", "choice", "one of " + ", ".join(ACTUATION_MODELS),
         lambda x: x in ACTUATION_MODELS),
    _Key("tip_mass", "number", "a number >= 0 (kg)", _non_negative, required=False, default=0.0),
    _Key("max_actuator_strain", "number", "a number > 0 (strain bound of the default actuator "
         "limits)", _positive, required=False, default=25.0),
)
KEYS: dict[str, _Key] = {key.name: key for key in _KEYS}

_MATERIAL_KEYS = ("density", "youngs_modulus", "poisson_ratio", "shear_coefficient")
_ENVIRONMENT_KEYS = ("gravity", "fluid_density", "drag_coefficients")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _got(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if value is None:
        return "null"
    return str(value)


def _check(key: _Key, value: Any, source: str) -> Any:
    """The validated (and normalized) value of one key; ConfigError otherwise."""

    raw = value

    def fail() -> ConfigError:
        return ConfigError(source, key.name, f"expected {key.expected}, got {_got(raw)}")

    if key.kind == "number":
        if not _is_number(value):
            raise fail()
        value = float(value)
    elif key.kind == "optional_number":
        if value is not None:
            if not _is_number(value):
                raise fail()
            value = float(value)
    elif key.kind == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            raise fail()
    elif key.kind == "vector3":
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or not all(_is_number(c) for c in value)):
            raise fail()
        value = tuple(float(c) for c in value)
    elif key.kind in ("text", "choice"):
        if not isinstance(value, str):
            raise fail()
    if not key.valid(value):
        raise fail()
    return value


def validate(values: Mapping[str, Any], source: str, default_name: str = "arm") -> dict[str, Any]:
    """Check a flat mapping of preset keys; returns the normalized values with defaults filled.

    Raises ConfigError (one line) for an unknown key, a missing key, a wrong type, a
    non-physical value, or an n_nodes that the segments cannot share equally.
    """
    if not isinstance(values, Mapping):
        raise ConfigError(source, None,
                          f"expected a mapping of arm keys, got {type(values).__name__}")
    for name in values:
        if name not in KEYS:
            close = difflib.get_close_matches(str(name), KEYS, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(source, str(name),
                              f"unknown key{hint}; expected one of: {', '.join(KEYS)}")
    checked: dict[str, Any] = {}
    for key in _KEYS:
        if key.name not in values:
            if key.required:
                raise ConfigError(source, key.name, f"missing: expected {key.expected}")
            checked[key.name] = default_name if key.name == "name" else key.default
            continue
        checked[key.name] = _check(key, values[key.name], source)
    if checked["n_nodes"] % checked["n_segments"]:
        raise ConfigError(
            source, "n_nodes",
            f"expected a multiple of n_segments ({checked['n_segments']}), "
            f"got {checked['n_nodes']}")
    return checked


def build_arm(values: Mapping[str, Any]) -> ArmDescription:
    """ArmDescription from validated values (the output of ``validate``)."""
    return ArmDescription(
        name=values["name"],
        length=values["length"],
        base_radius=values["base_radius"],
        tip_radius=values["tip_radius"],
        material=Material(**{k: values[k] for k in _MATERIAL_KEYS}),
        environment=Environment(**{k: values[k] for k in _ENVIRONMENT_KEYS}),
        n_nodes=values["n_nodes"],
        n_segments=values["n_segments"],
        dt=values["dt"],
        bdf_alpha=values["bdf_alpha"],
        damping_time=values["damping_time"],
        actuation_model=values["actuation_model"],
        tip_mass=values["tip_mass"],
        max_actuator_strain=values["max_actuator_strain"],
    )


def arm_to_config(arm: ArmDescription) -> dict[str, Any]:
    """The flat preset mapping of ``arm`` (plain Python types): ``load_arm`` of it as a YAML file,
    or ``build_arm(validate(...))``, gives back an equal ArmDescription. For experiment records."""
    values: dict[str, Any] = {
        "name": arm.name,
        "length": arm.length,
        "base_radius": arm.base_radius,
        "tip_radius": arm.tip_radius,
    }
    values.update({k: getattr(arm.material, k) for k in _MATERIAL_KEYS})
    values.update({k: list(getattr(arm.environment, k)) for k in ("gravity", "drag_coefficients")})
    values["fluid_density"] = arm.environment.fluid_density
    for k in ("n_nodes", "n_segments", "dt", "bdf_alpha", "damping_time", "actuation_model",
              "tip_mass", "max_actuator_strain"):
        values[k] = getattr(arm, k)
    return values


# ---- YAML -------------------------------------------------------------------------------------
class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1.5e6`` as a float (PyYAML's YAML 1.1 rule wants ``1.5e+6``)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                   |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                   |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                   |[-+]?\.(?:inf|Inf|INF)
                   |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _display(path: Path) -> str:
    """``path`` relative to the current directory when it is below it (shorter messages)."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def parse_yaml(text: str) -> Any:
    """``yaml.safe_load`` through libyaml when PyYAML has it: a bag's metadata.yaml (21 kB) in
    12 ms instead of 97 (a launch's report parses it three times)."""
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def read_yaml(path: Path) -> Any:
    """Parsed YAML of ``path``; ConfigError (one line) when unreadable or not YAML."""
    source = _display(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ConfigError(source, None, f"cannot read: {error.strerror or error}") from None
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(source, None, f"not valid YAML{where}: {problem}") from None


# ---- preset lookup ----------------------------------------------------------------------------
def preset_dirs() -> list[Path]:
    """Directories searched for presets, in order, existing ones only (duplicates removed).

    1. $SOFT_ARM_CONFIG_DIR/arms (an explicit override);
    2. the package source's config/arms (src/arm_interface/config/arms: source tree, editable
       install; the repository's config/ links to it), then the repository's config/arms;
    3. share/arm_interface/config/arms under the ament index (AMENT_PREFIX_PATH), this
       interpreter's prefix, and the install prefix this module was installed into (colcon).
    """
    candidates: list[Path] = []
    override = os.environ.get("SOFT_ARM_CONFIG_DIR")
    if override:
        candidates.append(Path(override) / "arms")
    here = Path(__file__).resolve()
    candidates.append(here.parents[1] / "config" / "arms")  # the package's source (src/<pkg>)
    share = Path("share") / PACKAGE / "config" / "arms"
    for parent in here.parents:
        if (parent / "src" / PACKAGE).is_dir():  # the repository root
            candidates.append(parent / "config" / "arms")
        candidates.append(parent / share)
        if (parent / ".git").exists():
            break
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / share)
    candidates.append(Path(sys.prefix) / share)
    found: list[Path] = []
    for path in candidates:
        if path.is_dir() and any(path.glob("*" + PRESET_SUFFIX)):
            resolved = path.resolve()
            if resolved not in found:
                found.append(resolved)
    return found


def _presets() -> dict[str, Path]:
    presets: dict[str, Path] = {}
    for directory in preset_dirs():
        for path in sorted(directory.glob("*" + PRESET_SUFFIX)):
            presets.setdefault(path.stem, path)  # the first directory wins
    return presets


def available_presets() -> list[str]:
    """Names of the arm presets that ``load_arm`` finds (sorted)."""
    return sorted(_presets())


def _looks_like_path(name: str) -> bool:
    return os.sep in name or "/" in name or name.endswith((".yaml", ".yml"))


def resolve_preset(name_or_path: str | os.PathLike) -> Path:
    """The YAML file of a preset name or a path; ConfigError listing the presets if unknown."""
    text = os.fspath(name_or_path)
    if isinstance(name_or_path, os.PathLike) or _looks_like_path(text):
        path = Path(text)
        if not path.is_file():
            raise ConfigError(text, None, "no such arm description file")
        return path
    presets = _presets()
    if text not in presets:
        available = ", ".join(sorted(presets)) or "none found"
        searched = ", ".join(str(d) for d in preset_dirs()) or "no preset directory found"
        raise ConfigError(f"arm preset {text!r}", None,
                          f"unknown; available presets: {available} (searched {searched})")
    return presets[text]


def load_arm(name_or_path: str | os.PathLike, **overrides: Any) -> ArmDescription:
    """The ArmDescription of a preset name (``"hydrogel"``) or a YAML file path.

    ``overrides`` replace preset keys before validation (same names as the YAML keys, e.g.
    ``load_arm("hydrogel", n_nodes=40, dt=0.05)``) and are validated like the file.
    Raises ConfigError (a ValueError) with one line naming the file, the key and what is expected.
    """
    path = resolve_preset(name_or_path)
    source = _display(path)
    values = read_yaml(path)
    if values is None:
        raise ConfigError(source, None, "empty file: expected a mapping of arm keys")
    if not isinstance(values, Mapping):
        raise ConfigError(source, None,
                          f"expected a mapping of arm keys, got {type(values).__name__}")
    try:
        checked = validate({**values, **overrides}, source, default_name=path.stem)
    except ConfigError as error:
        if error.key in overrides:
            raise ConfigError(f"{source} (override)", error.key, error.message) from None
        raise
    return build_arm(checked)
