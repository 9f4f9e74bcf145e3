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

``functions(model)`` returns {"lin4", "lin6", "step", "stages", "fly"} or None where numba is not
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

NAMES = ("lin4", "lin6", "step", "stages", "fly", "resimulate", "predict4", "predict6")
_LOADED: dict = {}
_BY_MODEL: dict = {}
_HEADER = "from math import cos, sin, atan2, exp, log, sqrt\nimport numba\nimport numpy as np\n"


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
    from .ekf import forces_source, param_deriv_source
    parts = [_HEADER]
    for name, src, fn in (("lin4", linearise_source(model, 4), "lin"), ("lin6", linearise_source(model, 6), "lin"),
                          ("step", rk4_source(model), "step"), ("stages", rk4_stages_source(model), "stages"),
                          ("fth", forces_source(model), "fth"), ("deriv6", param_deriv_source(model), "f")):
        s = _unpack_to_index(_scalar_sgn(src)).replace(f"def {fn}(", f"def {name}(", 1)
        s = s.replace("return [u0_", "return (u0_").replace("y0_ + h6*(a5 + 2.0*(b5 + g5) + d5)]",
                                                            "y0_ + h6*(a5 + 2.0*(b5 + g5) + d5))")
        s = s.replace("return ([u0_", "return ((u0_")
        parts.append(s + f"\n{name} = numba.njit(cache=True, nogil=True)({name})\n")
    parts.append(_FLY)
    kernel = Path(__file__).with_name("ekf_kernel.py").read_bytes()
    parts.append(f"# ident.ekf_kernel {hashlib.sha256(kernel).hexdigest()[:16]} (its functions are compiled in here)\n"
                 "from ident.ekf_kernel import predict as _kn_predict, transition as _kn_transition\n")
    parts += [_PREDICT.replace("NDV", str(nd)) for nd in (4, 6)]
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
    out = {k: getattr(mod, k) for k in NAMES}
    _LOADED[key] = _BY_MODEL[mkey] = out
    return out


# The EKF's prediction over one sample interval of one sub-step (ident.ekf.AugmentedEKF.run_trial):
# the same calls as its compiled path, made from compiled code: the linearisation at the start
# (f, A, phi), the top block row [F | G] of Phi (ident.ekf_kernel.transition, seed eq. 16), the
# RK4 step of the state and P(k+1|k) = Phi P Phi^T + Q (ident.ekf_kernel.predict, eq. 15)
_PREDICT = """
@numba.njit(cache=True, nogil=True)
def predictNDV(sa, ca, cm, cb, wa, wm, wb, th, hs, h2, Ftot, Atop, Fsub, Abuf, phibuf, WsM, free, P, Mbuf, qsh, qzh):
    f, A, phi = linNDV(sa[0], sa[1], sa[2], sa[3], ca, wa, th)
    for i in range(len(A)):
        Abuf[i] = A[i]
    for i in range(len(phi)):
        phibuf[i] = phi[i]
    _kn_transition(Ftot, Atop, Fsub, Abuf, phibuf, WsM, free, hs, h2, True)
    s = step((sa[0], sa[1], sa[2], sa[3], sa[4], sa[5]), ca, cm, cb, wa, wm, wb, th, hs, f)
    for i in range(6):
        sa[i] = s[i]
    _kn_predict(P, Ftot, Mbuf, qsh, qzh)
"""


# sim.integrate.simulate for the control laws of sim.manoeuvres (Hold, ZigZag, Schedule),
# compiled: the same loop (command, wind, rate-limited actuators, log, RK4 with the controls and
# the wind held), the model's derivative from ident.ekf's fused forces (coefficients an argument)
_FLY = """
@numba.njit(cache=True, nogil=True)
def _law(kind, lp, times, cmds, t, x, prev, out):
    if kind == 0:                      # Hold(rudder, pitch_p, pitch_s, bow, start_s)
        out[0] = lp[0] if t >= lp[4] else 0.0
        out[1] = lp[1]; out[2] = lp[2]; out[3] = lp[3]
    elif kind == 1:                    # ZigZag(rudder, switch, psi0, pitch, port_first, start_s)
        if t < lp[5]:
            out[0] = 0.0; out[1] = lp[3]; out[2] = lp[3]; out[3] = 0.0
            return
        w = (x[2] - lp[2] + 3.141592653589793) % 6.283185307179586 - 3.141592653589793
        if w == -3.141592653589793:
            w = 3.141592653589793
        if prev[0] != 0.0:
            side = 1.0 if prev[0] > 0.0 else -1.0
        else:
            side = -1.0 if lp[4] != 0.0 else 1.0
        if side > 0 and w >= lp[1]:
            side = -1.0
        elif side < 0 and w <= -lp[1]:
            side = 1.0
        out[0] = side * lp[0]; out[1] = lp[3]; out[2] = lp[3]; out[3] = 0.0
    else:                              # Schedule(times, commands): held between rows
        k = np.searchsorted(times, t + 1e-9, side="right") - 1
        if k < 0:
            k = 0
        for i in range(4):
            out[i] = cmds[k, i]


@numba.njit(cache=True, nogil=True)
def _rate(x, c, w, th, out):
    d = deriv6(x[3], x[4], x[5], x[2], (c[0], c[1], c[2], c[3]), w, th)   # (u', v', r', psi', x', y')
    out[0] = d[4]; out[1] = d[5]; out[2] = d[3]; out[3] = d[0]; out[4] = d[1]; out[5] = d[2]


@numba.njit(cache=True, nogil=True)
def fly(x0, kind, lp, times, cmds, u0, has_u0, lo, hi, rates, wind, dt, n, every, th):
    nlog = n // every + 1
    T = np.empty(nlog); X = np.empty((nlog, 6)); U = np.empty((nlog, 4)); C = np.empty((nlog, 4))
    Wl = np.empty((nlog, 2))
    x = x0.copy()
    cmd = np.zeros(4); act = np.empty(4); tmp = np.empty(4)
    _law(kind, lp, times, cmds, 0.0, x, np.zeros(4), tmp)
    for i in range(4):
        cmd[i] = min(hi[i], max(lo[i], tmp[i]))
        act[i] = min(hi[i], max(lo[i], u0[i])) if has_u0 else cmd[i]
    k1 = np.empty(6); k2 = np.empty(6); k3 = np.empty(6); k4 = np.empty(6); xs = np.empty(6)
    j = 0
    for k in range(n + 1):
        t = k * dt
        _law(kind, lp, times, cmds, t, x, cmd, tmp)
        for i in range(4):
            cmd[i] = min(hi[i], max(lo[i], tmp[i]))
        w = (wind[k, 0], wind[k, 1])
        for i in range(4):
            c = min(hi[i], max(lo[i], cmd[i]))
            step = rates[i] * dt
            act[i] = act[i] + max(-step, min(step, c - act[i]))
        if k % every == 0:
            T[j] = t
            for i in range(6):
                X[j, i] = x[i]
            for i in range(4):
                U[j, i] = act[i]; C[j, i] = cmd[i]
            Wl[j, 0] = w[0]; Wl[j, 1] = w[1]
            j += 1
        if k == n:
            break
        h = dt
        _rate(x, act, w, th, k1)
        for i in range(6):
            xs[i] = x[i] + 0.5 * h * k1[i]
        _rate(xs, act, w, th, k2)
        for i in range(6):
            xs[i] = x[i] + 0.5 * h * k2[i]
        _rate(xs, act, w, th, k3)
        for i in range(6):
            xs[i] = x[i] + h * k3[i]
        _rate(xs, act, w, th, k4)
        h6 = h / 6.0
        ok = True
        for i in range(6):
            x[i] = x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
            if not np.isfinite(x[i]):
                ok = False
        if not ok:
            return T[:j], X[:j], U[:j], C[:j], Wl[:j], k
    return T[:j], X[:j], U[:j], C[:j], Wl[:j], -1


@numba.njit(cache=True, nogil=True)
def resimulate(x0, C0, C1, C2, W, h, th, X, K1, K2, K3):
    # RK4 sub-steps with stages (ident.identifiability._nominal_stages): X (S + 1, 6) the state
    # at each sub-step start and the end, K1..K3 (S, 6) the first three stage derivatives;
    # order (u, v, r, psi, x, y)
    s = (x0[0], x0[1], x0[2], x0[3], x0[4], x0[5])
    for i in range(6):
        X[0, i] = s[i]
    for k in range(h.shape[0]):
        s, a, b, g = stages(s, (C0[k, 0], C0[k, 1], C0[k, 2], C0[k, 3]), (C1[k, 0], C1[k, 1], C1[k, 2], C1[k, 3]),
                            (C2[k, 0], C2[k, 1], C2[k, 2], C2[k, 3]), (W[k, 0], W[k, 1]), th, h[k])
        for i in range(6):
            X[k + 1, i] = s[i]
            K1[k, i] = a[i]
            K2[k, i] = b[i]
            K3[k, i] = g[i]
"""


def fly(model, x0, control, t_end, dt=0.02, wind=None, log_dt=None, actuators=None, u0=None, meta=None):
    """``sim.integrate.simulate`` with the compiled loop for the control laws of sim.manoeuvres
    (Hold, ZigZag, Schedule); None for any other law or where numba is missing (the caller then
    runs sim's own loop).  The same steps in the same order; the model's derivative from
    ident.ekf's fused forces, so the trajectory agrees with sim's to rounding (tests: 1e-9)."""
    import math

    import numpy as np

    from sim.integrate import DEFAULT_ACTUATORS, Trajectory
    from sim.manoeuvres import Hold, Schedule, ZigZag
    from sim.wind import CALM
    fns = functions(model)
    if fns is None:
        return None
    wind = CALM if wind is None else wind
    act = DEFAULT_ACTUATORS if actuators is None else actuators
    if isinstance(control, Hold):
        kind, lp = 0, [control.rudder, control.pitch_p, control.pitch_s, control.bow, control.start_s]
    elif isinstance(control, ZigZag):
        kind, lp = 1, [control.rudder, control.switch, control.psi0, control.pitch, float(control.port_first),
                       control.start_s]
    elif isinstance(control, Schedule):
        kind, lp = 2, [0.0]
    else:
        return None
    if not (dt > 0 and math.isfinite(dt)) or not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError("dt and t_end must be positive and finite")
    log_dt = dt if log_dt is None else log_dt
    every = max(1, int(round(log_dt / dt)))
    n = int(round(t_end / dt))
    times = np.asarray(control.times if kind == 2 else [0.0], dtype=float)
    cmds = np.asarray(control.commands if kind == 2 else [[0.0] * 4], dtype=float).reshape(-1, 4)
    lim = act.limits()
    if not wind.events and wind.gust_speed_mps == 0.0 and wind.gust_dir_deg == 0.0:
        W = np.tile(np.array(wind.at(0.0), dtype=float), (n + 1, 1))      # steady: at(t) is constant
    else:
        W = np.array([wind.at(k * dt) for k in range(n + 1)], dtype=float)
    T, X, U, C, Wl, bad = fns["fly"](np.asarray(x0, dtype=float), kind, np.asarray(lp, dtype=float), times, cmds,
                                     np.asarray(u0 if u0 is not None else [0.0] * 4, dtype=float), u0 is not None,
                                     np.array([a for a, _ in lim]), np.array([b for _, b in lim]),
                                     np.asarray(act.rates(), dtype=float), W, float(dt), n, every,
                                     np.ascontiguousarray(model.theta, dtype=float))
    if bad >= 0:
        raise FloatingPointError(f"simulation diverged at t={bad * dt:.2f} s")
    return Trajectory(T, X, U, C, Wl, dict(meta or {}, model=getattr(model, "name", "?"), dt=dt))


class Flight:
    """A model whose runs through sim.integrate.simulate use the compiled loop (``fly``): every
    other attribute is the model's (its deriv for the trim, its name, coefficients)."""

    def __init__(self, model):
        self.__dict__["_model"] = model

    def __getattr__(self, name):
        return getattr(self._model, name)

    def fly(self, *a, **k):
        return fly(self._model, *a, **k)


def warm(model=None) -> bool:
    """Compile (or load from the cache) the model code of ``model`` (default: sim's default
    model) with one call of each function; True if compiled code is available.
    ``python -m ident.compiled`` runs it (the Dockerfile does, so the image ships the cache)."""
    import numpy as np
    if model is None:
        from sim.modelfile import default_model
        model = default_model()
    fns = functions(model)
    if fns is None:
        return False
    th = np.ascontiguousarray(model.theta, dtype=float)
    c, w, s = (0.0, 0.5, 0.5, 0.0), (0.0, 0.0), (10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    f, _, _ = fns["lin4"](10.0, 0.0, 0.0, 0.0, c, w, th)
    fns["lin6"](10.0, 0.0, 0.0, 0.0, c, w, th)
    fns["step"](s, c, c, c, w, w, w, th, 0.1, f)
    fns["stages"](s, c, c, c, w, th, 0.1)
    from sim.manoeuvres import Hold, Schedule, ZigZag
    for law in (Hold(0.1, 0.5, 0.5), ZigZag(0.1, 0.1, 0.0, 0.5), Schedule((0.0,), ((0.1, 0.5, 0.5, 0.0),))):
        fly(model, (0.0, 0.0, 0.0, 10.0, 0.0, 0.0), law, 0.2)
    X, K = np.empty((2, 6)), np.empty((1, 6))
    C = np.zeros((1, 4))
    fns["resimulate"](np.zeros(6), C, C, C, np.zeros((1, 2)), np.full(1, 0.1), th, X, K, K.copy(), K.copy())
    for nd in (4, 6):
        n = nd + 1
        Ftot, Atop, Fsub, Mbuf = (np.zeros((nd, n)) for _ in range(4))
        fns[f"predict{nd}"](np.array(s), c, c, c, w, w, w, th, 0.1, 0.005, Ftot, Atop, Fsub, np.zeros(nd * nd),
                            np.zeros(len(th)), np.zeros((3, 1)), np.zeros(1, dtype=np.int64), np.eye(n), Mbuf,
                            np.zeros(nd), 0.0)
    return True


if __name__ == "__main__":
    print("ident.compiled:", f"model code compiled, in {_cache_dir()}" if warm()
          else "numba not installed (or no cache directory): the Python code runs")
