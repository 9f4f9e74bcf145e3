"""The model's generated scalar code (ident.ekf's fused forces, linearisation and RK4 steps),
compiled with numba: the compiled path of the EKF and of the analysis's re-simulations.

ident.ekf generates Python source for one structure and its constants from sim.mmg's term table
(``linearise_source``, ``rk4_source``, ``rk4_stages_source``), with the coefficients as an
argument.  Here the same source, with three mechanical changes numba needs (the coefficient
array indexed instead of unpacked, tuples returned instead of lists, ``sgn`` as comparisons as
in ident.ekf's scalar code), is written once to a module file in a cache directory named by the
hash of its text, imported and compiled with ``numba.njit(cache=True)``: numba's cache is keyed by
that file, so a structure and constants are compiled once per machine (a few seconds) and
loaded in milliseconds afterwards.  The arithmetic is the Python code's, line for line (tests:
tests/test_ident_sensitivity.py and tests/test_ident_ekf_kernel.py compare the two paths).

``functions(model)`` returns {"lin4", "lin6", "step", "stages"} or None where numba is not
installed or the cache directory cannot be written (callers then run the Python code).
Cache directory: $ACV_IDENT_CACHE, else $XDG_CACHE_HOME/acv-ident, else ~/.cache/acv-ident,
else a directory in the system's temporary directory.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import tempfile
from pathlib import Path

_LOADED: dict = {}
_BY_MODEL: dict = {}
_HEADER = "from math import cos, sin, atan2, exp, log, sqrt\nimport numba\n"


def available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _unpack_to_index(src: str) -> str:
    """``    th0, th1, ..., = th`` -> one ``thk = th[k]`` per coefficient (numba does not unpack arrays)."""
    def repl(m):
        names = [n.strip() for n in m.group(1).split(",") if n.strip()]
        return "\n".join(f"    {n} = th[{n[2:]}]" for n in names)
    return re.sub(r"^    ((?:th\d+, )+)= th$", repl, src, flags=re.M)


def numba_source(model) -> str:
    """The module text: ident.ekf's generated functions for ``model``'s structure and constants,
    changed for numba (see the module docstring), each wrapped in ``numba.njit(cache=True)``."""
    from .ekf import _scalar_sgn, linearise_source, rk4_source, rk4_stages_source
    parts = [_HEADER]
    for name, src, fn in (("lin4", linearise_source(model, 4), "lin"), ("lin6", linearise_source(model, 6), "lin"),
                          ("step", rk4_source(model), "step"), ("stages", rk4_stages_source(model), "stages")):
        s = _unpack_to_index(_scalar_sgn(src)).replace(f"def {fn}(", f"def {name}(", 1)
        s = s.replace("return [u0_", "return (u0_").replace("y0_ + h6*(a5 + 2.0*(b5 + g5) + d5)]",
                                                            "y0_ + h6*(a5 + 2.0*(b5 + g5) + d5))")
        s = s.replace("return ([u0_", "return ((u0_")
        parts.append(s + f"\n{name} = numba.njit(cache=True, nogil=True)({name})\n")
    return "\n".join(parts)


def _cache_dir() -> Path | None:
    env = os.environ.get("ACV_IDENT_CACHE")
    base = [Path(env)] if env else []
    xdg = os.environ.get("XDG_CACHE_HOME")
    base += [Path(xdg) / "acv-ident"] if xdg else []
    base += [Path.home() / ".cache" / "acv-ident", Path(tempfile.gettempdir()) / f"acv-ident-{os.getuid()}"]
    for d in base:
        try:
            d.mkdir(parents=True, exist_ok=True)
            probe = d / ".probe"
            probe.write_text("")
            probe.unlink()
            return d
        except OSError:
            continue
    return None


def functions(model):
    """The compiled {"lin4", "lin6", "step", "stages"} for ``model``'s structure and constants
    (None: numba missing or no writable cache directory)."""
    if not available():
        return None
    mkey = (model.structure, repr(model.constants))      # the generated code depends on these only
    if mkey in _BY_MODEL:
        return _BY_MODEL[mkey]
    src = numba_source(model)
    key = hashlib.sha256(src.encode()).hexdigest()[:20]
    if key in _LOADED:
        _BY_MODEL[mkey] = _LOADED[key]
        return _LOADED[key]
    d = _cache_dir()
    if d is None:
        return None
    path = d / f"acv_model_{key}.py"
    if not path.exists() or path.read_text() != src:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(src)
        os.replace(tmp, path)
    modname = f"_acv_model_{key}"
    spec = importlib.util.spec_from_file_location(modname, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[modname] = mod
    spec.loader.exec_module(mod)
    out = {k: getattr(mod, k) for k in ("lin4", "lin6", "step", "stages")}
    _LOADED[key] = _BY_MODEL[mkey] = out
    return out
