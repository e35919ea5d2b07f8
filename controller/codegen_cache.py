"""On-disk cache of C code generated from CasADi functions and compiled with the system gcc.

THIS IS THE ONLY MODULE IN ``controller`` THAT TOUCHES FILES OR STARTS PROCESSES.

A CasADi ``Function`` is written to C (``Function.generate``), compiled into a shared library
with ``gcc``/``cc`` and loaded back with ``casadi.external``. The library lives in
``$NMPC_GCS_CACHE`` (default ``~/.cache/nmpc-gcs``) under a name derived from a caller-given key
(a hash of everything that determines the problem structure), so a second process with the
same problem loads the library in milliseconds instead of compiling it again. When no compiler
is found or compilation fails, the caller gets ``None`` and should use the uncompiled function
(a warning goes to the ``controller.nmpc`` logger).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

log = logging.getLogger("controller.nmpc")

#: Flags for gcc: -O2 is the sweet spot (O3 compiles much longer for the same speed here).
CFLAGS = ("-O2", "-fPIC", "-shared")
#: Compile timeout (s): a generated problem that takes longer is a bug, not a feature.
COMPILE_TIMEOUT_S = 300.0


def cache_dir() -> Path:
    """Directory holding the compiled artefacts ($NMPC_GCS_CACHE or ~/.cache/nmpc-gcs)."""
    env = os.environ.get("NMPC_GCS_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nmpc-gcs"


def structure_key(*parts: object) -> str:
    """A short stable hash of ``repr`` of the parts (the problem-structure description)."""
    digest = hashlib.sha256(repr(parts).encode()).hexdigest()
    return digest[:16]


#: Flags for size-specialised hand-written kernels: vectorised for this machine's CPU.
NATIVE_CFLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fPIC", "-shared")


def cpu_id() -> str:
    """What ``-march=native`` code depends on: the machine type and the CPU's model name and
    feature flags (from /proc/cpuinfo where it exists), so a cache shared between machines
    never loads code built for another CPU."""
    parts = [platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key = line.split(":", 1)[0].strip()
                if key in ("model name", "flags", "Features", "CPU part") and line not in parts:
                    parts.append(line.strip())
                if line.strip() == "":
                    break  # the first processor describes them all
    except OSError:
        pass
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def find_compiler() -> str | None:
    """Path of gcc or cc, or None."""
    return shutil.which("gcc") or shutil.which("cc")


def library_path(name: str, key: str) -> Path:
    """Where the compiled library for (name, key) lives."""
    return cache_dir() / f"{name}_{key}.so"


def build_library(
    name: str,
    key: str,
    fns: Sequence[ca.Function] = (),
    extra_sources: dict[str, str] | None = None,
    include_dirs: Sequence[str] = (),
    lib_dirs: Sequence[str] = (),
    libs: Sequence[str] = (),
    ldflags: Sequence[str] = (),
    rebuild: bool = False,
    cflags: Sequence[str] = CFLAGS,
) -> Path | None:
    """Path of the shared library ``name``/``key`` in the cache, building it if needed from the
    C code CasADi generates for ``fns`` (file ``<name>_casadi.c``) plus ``extra_sources``
    (file name -> C text; they may ``#include "<name>_casadi.c"``). None if it cannot be built.
    ``rebuild`` compiles again even if the file exists (e.g. it failed to load). ``cflags``
    replaces the default compiler flags (they must include ``-fPIC -shared``; a caller using
    ``-march=native`` must put ``cpu_id()`` into its key).

    ``key`` must change whenever anything that goes into the library changes."""
    lib = library_path(name, key)
    if lib.exists() and not rebuild:
        return lib
    compiler = find_compiler()
    if compiler is None:
        log.warning("no C compiler (gcc/cc) found: %s is not compiled", name)
        return None
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
            sources: list[str] = []
            if fns:
                c_file = f"{name}_casadi.c"
                gen = ca.CodeGenerator(c_file, {"with_header": False, "casadi_real": "double"})
                for f in fns:
                    gen.add(f)
                gen.generate(tmp + os.sep)
            for fname, text in (extra_sources or {}).items():
                (Path(tmp) / fname).write_text(text)
                sources.append(str(Path(tmp) / fname))
            if not extra_sources:
                sources.append(str(Path(tmp) / f"{name}_casadi.c"))
            tmp_lib = Path(tmp) / f"{name}.so"
            cmd = [compiler, *cflags, *sources, "-o", str(tmp_lib)]
            cmd += [f"-I{d}" for d in (tmp, *include_dirs)]
            # DT_RPATH (not RUNPATH): searched before LD_LIBRARY_PATH, so the linked copy wins
            cmd += [f"-L{d}" for d in lib_dirs] + ["-Wl,--disable-new-dtags"]
            cmd += [f"-Wl,-rpath,{d}" for d in lib_dirs]
            cmd += [f"-l{x}" for x in libs] + list(ldflags) + ["-lm"]
            log.info("compiling %s (%s) into %s", name, key, lib)
            subprocess.run(cmd, check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
            os.replace(tmp_lib, lib)  # atomic: concurrent processes never see half a file
        return lib
    except (OSError, subprocess.SubprocessError) as exc:
        detail = getattr(exc, "stderr", b"") or b""
        log.warning("compiling %s failed (%s %s)", name, exc, detail.decode(errors="replace")[:800])
        return None


def casadi_hpipm_files() -> tuple[Path, Path] | None:
    """(libhpipm, libblasfeo) files inside the CasADi wheel (resolved absolute paths; BLASFEO
    under its soname ``libblasfeo.so.0``, the name libhpipm asks for), or None."""
    paths = casadi_hpipm_paths()
    if paths is None:
        return None
    root = Path(paths[1])
    hpipm, blasfeo = root / "libhpipm.so", root / "libblasfeo.so.0"
    if not blasfeo.exists():
        blasfeo = root / "libblasfeo.so"
    if not blasfeo.exists():
        return None
    return hpipm.resolve(), blasfeo.resolve()


def preload_by_path(paths: Sequence[Path]) -> list[ctypes.CDLL]:
    """dlopen each file by its absolute path, in order, with RTLD_GLOBAL, so that a later
    library asking for the same soname binds to these copies and never searches
    LD_LIBRARY_PATH (the dynamic loader matches already-loaded objects by soname first).
    OSError if one cannot be loaded."""
    return [ctypes.CDLL(str(Path(p).resolve()), mode=ctypes.RTLD_GLOBAL) for p in paths]


def casadi_hpipm_paths() -> tuple[str, str] | None:
    """(include dir, library dir) of the HPIPM/BLASFEO copies shipped inside the CasADi wheel,
    or None if this CasADi build does not ship them."""
    root = Path(ca.__file__).resolve().parent
    if (root / "include" / "hpipm_d_ocp_qp_ipm.h").exists() and (root / "libhpipm.so").exists():
        return str(root / "include"), str(root)
    return None


def load_library(path: Path) -> ctypes.CDLL:
    """Load a compiled library from the cache with ctypes (OSError if it cannot be loaded)."""
    return ctypes.CDLL(str(path))


def compiled(fns: Sequence[ca.Function], key: str, name: str) -> list[ca.Function] | None:
    """The CasADi functions ``fns`` compiled into one shared library and loaded back with
    ``casadi.external``; None if that is not possible (the caller keeps the uncompiled ones)."""
    for rebuild in (False, True):
        lib = build_library(name, key, fns, rebuild=rebuild)
        if lib is None:
            log.warning("using the uncompiled CasADi functions for %s", name)
            return None
        try:
            return [ca.external(f.name(), str(lib)) for f in fns]
        except RuntimeError as exc:  # corrupt or incompatible file: rebuild it once
            log.warning("library %s could not be loaded (%s)", lib, exc)
    log.warning("using the uncompiled CasADi functions for %s", name)
    return None
