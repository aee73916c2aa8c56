"""The rod kernel's on-disk numba cache, kept consistent across its modules.

numba (``cache=True``) judges a cached function stale by its own source file only, but a kernel
function's machine code holds what it calls from the other kernel modules and their constants
(kernel_layout's columns): after an edit to kernel_law.py alone, ``advance`` would load its old
machine code, with the old law in it, and say nothing. So the digest of every kernel module's
source is kept beside numba's cache index; when it differs, every kernel function's cache is
flushed before its first use and compiles again.
"""
from __future__ import annotations

import hashlib
from pathlib import Path
from types import ModuleType

#: the kernel's modules, compiled into one another
KERNEL_MODULES = ("kernel_layout", "kernel_law", "kernel_sweep", "kernel_shooting", "kernel")
STAMP_NAME = "rod-kernel-sources.sha256"


def sources_digest(package_dir: Path) -> str:
    """sha256 of the kernel modules' sources (names and bytes), in KERNEL_MODULES order."""
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        h.update(name.encode() + b"\0")
        h.update((package_dir / f"{name}.py").read_bytes())
    return h.hexdigest()


def cached_functions(modules: list[ModuleType]) -> list:
    """The numba dispatchers compiled with ``cache=True`` defined in ``modules``."""
    found = []
    for module in modules:
        for value in vars(module).values():
            cache = getattr(value, "_cache", None)
            if getattr(value, "__module__", None) == module.__name__ and \
                    hasattr(cache, "flush") and hasattr(cache, "_cache_path"):
                found.append(value)
    return found


def flush_if_sources_changed(modules: list[ModuleType]) -> bool:
    """Flush every cached kernel function when the kernel's sources differ from those its
    cache was written from (True when flushed). Call before any kernel function runs. A cache
    folder that cannot be written leaves numba's own judgement in place."""
    functions = cached_functions(modules)
    if not functions:
        return False
    digest = sources_digest(Path(modules[0].__file__).resolve().parent)
    stamps = {Path(f._cache._cache_path) / STAMP_NAME for f in functions}
    if all(_read(stamp) == digest for stamp in stamps):
        return False
    for f in functions:
        try:
            f._cache.flush()
        except OSError:
            pass
    for stamp in stamps:
        try:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.write_text(digest + "\n")
        except OSError:
            pass
    return True


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def needs_compiling(functions: list) -> bool:
    """Whether any of ``functions`` (numba dispatchers) has no compiled form in its cache yet:
    its first call then compiles (tens of seconds for the rod kernel)."""
    for f in functions:
        try:
            if not f._cache._cache_file._load_index():
                return True
        except (AttributeError, OSError):
            return True
    return False
