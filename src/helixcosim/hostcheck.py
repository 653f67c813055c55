"""Check a Linux machine for what a non-Python FMI host needs to run the project's FMUs.

The FMUs are built with pythonfmu: their binary embeds CPython but is not linked against
libpython.  Inside a Python host (fmpy, libcosimpy) it reuses the host's interpreter; a
non-Python host (cosim CLI, OMSimulator, a C++ program) must preload the Python library, and
the embedded interpreter then finds its prefix (standard library, site-packages) from the
``python3`` first on PATH, or from PYTHONHOME / PYTHONPATH (the FMI 3 variants, built with
pythonfmu3, ignore PATH: their packages must come from PYTHONPATH).  That interpreter must be able to
import the FMUs' run-time dependencies (numpy, scipy); pythonfmu, the physics and the plant's
compiled kernels are bundled in each FMU.

Each built FMU records the Python its scripts need (``resources/helixcosim_build.json``:
``python``, the minor version it was built with, and ``requires_python``, see
:func:`helixcosim.cosim.build.python_record`).  The check compares the host's Python with that record
for each FMU it is given (``--fmu``; default: the FMUs in :func:`helixcosim.cosim.build.default_fmu_dir`),
and refuses an FMU that bundles a library tagged for another interpreter (built before the plant's
kernels were bundled untagged: that Python alone loads it).

Usage::

    python -m helixcosim.hostcheck [--python PATH] [--fmu FMU ...] [--json]

Exit status: 0 when everything needed is there, 1 when something is missing (each problem is
printed with what to do), 2 when no ``python3`` interpreter can be found or run.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

__all__ = ["REQUIRED", "REQUIRED_FMI3", "BUNDLED", "OPTIONAL", "probe", "find_libpython", "check",
           "check_fmu_python", "default_fmus", "version_allowed", "main"]

#: importable by the embedded interpreter, or the FMUs cannot run
REQUIRED = ("numpy", "scipy")
#: what the FMI 3 variants need from the Python they run in (they bundle pythonfmu and pythonfmu3)
REQUIRED_FMI3 = ("numpy", "scipy")
#: reported but not needed: every FMU bundles its copy (an installed one is never imported)
BUNDLED = ("pythonfmu",)
#: reported but not needed: the FMUs bundle their physics packages (and the plant's compiled
#: kernels) and never import the installed ones
OPTIONAL = ("helixcosim",)

_PROBE = r"""
import json, os, sys, sysconfig, importlib
mods = {}
for name in sys.argv[1:]:
    try:
        m = importlib.import_module(name)
        mods[name] = {"ok": True, "version": str(getattr(m, "__version__", "")),
                      "file": str(getattr(m, "__file__", "") or "")}
    except Exception as exc:
        mods[name] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
cv = sysconfig.get_config_var
import importlib.machinery
print(json.dumps({
    "executable": sys.executable, "version": sys.version.split()[0],
    "minor": "%d.%d" % sys.version_info[:2], "EXT_SUFFIXES": importlib.machinery.EXTENSION_SUFFIXES,
    "prefix": sys.prefix, "base_prefix": sys.base_prefix, "exec_prefix": sys.exec_prefix,
    "purelib": sysconfig.get_paths()["purelib"],
    "LIBDIR": cv("LIBDIR"), "LDLIBRARY": cv("LDLIBRARY"), "INSTSONAME": cv("INSTSONAME"),
    "MULTIARCH": cv("MULTIARCH"), "LIBPL": cv("LIBPL"), "Py_ENABLE_SHARED": cv("Py_ENABLE_SHARED"),
    "VERSION": cv("VERSION"), "modules": mods}))
"""


def probe(python: str, modules=REQUIRED + BUNDLED + OPTIONAL, timeout: float = 120.0) -> dict:
    """Ask the interpreter ``python`` for its paths, build configuration and which of
    ``modules`` it can import (run in a child process, with this process's environment)."""
    proc = subprocess.run([python, "-c", _PROBE, *modules], capture_output=True, text=True,
                          timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{python} failed (exit {proc.returncode}): "
                           f"{(proc.stderr or proc.stdout).strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _is_elf_shared(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"\x7fELF"
    except OSError:
        return False


def find_libpython(info: dict) -> tuple[Path | None, list[str]]:
    """The shared Python library of the probed interpreter and the paths tried.

    Tries ``LIBDIR/INSTSONAME`` (the soname, e.g. ``libpython3.11.so.1.0``), then
    ``LIBDIR/LDLIBRARY``, the same under ``LIBDIR/MULTIARCH`` and ``LIBPL``, and the usual
    system folders."""
    names = [n for n in (info.get("INSTSONAME"), info.get("LDLIBRARY")) if n and ".so" in n]
    if info.get("VERSION"):
        names += [f"libpython{info['VERSION']}.so.1.0", f"libpython{info['VERSION']}.so"]
    dirs = [info.get("LIBDIR")]
    if info.get("LIBDIR") and info.get("MULTIARCH"):
        dirs.append(os.path.join(info["LIBDIR"], info["MULTIARCH"]))
    dirs += [info.get("LIBPL"), os.path.join(info.get("base_prefix") or "/", "lib"),
             "/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib"]
    tried: list[str] = []
    for d in dirs:
        if not d:
            continue
        for n in dict.fromkeys(names):
            p = Path(d) / n
            if str(p) in tried:
                continue
            tried.append(str(p))
            if p.is_file() and _is_elf_shared(p):
                return p, tried
    return None, tried


def _base_interpreter(info: dict) -> str | None:
    """The interpreter of the base prefix (what an embedded Python without a venv runs as)."""
    ver = str(info.get("VERSION") or "3")
    for name in (f"python{ver}", "python3"):
        p = Path(info["base_prefix"]) / "bin" / name
        if p.is_file() and os.access(p, os.X_OK):
            return str(p)
    return None


_CLAUSE = re.compile(r"^\s*(>=|<=|==|!=|>|<|~=)\s*(\d+)(?:\.(\d+))?(?:\.\*)?\s*$")


def version_allowed(minor: str, requires: str) -> bool:
    """Whether the Python minor version ``minor`` ("3.12") satisfies ``requires`` (a
    Requires-Python such as ">=3.10" or ">=3.10,<3.14"; an empty one allows every version)."""
    have = tuple(int(p) for p in minor.split(".")[:2])
    for clause in filter(None, (c.strip() for c in requires.split(","))):
        m = _CLAUSE.match(clause)
        if m is None:
            raise ValueError(f"requires_python clause {clause!r} (in {requires!r}) is not of the form "
                             "'>=3.10'")
        op, want = m.group(1), (int(m.group(2)), int(m.group(3) or 0))
        ok = {">=": have >= want, "<=": have <= want, ">": have > want, "<": have < want,
              "==": have == want, "!=": have != want, "~=": have >= want}[op]
        if not ok:
            return False
    return True


#: a file name carrying a CPython interpreter tag (an extension module only that version loads)
_TAGGED = re.compile(r"\.(cpython-\d+[^./]*|cp3\d+[^./]*)\.(so|pyd|dylib)$")


def default_fmus() -> list[Path]:
    """The built FMUs in :func:`helixcosim.cosim.build.default_fmu_dir` (FMI 2 and FMI 3), if any."""
    from helixcosim.cosim.build import FMUS, default_fmu_dir
    folder = default_fmu_dir()
    paths = [s.fmu_path(folder, fmi) for s in FMUS.values() for fmi in (2, 3)]
    return [p for p in paths if p.is_file()]


def check_fmu_python(fmu: Path, info: dict) -> tuple[list[str], list[str]]:
    """Whether the FMU at ``fmu`` runs in the probed Python ``info`` (see :func:`probe`): the
    Python it records (``resources/helixcosim_build.json``) against the host's minor version, and
    no bundled library tagged for another interpreter.  Returns (report lines, problems)."""
    from helixcosim.cosim.build import fmu_record
    fmu = Path(fmu)
    host, suffixes = info["minor"], set(info.get("EXT_SUFFIXES") or ())
    record = fmu_record(fmu)
    if record is None:
        return [], [f"{fmu}: not an FMU built by helixcosim build (no resources/helixcosim_build.json)"]
    problems: list[str] = []
    with zipfile.ZipFile(fmu) as z:
        tagged = [(n, m.group(0)) for n in z.namelist() if n.startswith("resources/")
                  for m in [_TAGGED.search(n)] if m]
    for name, tag in tagged:
        if tag not in suffixes:
            problems.append(f"{fmu.name} bundles {name}, which only the Python it was built for loads "
                            f"(the host's is {host}): rebuild it with helixcosim build --force, whose "
                            "kernel library carries no interpreter tag")
    built, requires = record.get("python"), record.get("requires_python") or ""
    if built is None:
        problems.append(f"{fmu.name} records no Python version (built by an older helixcosim): rebuild "
                        "it with helixcosim build --force")
        return [], problems
    try:
        allowed = version_allowed(host, requires)
    except ValueError as exc:
        return [], problems + [f"{fmu.name}: {exc}"]
    if not allowed:
        problems.append(f"{fmu.name} needs Python {requires}; the host's Python is {host}: use an "
                        f"interpreter in {requires} (with numpy and scipy) for the host")
    elif not problems:
        how = "the same minor version" if built == host else \
            f"built with {built}; nothing it bundles is tied to the minor version"
        return [f"{fmu.name}: Python {requires or 'any'} ({how})"], problems
    return [], problems


def check(python: str | None = None, fmus: list[Path] | None = None) -> tuple[int, dict, list[str], list[str]]:
    """Run every check, for the FMUs ``fmus`` (default :func:`default_fmus`); returns (exit code,
    facts, report lines, problems)."""
    env = os.environ
    which = python or shutil.which("python3")
    facts: dict = {"python3_on_path": shutil.which("python3"), "python": which,
                   "PYTHONHOME": env.get("PYTHONHOME"), "PYTHONPATH": env.get("PYTHONPATH"),
                   "LD_PRELOAD": env.get("LD_PRELOAD")}
    lines: list[str] = []
    problems: list[str] = []
    if not which:
        problems.append("no python3 on PATH: the embedded interpreter finds its prefix from the python3 "
                        "first on PATH; put the interpreter that has the FMUs' dependencies first on "
                        "PATH (or set PYTHONHOME/PYTHONPATH)")
        return 2, facts, lines, problems
    try:
        info = probe(which)
    except (OSError, RuntimeError, subprocess.TimeoutExpired, ValueError) as exc:
        problems.append(f"cannot run {which}: {exc}")
        return 2, facts, lines, problems
    facts.update({k: info[k] for k in ("executable", "version", "minor", "prefix", "base_prefix", "purelib",
                                       "LIBDIR", "LDLIBRARY", "INSTSONAME", "Py_ENABLE_SHARED")})
    lines.append(f"python3:        {which}")
    if os.path.realpath(which) != os.path.realpath(info["executable"]):
        lines.append(f"                (a wrapper or shim; the interpreter is {info['executable']})")
    lines.append(f"version:        {info['version']}")
    lines.append(f"prefix:         {info['prefix']}"
                 + ("" if info["prefix"] == info["base_prefix"] else f" (venv of {info['base_prefix']})"))
    lib = _check_libpython(info, env, facts, lines, problems)
    _check_modules(info, REQUIRED + BUNDLED, lines, problems)
    _check_fmus(fmus, info, facts, lines, problems)
    _check_modules(info, OPTIONAL, lines, problems)
    _check_fmi3(info, lib, env, facts, lines, problems)
    _environment_lines(which, info, env, lines)
    return (1 if problems else 0), facts, lines, problems


def _check_libpython(info: dict, env, facts: dict, lines: list[str], problems: list[str]) -> Path | None:
    """The shared libpython a non-Python host must preload (a problem when there is none)."""
    lib, tried = find_libpython(info)
    facts["libpython"] = str(lib) if lib else None
    if lib is None:
        static = not info.get("Py_ENABLE_SHARED")
        problems.append(
            f"no shared libpython{info.get('VERSION', '3')}.so for {info['executable']} "
            f"(tried {', '.join(tried)})"
            + ("; this Python is built without --enable-shared (static libpython): a non-Python host "
               "cannot load it; use a Python built with a shared library (distribution python3, "
               "pyenv with PYTHON_CONFIGURE_OPTS=--enable-shared, conda)" if static else ""))
    else:
        lines.append(f"libpython:      {lib}")
        lines.append(f"preload with:   export LD_PRELOAD={lib}")
        pre = env.get("LD_PRELOAD")
        if pre and str(lib) not in pre.split() and not any(
                os.path.realpath(p) == os.path.realpath(lib) for p in pre.replace(":", " ").split()):
            lines.append(f"note:           LD_PRELOAD is set to {pre!r}, which does not include {lib}")
    return lib


def _check_modules(info: dict, names, lines: list[str], problems: list[str]) -> None:
    """One line per module of ``names`` (:data:`REQUIRED`, :data:`BUNDLED` or :data:`OPTIONAL`):
    a required one that the interpreter cannot import is a problem, the others are only said."""
    for name in names:
        m = info["modules"][name]
        if name in REQUIRED:
            if m["ok"]:
                lines.append(f"{name + ':':<16}{m['version'] or 'ok'}")
            else:
                problems.append(f"{name} is not importable by {info['executable']} ({m['error']}); "
                                f"install it there: {info['executable']} -m pip install {name}")
        elif name in BUNDLED:
            lines.append(f"{name + ':':<16}{'installed' if m['ok'] else 'not installed'} (not needed: "
                         "every FMU bundles it)")
        elif m["ok"]:
            lines.append(f"{name + ':':<16}installed ({m['file']})")
        else:
            lines.append(f"{name + ':':<16}not installed (not needed: the FMUs bundle their physics)")


def _check_fmus(fmus: list[Path] | None, info: dict, facts: dict, lines: list[str], problems: list[str]) -> None:
    """The FMUs' Python against the interpreter's (default: those of the default folder)."""
    given = fmus is not None
    fmus = default_fmus() if fmus is None else [Path(f) for f in fmus]
    facts["fmus"] = [str(f) for f in fmus]
    if not fmus:
        lines.append("FMUs:           none given or built yet (helixcosim build; or --fmu PATH)")
    for fmu in fmus:
        more, wrong = check_fmu_python(fmu, info)
        lines += more
        # an FMU of the default folder built by an older helixcosim is rebuilt before any run of
        # this one: a note; one named with --fmu is what the host will load: a problem
        lines += [] if given else [f"note:           {w}" for w in wrong if "records no Python" in w]
        problems += [w for w in wrong if given or "records no Python" not in w]


def _check_fmi3(info: dict, lib: Path | None, env, facts: dict, lines: list[str], problems: list[str]) -> None:
    """FMI 3 variants: pythonfmu3's wrapper names its program "./PythonFMU", so the embedded
    interpreter takes the prefix compiled into libpython (the base interpreter's), never the
    venv on PATH: its packages must come from PYTHONPATH."""
    base_python = _base_interpreter(info)
    facts["fmi3_python"] = base_python
    recipe = f"export PYTHONPATH={info['purelib']}"
    facts["fmi3_recipe"] = recipe
    if base_python is None:
        problems.append(f"FMI 3 FMUs: cannot find the base interpreter of {info['executable']} under "
                        f"{info['base_prefix']}/bin to check what pythonfmu3's embedded Python imports")
        return
    try:
        fmi3 = probe(base_python, modules=REQUIRED_FMI3)
    except (OSError, RuntimeError, subprocess.TimeoutExpired, ValueError) as exc:
        fmi3 = {"modules": {n: {"ok": False, "error": str(exc)} for n in REQUIRED_FMI3}}
    missing3 = [n for n in REQUIRED_FMI3 if not fmi3["modules"][n]["ok"]]
    facts["fmi3_missing"] = missing3
    if missing3:
        problems.append(f"FMI 3 FMUs (pythonfmu3 ignores the venv on PATH and runs {base_python}'s "
                        f"prefix): {', '.join(missing3)} not importable there with the current "
                        f"PYTHONPATH; set it: {recipe}")
        lines.append(f"FMI 3:          {', '.join(missing3)} missing; {recipe}")
    else:
        lines.append(f"FMI 3:          ok (pythonfmu3 uses {base_python}'s prefix; "
                     f"{'PYTHONPATH supplies the packages' if env.get('PYTHONPATH') else 'its own site-packages have the packages'})")
    lines.append(f"both FMI versions: export LD_PRELOAD={lib}; {recipe}" if lib else
                 f"both FMI versions: {recipe}")


def _environment_lines(which: str, info: dict, env, lines: list[str]) -> None:
    """PYTHONHOME and PYTHONPATH as set, and what to set when the host may not find the
    standard library."""
    home, path = env.get("PYTHONHOME"), env.get("PYTHONPATH")
    lines.append(f"PYTHONHOME:     {home if home is not None else '(not set)'}")
    lines.append(f"PYTHONPATH:     {path if path is not None else '(not set)'}")
    if home is not None and os.path.realpath(home) not in (os.path.realpath(info["prefix"]),
                                                           os.path.realpath(info["base_prefix"])):
        lines.append(f"warning:        PYTHONHOME={home} is neither this interpreter's prefix nor its "
                     "base prefix; the embedded Python will use that one instead")
    if os.path.realpath(which) != os.path.realpath(info["executable"]) and home is None:
        lines.append("if the host cannot find the standard library, also set:")
        lines.append(f"                export PYTHONHOME={info['base_prefix']}")
        if info["prefix"] != info["base_prefix"]:
            lines.append(f"                export PYTHONPATH={info['purelib']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helixcosim.hostcheck", description=__doc__.split("\n\n")[0])
    ap.add_argument("--python", help="interpreter to check (default: the python3 first on PATH, which is "
                                     "the one the embedded interpreter uses)")
    ap.add_argument("--fmu", action="append", metavar="FMU",
                    help="an FMU to check against the interpreter's version (repeatable; default: the "
                         "FMUs helixcosim build made in its default folder)")
    ap.add_argument("--json", action="store_true", help="print the facts as JSON")
    args = ap.parse_args(argv)
    for f in args.fmu or ():
        if not Path(f).is_file():
            ap.error(f"--fmu {f}: no such file")
    if not sys.platform.startswith("linux"):
        print(f"hostcheck: this check is for Linux (this is {sys.platform})", file=sys.stderr)
    code, facts, lines, problems = check(args.python, args.fmu)
    if args.json:
        print(json.dumps({**facts, "ok": code == 0, "problems": problems}, indent=2))
    else:
        print("\n".join(lines))
        if problems:
            print("\nMISSING:", file=sys.stderr)
            for p in problems:
                print(f"  - {p}", file=sys.stderr)
        else:
            print("\nOK: a non-Python FMI host can run these FMUs (FMI 2 and FMI 3) with the lines above.")
    return code


if __name__ == "__main__":
    sys.exit(main())
