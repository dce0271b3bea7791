"""The on-disk kernel cache: generated modules written once, compiled once per machine."""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

from ddism_lab.simulate.codegen import _generate_module_source, _KernelSpec

log = logging.getLogger("ddism_lab")


_MODULES: dict[str, ModuleType] = {}


def _kernel_cache_dir() -> Path:
    base = os.environ.get("DDISM_LAB_KERNEL_CACHE")
    path = Path(base) if base else Path.home() / ".cache" / "ddism_lab" / "kernels"
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError:
        path = Path(tempfile.gettempdir()) / "ddism_lab_kernels"
        path.mkdir(parents=True, exist_ok=True)
    return path


def _load_kernel_module(sp: _KernelSpec) -> ModuleType:
    """Generate (once), write and import the kernel module of ``sp`` (cached per process)."""
    source = _generate_module_source(sp)
    digest = hashlib.sha256(source.encode()).hexdigest()[:20]
    hit = _MODULES.get(digest)
    if hit is not None:
        return hit
    path = _kernel_cache_dir() / f"ddism_kernel_{digest}.py"
    if not path.exists() or path.read_text() != source:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(source)
        os.replace(tmp, path)
    name = f"ddism_lab_kernel_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _MODULES[digest] = module
    return module
