"""Find a libLLVM that Dr.Jit 1.5 can use (major version >= 16).

Dr.Jit, left alone, globs the system library folders for ``libLLVM*.so.*`` and
takes the last name in sort order; on Debian that can be libLLVM 14 or 15, which
crash its LLVM backend ("Cannot select: fminimum"). This module picks the newest
usable file explicitly. It imports nothing from Mitsuba or Dr.Jit so that the
set-up script can call it before either is installed.
"""
import glob
import os
import re

MIN_LLVM_MAJOR = 16
LIBRARY_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib64",
                "/usr/lib", "/usr/local/lib", "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib")
INSTALL_HINT = "apt-get update && apt-get install -y libllvm19   (as root, on Debian/Ubuntu)"


def llvm_major_version(path):
    """The major version encoded in a libLLVM file name (``libLLVM-19.so``,
    ``libLLVM.so.19.1``, ``libLLVM-17.dylib``), or None."""
    name = os.path.basename(os.path.realpath(path))
    match = (re.match(r"libLLVM[-.](?:so\.)?(\d+)", name)
             or re.match(r"libLLVM-(\d+)", os.path.basename(path)))
    return int(match.group(1)) if match else None


def search_dirs():
    """The folders searched: ``NLVRL_LLVM_DIRS`` (colon-separated) replaces the defaults,
    e.g. to check the set-up's behaviour on a machine without a usable LLVM."""
    override = os.environ.get("NLVRL_LLVM_DIRS")
    return tuple(d for d in override.split(":") if d) if override is not None else LIBRARY_DIRS


def find_libllvm(dirs=None):
    """Path of the newest libLLVM with major version >= 16 in ``dirs`` (default
    :func:`search_dirs`), or None."""
    dirs = search_dirs() if dirs is None else dirs
    best = None
    for folder in dirs:
        for path in glob.glob(os.path.join(folder, "libLLVM*.so*")) + glob.glob(os.path.join(folder, "libLLVM*.dylib")):
            major = llvm_major_version(path)
            if major is None or major < MIN_LLVM_MAJOR or not os.path.isfile(path):
                continue
            if best is None or major > best[0]:
                best = (major, os.path.realpath(path))
    return best[1] if best else None


def ensure_llvm_path():
    """Pin ``DRJIT_LIBLLVM_PATH`` to a usable libLLVM unless the user set it.

    Returns the path in force. Raises ImportError with the fix when none is
    usable: the variable names a missing file or an old version, or no file is
    found at all.
    """
    chosen = os.environ.get("DRJIT_LIBLLVM_PATH")
    if chosen:
        if not os.path.isfile(chosen):
            raise ImportError(
                f"nlvrl: DRJIT_LIBLLVM_PATH={chosen!r} is not a file. Point it at libLLVM "
                f">= {MIN_LLVM_MAJOR} (e.g. /usr/lib/x86_64-linux-gnu/libLLVM-19.so) or unset it. "
                f"To install one: {INSTALL_HINT}")
        major = llvm_major_version(chosen)
        if major is not None and major < MIN_LLVM_MAJOR:
            raise ImportError(
                f"nlvrl: DRJIT_LIBLLVM_PATH={chosen!r} is LLVM {major}; Dr.Jit 1.5 needs LLVM >= "
                f"{MIN_LLVM_MAJOR} (14 and 15 crash it). Install one: {INSTALL_HINT}")
        return chosen
    found = find_libllvm()
    if found is None:
        raise ImportError(
            f"nlvrl: no libLLVM >= {MIN_LLVM_MAJOR} found in {', '.join(search_dirs())}; Dr.Jit's LLVM "
            f"backend needs one. Install it: {INSTALL_HINT}, or set DRJIT_LIBLLVM_PATH to its file. "
            "(With NLVRL_VARIANT=cuda_ad_rgb on a GPU machine no LLVM is needed.)")
    os.environ["DRJIT_LIBLLVM_PATH"] = found
    return found
