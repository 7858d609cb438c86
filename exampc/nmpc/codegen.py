"""CasADi functions as compiled C: generated, built with the system C compiler, cached.

`compiled(*functions)` writes each function's C code (CasADi's code generator,
the code `Function.generate` writes), compiles it into a shared library (the
functions at once, a compiler process each) and loads it with `casadi.external`.
Libraries are cached on disk by a hash of the generated code, the compiler
command and CasADi's version, so a second start of the same problem compiles
nothing; a library is written under a temporary name and
renamed into place, so processes building the same problem at once never load a
half-written one. Where no compiler is found or compiling fails, the function
is returned as it is (interpreted by CasADi's virtual machine) with a warning.

Cache folder: EXAMPC_CODEGEN_DIR, else $XDG_CACHE_HOME/exampc/codegen (default
~/.cache/exampc/codegen). Compiler: CC (default gcc).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

# -O1: on the racing step function (a 165 x 165 Lagrangian Hessian, 1.6 MB of C) gcc
# takes a fraction of -O2's time and the library evaluates about as fast (see the README).
CFLAGS = ("-O1", "-fPIC", "-shared")


class CodegenWarning(UserWarning):
    """Compiled functions were asked for but the interpreted ones are used."""


def cache_dir() -> Path:
    """The folder of compiled libraries (created on first use)."""
    explicit = os.environ.get("EXAMPC_CODEGEN_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "exampc" / "codegen"


def compiled(*functions: ca.Function) -> list[ca.Function]:
    """`functions` evaluated by compiled C code, each built once per distinct function
    and machine; the ones not cached yet are compiled at once, one compiler process each.

    Returns a function itself, with a CodegenWarning, when no C compiler is found
    or it fails on the generated code.
    """
    compiler = shutil.which(os.environ.get("CC", "gcc"))
    if compiler is None:
        warnings.warn(
            "no C compiler (gcc, or $CC) found: the NMPC's functions stay interpreted, "
            "several times slower (apt-get install gcc)",
            CodegenWarning,
            stacklevel=2,
        )
        return list(functions)
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    out = list(functions)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as build:
        libraries, running = [], []
        for i, function in enumerate(functions):
            name = function.name()
            generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            generator.add(function)
            source = Path(generator.generate(f"{build}/"))
            digest = hashlib.sha256(source.read_bytes())
            digest.update(" ".join((compiler, *CFLAGS, ca.__version__)).encode())
            library = folder / f"{name}-{digest.hexdigest()[:20]}.so"
            libraries.append(library)
            if not library.exists():
                partial = Path(build) / library.name
                cmd = [compiler, *CFLAGS, str(source), "-o", str(partial), "-lm"]
                job = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
                running.append((i, job, partial))
        failed = set()
        for i, job, partial in running:
            _, err = job.communicate()
            if job.returncode != 0:
                failed.add(i)
                warnings.warn(
                    f"compiling {functions[i].name()} failed ({err.strip()[:400]}): it stays "
                    "interpreted",
                    CodegenWarning,
                    stacklevel=2,
                )
            else:
                os.replace(partial, libraries[i])  # atomic: a reader sees none or a whole one
    for i, (function, library) in enumerate(zip(functions, libraries, strict=True)):
        if i not in failed:
            out[i] = ca.external(function.name(), str(library))
    return out
