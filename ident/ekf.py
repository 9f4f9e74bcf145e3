"""Augmented-state extended Kalman filter for the MMG coefficients (seed eq. 10-16, 18).

Names follow the seed: Phi the discrete transition (eq. 16), K the gain, P the covariance,
R and Q the measurement and process noise covariances, C the measurement matrix (eq. 15).

Augmented state (eq. 10, 18): the dynamic part s = (u, v, r, psi) -- plus (x, y) when the
trial measures positions -- and the free coefficients, scaled to order one:

    theta_k = theta0_k + scale_k * z_k,        z' = 0 (+ optional random walk)

``scale_k`` is the prior standard deviation of coefficient k, so z starts at 0 with unit
covariance.  Equations of motion (seed eq. 17/18, sim.mmg):

    u' = (X + My v r)/Mx,  v' = (Y - Mx u r)/My,  r' = N/Jz,  psi' = r,
    x' = u cos psi - v sin psi,  y' = u sin psi + v cos psi,
    (X, Y, N) = W @ (theta * phi(s, c, w)) + F0(s, c, w).

Discretisation (consistent with the simulator, ``sim.integrate``): the state is propagated
by classical RK4 over each sample interval (split into sub-steps no longer than
``max_substep``), with the controls and the wind between two log samples either linearly
interpolated (default: the logged controls are the actual, rate-limited actuator positions,
which move linearly between samples) or held (zero-order hold).  The simulator itself holds
the controls over its own step dt and logs the value at the start of each step, so between
two log samples a rudder ramp is a staircase lagging the straight line by dt/2: when a log's
meta says it was simulated with step dt, the interpolated controls are delayed by dt/2
(``trial_delay``; without that, noise-free data generated at dt = 0.02 s and logged at 10 Hz
biases weakly informed coefficients by a few per cent).  The covariance uses the analytic Jacobian A = d f / d s and
B = d f / d z at the start of each sub-step (the fused linearisation below, from the model's
term table like its regressor_grad):

    d f_e / d z_j = W[e, k_j] * phi_kj * scale_j / (Mx, My, Jz)_e
    d f / d s     = (W theta) @ d phi / d s + Coriolis + d F0 / d s,

and the discrete transition of the augmented linearisation [[A, B], [0, 0]] to second order
(Phi = expm(A_aug h) ~ I + A_aug h + A_aug^2 h^2 / 2, the seed's eq. 3 truncated):

    Phi = [[F, G], [0, I]],  F = I + A h + A^2 h^2/2,  G = (I h + A h^2/2) B.

The coefficients have no dynamics, so only the top block row of Phi is not trivial and the
covariance prediction (eq. 15, P(k+1|k) = Phi P Phi^T + Q) is done block-wise:

    M = [F G] @ P            (= [F Pss + G Pzs, F Psz + G Pzz], nd x n)
    Pss' = M @ [F G]^T + Qss,   Psz' = M[:, nd:],   Pzz' = Pzz + Qzz.

The measurement picks channels of the state (C is a selection), so C P C^T and P C^T are
slices.  The update is the Joseph form (I - K C) P (I - K C)^T + K R K^T, expanded for a
selection C as P + K U^T + U K^T with U = K S / 2 - P C^T, which keeps P symmetric by
construction.  A channel with no sample at a time (a log from sensors at different rates, an
outlier left out: NaN in the trial data) drops out of that update: C and R keep the rows of the
channels measured there (ident.ekf_numpy.update / update_subset, and the same in ident.ekf_kernel.update); a sample
with none is a pure prediction.  Each channel's mean of y_a^2 / S_aa over its updates is kept
(``TrialRun.levels``: about 1 when model and noise fit; ident.api warns above 3 and names the
channels).  Divergence detection: a NaN in the state or covariance, the state leaving the physical range,
P not positive definite (Cholesky every ``check_every`` steps and at the end of every
trial), or the normalised innovation squared above ``nis_factor`` times its 99.9 % chi-square
quantile (for the number of channels in that update) for ``nis_steps`` steps in a row; each raises IdentificationError with the trial,
the time and the reason.

Implementation: the model's forces, the linearisation (f, A, phi) and the RK4 step are Python
generated from sim.mmg's own pieces (``sim.mmg.source_pieces``: the same factors and terms as
the model's regressor), fused so each term goes straight into its sum, with the coefficients
as an argument.  The filter is recursive, one sample at a time (``TrialFilter``: ``start``
with the first sample, ``step`` with each later one, ``finish``; ``AugmentedEKF.run_trial``
loops over a stored trial with it, ident.online over a live stream), and a step is

    predict   RK4 of the state over the interval's sub-steps; per sub-step ``transition``
              ([F | G], eq. 16); then ``predict`` (P = Phi P Phi^T + Q, eq. 15);
    update    ``update`` (K, x += K y, Joseph-form P, NIS, theta = theta0 + scale z, eq. 15, 18);
    record    the pass's bookkeeping: NIS history, divergence checks, state and coefficient
              history, the smoother's inputs.

With ``AugmentedEKF.linearise_at(theta_lin)`` (ident.api's passes after the first, between_passes
"relinearise") the model is evaluated at the fixed coefficients theta_lin = theta0 + scale z_lin
instead of the running estimate: RK4 and [F | G] at theta_lin, and the predicted state linear in z
about it, X(k|k-1) = RK4(X(k-1), theta_lin) + G (z - z_lin) (exact to first order: the forces are
linear in the coefficients).

``transition``, ``predict`` and ``update`` are three functions with one signature in two
modules: ident.ekf_numpy (numpy, line by line with the equations above) and ident.ekf_kernel
(compiled with numba, the same equations; FilterSettings.kernel), the default where numba is
installed (tests/test_ident_ekf_kernel.py: the two agree to 1e-9).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from sim.units import DEG

from .data import CHANNELS, STATE_INDEX, TrialData, initial_dynamic_state
from .errors import IdentificationError
from .options import DEFAULT_MEAS_STD, DEFAULT_STATE_Q, HOLDS, KERNELS, FilterSettings  # noqa: F401 (ident.ekf's names)

TWO_PI = 2.0 * math.pi
# chi-square 99.9 % quantiles by degrees of freedom (scipy.stats.chi2.ppf(0.999, d); a table, so
# that the filter does not import scipy.stats, about a second of start-up; tests check it)
CHI2_999 = (0.0, 10.827566170662733, 13.815510557964274, 16.26623619623813, 18.46682695290317,
            20.515005652432873, 22.457744484825323, 24.321886347856854, 26.12448155837614)


def chi2_999(d: int) -> float:
    """The 99.9 % quantile of the chi-square distribution with d degrees of freedom."""
    if d < len(CHI2_999):
        return CHI2_999[d]
    from scipy.stats import chi2
    return float(chi2.ppf(0.999, d))

STATE_LIMITS = {"u": 200.0, "v": 200.0, "r": 5.0}     # beyond these the filter has diverged
try:                            # actuator rates (1/s or rad/s) of the simulator, for "staircase"
    from sim.integrate import DEFAULT_ACTUATORS as _ACT
    RATES = tuple(float(r) for r in _ACT.rates())
except ImportError:             # pragma: no cover
    RATES = (12.0 * DEG, 0.5, 0.5, 1.0)


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    a = math.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


# ----------------------------------------------------------------------------------------
# The model with the coefficients as an argument (generated from the model's regressor)
# ----------------------------------------------------------------------------------------

def _weighted(W, e: int, exprs) -> str:
    """sum_k W[e, k] th_k expr_k over the terms with a weight and an expression ("0.0" if none);
    th_k is the local ``th{k}`` (see ``_unpack_theta``)."""
    parts = [("" if W[e, k] == 1.0 else f"{float(W[e, k])!r}*") + f"th{k}*({x})"
             for k, x in enumerate(exprs) if W[e, k] != 0.0 and x is not None]
    return " + ".join(parts) or "0.0"


def _unpack_theta(n: int) -> str:
    """One line unpacking the coefficient sequence th into locals th0, th1, ... (one unpack a
    call instead of a subscript per use)."""
    return "    " + ", ".join(f"th{k}" for k in range(n)) + ", = th\n"


def forces_source(model) -> str:
    """Source of ``fth(psi, u, v, r, c, w, th) -> (X, Y, N)``: the model's forces with the
    coefficients ``th`` (all of them, a sequence) as an argument, fused from sim.mmg's own
    pieces (sim.mmg.source_pieces: the same factors and terms as the model's regressor, with
    each term multiplied into its sum directly instead of through a regressor tuple)."""
    from sim.mmg import source_pieces
    pc = source_pieces(model.constants, model.terms)
    W = model.W
    return f'''
def fth(psi, u, v, r, c, w, th):
    delta, tau_p, tau_s, bow = c
    Vw, psiw = w
{_unpack_theta(len(pc["terms"]))}{pc["preamble"]}{pc["locals"]}{pc["known"]}
    return ({_weighted(W, 0, pc["terms"])} + X0, {_weighted(W, 1, pc["terms"])} + Y0, {_weighted(W, 2, pc["terms"])} + N0)
'''


_SGN = re.compile(r"\bsgn\((\w+)\)")


def _scalar_sgn(src: str) -> str:
    """sgn(name) -> ((name > 0.0)*1.0 - (name < 0.0)*1.0) in scalar code: the same -1/0/+1 (0
    for NaN, as sim.mmg's scalar sgn; numpy scalars too) without a Python call (nine a
    linearisation)."""
    return _SGN.sub(r"((\1 > 0.0)*1.0 - (\1 < 0.0)*1.0)", src)


def _compile_ident(src: str, model, name: str, **extra):
    from sim.mmg import source_pieces
    scope = {**source_pieces(model.constants, model.terms)["namespace"], **extra}
    exec(compile(_scalar_sgn(src), f"<ident {name}>", "exec"), scope)  # noqa: S102 (our own generated source)
    return scope[name]


def make_forces(model):
    return _compile_ident(forces_source(model), model, "fth")


def param_deriv_source(model) -> str:
    """Source of ``f(u, v, r, psi, c, w, th) -> (u', v', r', psi', x', y')``: the model's
    derivative with the coefficients ``th`` as an argument (forces from ``forces_source``)."""
    Mx, My, Jz = (float(a) for a in model.mass_matrix_diag())
    return f'''
def f(u, v, r, psi, c, w, th):
    X, Y, N = fth(psi, u, v, r, c, w, th)
    cp = cos(psi)
    sp = sin(psi)
    return ((X + {My!r}*v*r)/{Mx!r}, (Y - {Mx!r}*u*r)/{My!r}, N/{Jz!r}, r, u*cp - v*sp, u*sp + v*cp)
'''


def make_param_deriv(model):
    return _compile_ident(param_deriv_source(model), model, "f", fth=make_forces(model))


def linearise_source(model, nd: int) -> str:
    """Source of ``lin(u, v, r, psi, c, w, th) -> (f, A, phi)``: the derivative f (6,), the
    state Jacobian A = d f / d s (nd x nd, flat, row-major) and the regressor phi, fused from
    sim.mmg's pieces: d f / d s = (W theta) @ d phi / d s + Coriolis + d F0 / d s, each
    force's partial summed over the terms whose derivative is not structurally zero."""
    from sim.mmg import source_pieces
    pc = source_pieces(model.constants, model.terms)
    W = model.W
    Mx, My, Jz = (float(a) for a in model.mass_matrix_diag())
    nt = len(pc["terms"])
    pnames = [f"p{k}" for k in range(nt)]
    lines = [f"    p{k} = {x}" for k, x in enumerate(pc["terms"])]
    for e, q in enumerate("XYN"):
        lines.append(f"    {q} = {_weighted(W, e, pnames)} + {q}0")
        for var, vn in zip(("u", "v", "r", "psi"), "uvrp"):
            lines.append(f"    {q}{vn} = {_weighted(W, e, pc['grads'][var])}")
    dX0u, dX0p, dN0u, dN0p = pc["known_grad"]
    rows = [f"(Xu + {dX0u})/{Mx!r}", f"(Xv + {My!r}*r)/{Mx!r}", f"(Xr + {My!r}*v)/{Mx!r}", f"(Xp + {dX0p})/{Mx!r}",
            f"(Yu - {Mx!r}*r)/{My!r}", f"Yv/{My!r}", f"(Yr - {Mx!r}*u)/{My!r}", f"Yp/{My!r}",
            f"(Nu + {dN0u})/{Jz!r}", f"Nv/{Jz!r}", f"Nr/{Jz!r}", f"(Np + {dN0p})/{Jz!r}",
            "0.0", "0.0", "1.0", "0.0"]
    if nd == 6:
        rows = [*[x for i in range(4) for x in (*rows[4 * i:4 * i + 4], "0.0", "0.0")],
                "cp", "-sp", "0.0", "-yd", "0.0", "0.0", "sp", "cp", "0.0", "xd", "0.0", "0.0"]
    body = "\n".join(lines)
    return f'''
def lin(u, v, r, psi, c, w, th):
    delta, tau_p, tau_s, bow = c
    Vw, psiw = w
{_unpack_theta(nt)}{pc["preamble"]}{pc["locals"]}{pc["known"]}{pc["preamble_grad"]}
{body}
    cp = cos(psi)
    sp = sin(psi)
    xd = u*cp - v*sp
    yd = u*sp + v*cp
    f = ((X + {My!r}*v*r)/{Mx!r}, (Y - {Mx!r}*u*r)/{My!r}, N/{Jz!r}, r, xd, yd)
    A = ({", ".join(rows)})
    return f, A, ({", ".join(pnames)},)
'''


def make_linearise(model, nd: int):
    return _compile_ident(linearise_source(model, nd), model, "lin")


def rk4_source(model) -> str:
    """Source of ``step(s, c0, cm, c1, w0, wm, w1, th, h, k1)``: one RK4 step (the same
    arithmetic as ``rk4`` with ``param_deriv_source``'s derivative) with the three remaining
    stages and their forces (``forces_source``'s body) inlined, saving the per-stage call
    overhead in the filter's inner loop."""
    from sim.mmg import source_pieces
    pc = source_pieces(model.constants, model.terms)
    W = model.W
    Mx, My, Jz = (float(a) for a in model.mass_matrix_diag())
    body = pc["preamble"] + pc["locals"] + pc["known"]
    clash = re.findall(r"\b(?:[abgd][0-5]|u0_|v0_|r0_|p0_|x0_|y0_|hh|h6|cq|sq|X|Y|N)\s*=", body)
    if clash:          # the stages' own names must not be assigned by the model's code
        raise ValueError(f"rk4_source: the model's generated code assigns {clash}")
    sums = [_weighted(W, e, pc["terms"]) for e in range(3)]

    def stage(name, prev, frac, c, w):
        hv = "h" if frac == 1.0 else "hh"
        return f"""
    u = u0_ + {hv}*{prev}0; v = v0_ + {hv}*{prev}1; r = r0_ + {hv}*{prev}2; psi = p0_ + {hv}*{prev}3
    delta, tau_p, tau_s, bow = {c}
    Vw, psiw = {w}
{body}
    cq = cos(psi); sq = sin(psi)
    {name}0 = ({sums[0]} + X0 + {My!r}*v*r)/{Mx!r}
    {name}1 = ({sums[1]} + Y0 - {Mx!r}*u*r)/{My!r}
    {name}2 = ({sums[2]} + N0)/{Jz!r}
    {name}3 = r; {name}4 = u*cq - v*sq; {name}5 = u*sq + v*cq"""

    return f'''
def step(s, c0, cm, c1, w0, wm, w1, th, h, k1):
    u0_, v0_, r0_, p0_, x0_, y0_ = s
    a0, a1, a2, a3, a4, a5 = k1
{_unpack_theta(len(pc["terms"]))}    hh = 0.5*h{stage("b", "a", 0.5, "cm", "wm")}{stage("g", "b", 0.5, "cm", "wm")}{stage("d", "g", 1.0, "c1", "w1")}
    h6 = h/6.0
    return [u0_ + h6*(a0 + 2.0*(b0 + g0) + d0), v0_ + h6*(a1 + 2.0*(b1 + g1) + d1),
            r0_ + h6*(a2 + 2.0*(b2 + g2) + d2), p0_ + h6*(a3 + 2.0*(b3 + g3) + d3),
            x0_ + h6*(a4 + 2.0*(b4 + g4) + d4), y0_ + h6*(a5 + 2.0*(b5 + g5) + d5)]
'''


def make_rk4_step(model):
    return _compile_ident(rk4_source(model), model, "step")


def rk4_stages_source(model) -> str:
    """Source of ``stages(s, c0, cm, c1, w, th, h) -> (s', k1, k2, k3)``: one RK4 step of
    s = (u, v, r, psi, x, y) with the wind w held, all four stages inlined (``rk4_source``'s
    arithmetic, the first stage too), returning the first three stage derivatives as well, from
    which the stage points s + h/2 k1, s + h/2 k2, s + h k3 follow (ident.identifiability's
    forward sensitivities evaluate the Jacobians there)."""
    from sim.mmg import source_pieces
    pc = source_pieces(model.constants, model.terms)
    W = model.W
    Mx, My, Jz = (float(a) for a in model.mass_matrix_diag())
    body = pc["preamble"] + pc["locals"] + pc["known"]
    clash = re.findall(r"\b(?:[abgd][0-5]|u0_|v0_|r0_|p0_|x0_|y0_|hh|h6|cq|sq|X|Y|N)\s*=", body)
    if clash:
        raise ValueError(f"rk4_stages_source: the model's generated code assigns {clash}")
    sums = [_weighted(W, e, pc["terms"]) for e in range(3)]

    def stage(name, prev, frac, c):
        if prev is None:
            at = "u = u0_; v = v0_; r = r0_; psi = p0_"
        else:
            hv = "h" if frac == 1.0 else "hh"
            at = f"u = u0_ + {hv}*{prev}0; v = v0_ + {hv}*{prev}1; r = r0_ + {hv}*{prev}2; psi = p0_ + {hv}*{prev}3"
        return f"""
    {at}
    delta, tau_p, tau_s, bow = {c}
{body}
    cq = cos(psi); sq = sin(psi)
    {name}0 = ({sums[0]} + X0 + {My!r}*v*r)/{Mx!r}
    {name}1 = ({sums[1]} + Y0 - {Mx!r}*u*r)/{My!r}
    {name}2 = ({sums[2]} + N0)/{Jz!r}
    {name}3 = r; {name}4 = u*cq - v*sq; {name}5 = u*sq + v*cq"""

    return f'''
def stages(s, c0, cm, c1, w, th, h):
    u0_, v0_, r0_, p0_, x0_, y0_ = s
    Vw, psiw = w
{_unpack_theta(len(pc["terms"]))}    hh = 0.5*h{stage("a", None, 0.0, "c0")}{stage("b", "a", 0.5, "cm")}{stage("g", "b", 0.5, "cm")}{stage("d", "g", 1.0, "c1")}
    h6 = h/6.0
    return ([u0_ + h6*(a0 + 2.0*(b0 + g0) + d0), v0_ + h6*(a1 + 2.0*(b1 + g1) + d1),
             r0_ + h6*(a2 + 2.0*(b2 + g2) + d2), p0_ + h6*(a3 + 2.0*(b3 + g3) + d3),
             x0_ + h6*(a4 + 2.0*(b4 + g4) + d4), y0_ + h6*(a5 + 2.0*(b5 + g5) + d5)],
            (a0, a1, a2, a3, a4, a5), (b0, b1, b2, b3, b4, b5), (g0, g1, g2, g3, g4, g5))
'''


def make_rk4_stages(model):
    return _compile_ident(rk4_stages_source(model), model, "stages")


def rk4(fp, s, c0, cm, c1, w0, wm, w1, th, h, k1=None):
    """One RK4 step of the dynamic state s = (u, v, r, psi, x, y) over h, controls and wind
    at the start, the middle and the end of the step (equal for a zero-order hold); k1, if
    given, is the derivative at the start (already known from the linearisation)."""
    u, v, r, p, x, y = s
    a = k1 if k1 is not None else fp(u, v, r, p, c0, w0, th)
    hh = 0.5 * h
    b = fp(u + hh * a[0], v + hh * a[1], r + hh * a[2], p + hh * a[3], cm, wm, th)
    c = fp(u + hh * b[0], v + hh * b[1], r + hh * b[2], p + hh * b[3], cm, wm, th)
    d = fp(u + h * c[0], v + h * c[1], r + h * c[2], p + h * c[3], c1, w1, th)
    h6 = h / 6.0
    return [u + h6 * (a[0] + 2.0 * (b[0] + c[0]) + d[0]), v + h6 * (a[1] + 2.0 * (b[1] + c[1]) + d[1]),
            r + h6 * (a[2] + 2.0 * (b[2] + c[2]) + d[2]), p + h6 * (a[3] + 2.0 * (b[3] + c[3]) + d[3]),
            x + h6 * (a[4] + 2.0 * (b[4] + c[4]) + d[4]), y + h6 * (a[5] + 2.0 * (b[5] + c[5]) + d[5])]


# ----------------------------------------------------------------------------------------
# Settings and per-trial record
# ----------------------------------------------------------------------------------------



def use_compiled(settings: FilterSettings) -> bool:
    """Whether the filter runs ident.ekf_kernel's compiled step (see FilterSettings.kernel)."""
    if settings.kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {settings.kernel!r}")
    from . import ekf_kernel
    if settings.kernel == "numba" and not ekf_kernel.AVAILABLE:
        raise IdentificationError('kernel "numba" was asked for but numba cannot be imported '
                                  '(pip install numba, or kernel "auto"/"numpy")')
    return settings.kernel != "numpy" and ekf_kernel.AVAILABLE and settings.covariance == "block"


@dataclass
class TrialRun:
    """What one pass of the filter over one trial leaves: NIS per update, the scaled
    coefficients every ``every`` samples, the filtered dynamic states (N, nd) and, with the
    smoother, the smoothed states and their standard deviations."""

    name: str
    t: np.ndarray
    channels: tuple
    nis: np.ndarray
    z_hist: np.ndarray
    t_hist: np.ndarray
    states: np.ndarray
    smoothed: np.ndarray | None = None
    smoothed_std: np.ndarray | None = None
    dof: np.ndarray | None = None      # channels in each update (NIS 0 where there were none)
    levels: dict | None = None         # per channel: mean of y^2 / S over its updates (1 if consistent)

    @property
    def nis_mean(self) -> float:
        return float(np.mean(self.nis)) if len(self.nis) else float("nan")

    @property
    def nis_expected(self) -> float:
        """The mean NIS of a consistent filter: the mean number of channels per update."""
        if self.dof is None:
            return float(len(self.channels))
        return float(np.mean(self.dof)) if len(self.dof) else float("nan")


# ----------------------------------------------------------------------------------------
# The filter
# ----------------------------------------------------------------------------------------

class AugmentedEKF:
    """EKF over (u, v, r, psi[, x, y], z) for the free coefficients of an MMG model.

    model: sim.mmg.MMGModel giving the structure, constants and the values of the
    coefficients that are not free; free: indices of the free coefficients; theta0: the
    initial guess of all coefficients; scale: prior std of each free coefficient (z units).
    The coefficient block (z, Pzz) is carried from trial to trial; the dynamic block is
    re-initialised at the start of every trial from its first samples.
    """

    def __init__(self, model, free, theta0, scale, settings: FilterSettings | None = None):
        self.model = model
        self.settings = FilterSettings.from_any(settings)     # the filter's own fields of any options
        self.compiled = use_compiled(self.settings)
        self.free = np.asarray(free, dtype=int)
        self.theta0 = np.asarray(theta0, dtype=float).copy()
        self.scale = np.asarray(scale, dtype=float).copy()
        if self.scale.shape != self.free.shape or np.any(~(self.scale > 0)):
            raise ValueError("scale must be positive, one per free coefficient")
        self.nf = len(self.free)
        self.z = np.zeros(self.nf)
        self.Pzz = np.eye(self.nf)            # prior: z ~ N(0, I), theta std = scale
        self._fp = make_param_deriv(model)
        self._step = make_rk4_step(model)
        self._lin = {4: make_linearise(model, 4), 6: make_linearise(model, 6)}
        # the compiled step also runs the model's code compiled (ident.compiled: the same source)
        self._compiled_model = None
        if self.compiled:
            from . import compiled
            self._compiled_model = compiled.functions(model)
        Mx, My, Jz = model.mass_matrix_diag()
        self._M = (Mx, My, Jz)
        self._Minv = np.array([1.0 / Mx, 1.0 / My, 1.0 / Jz])
        # d f_e / d z_j = W[e, k_j] scale_j / M_e * phi_kj  (constant part, 3 x nf)
        self._WsM = model.W[:, self.free] * self.scale[None, :] * self._Minv[:, None]
        self._theta = self.theta0.copy()
        self._all_free = np.array_equal(self.free, np.arange(len(self.theta0)))
        self.theta_lin = None      # None: the model is evaluated at the running estimate (the EKF)

    def linearise_at(self, theta_lin) -> None:
        """Evaluate the model (RK4, Jacobians) at the fixed coefficients ``theta_lin`` (all of
        them) instead of the running estimate, the prediction linear in z about them (``TrialFilter.
        predict``); None: back to the EKF's running estimate."""
        self.theta_lin = None if theta_lin is None else np.asarray(theta_lin, dtype=float).copy()

    def warm(self) -> None:
        """Load the compiled code (numba's cache) with one call of each function the filter runs."""
        if not self.compiled:
            return
        from . import ekf_kernel
        ekf_kernel.warm()
        cm = self._compiled_model
        if cm is not None:
            th = np.ascontiguousarray(self.theta0, dtype=float)
            c, w, s = (0.0, 0.5, 0.5, 0.0), (0.0, 0.0), (10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            for nd in (4, 6):
                f, _, _ = cm[f"lin{nd}"](10.0, 0.0, 0.0, 0.0, c, w, th)
            cm["step"](s, c, c, c, w, w, w, th, 0.1, f)

    # -- coefficients ---------------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        th = self.theta0.copy()
        th[self.free] += self.scale * self.z
        return th

    @property
    def theta_std(self) -> np.ndarray:
        return self.scale * np.sqrt(np.clip(np.diag(self.Pzz), 0.0, None))

    @property
    def theta_cov(self) -> np.ndarray:
        return self.Pzz * np.outer(self.scale, self.scale)

    def _set_theta(self, z):
        th = self._theta
        if self._all_free:
            np.multiply(self.scale, z, out=th)
            th += self.theta0
        else:
            th[self.free] = self.theta0[self.free] + self.scale * z
        return th.tolist()

    # -- linearisation (also used by the Jacobian test) -----------------------------------
    def jacobian(self, s, c, w, nd: int = 4):
        """Continuous-time Jacobian of the augmented dynamics at dynamic state s (u, v, r,
        psi[, x, y]), control c, wind w and the current coefficients: (f[:nd], A = d f / d s
        (nd, nd), B = d f / d z (nd, nf)).  The same code the filter runs (tests, benchmark)."""
        th = self._set_theta(self.z)
        f, A, phi = self._lin[nd](s[0], s[1], s[2], s[3], c, w, th)
        B = np.zeros((nd, self.nf))
        B[:3] = self._WsM * np.asarray(phi)[self.free]
        return np.array(f[:nd]), np.array(A).reshape(nd, nd), B

    # -- one trial ------------------------------------------------------------------------
    def trial_filter(self, name: str, channels, *, delay: float = 0.0, hold_step: float | None = None,
                     dfr: float = 0.0, smoother: bool = False, hist_every: int = 10) -> "TrialFilter":
        """A pass of the filter over one trial, fed one sample at a time (``TrialFilter``):
        ``run_trial`` loops over it for a stored trial, ident.online for a live stream."""
        return TrialFilter(self, name, channels, delay=delay, hold_step=hold_step, dfr=dfr, smoother=smoother,
                           hist_every=hist_every)

    def run_trial(self, trial: TrialData, tick=None, tick_every: int = 0, smoother: bool = False,
                  hist_every: int = 10) -> TrialRun:
        """One pass of the filter over one trial: ``TrialFilter.start`` with its first sample,
        ``step`` with each of the others (predict with eq. 15-16, update with the Joseph form),
        ``finish``; updates self.z and self.Pzz.  ``tick(k)`` is called every tick_every
        samples (progress and cancellation; it may raise)."""
        st = self.settings
        nsubs = substeps(trial, st.hold, st.max_substep)    # validates the whole time base first
        t = trial.t
        delay = trial_delay(trial, st.control_delay_s) if st.hold == "linear" else 0.0
        tf = self.trial_filter(trial.name, trial.channels, delay=delay, hold_step=_hold_step(trial, st),
                               dfr=delay / max(float(np.median(np.diff(t))), 1e-9), smoother=smoother,
                               hist_every=hist_every)
        tl, C, W = t.tolist(), trial.controls.tolist(), trial.wind.tolist()
        meas = np.ascontiguousarray(trial.meas, dtype=float)
        # each interval's controls and wind, vectorised over the trial: the numbers interval_inputs
        # gives one interval at a time (a live stream's step), at a fraction of the cost
        inputs = list(zip(*hold_inputs(trial, st.hold, delay)))
        N = len(tl)
        tick_every = tick_every or N
        tf.start(tl[0], meas[0], C[0], W[0], initial_dynamic_state(trial, tf.nd))
        if tick is not None and 1 % tick_every == 0:
            tick(1)
        for k in range(1, N):
            tf.step(tl[k], meas[k], C[k], W[k], nsub=nsubs[k], inputs=inputs[k - 1])
            if tick is not None and (k + 1) % tick_every == 0:
                tick(k + 1)
        return tf.finish()


class TrialFilter:
    """One pass of the augmented EKF over one trial, one sample at a time: the recursive filter.

        tf = ekf.trial_filter(name, channels)       # or AugmentedEKF.run_trial for a stored trial
        tf.start(t0, y0, c0, w0, initial)           # first sample; initial = (x0, var0)
        tf.step(t, y, c, w)                         # each later sample: predict, update, record
        run = tf.finish()                           # TrialRun; the coefficients go back to ekf

    A sample is its time t [s], the measured channels y (``channels``, SI, heading unwrapped,
    NaN: not measured at t), the actual controls c (rudder, pitch_p, pitch_s, bow) and the
    wind w (speed, from-direction), SI.  ``step`` is

        predict(h, ...)    X(k|k-1) = phi[X(k-1), U], P(k|k-1) = Phi P Phi^T + Q   (eq. 15-16)
        update(y)          K = P C^T (C P C^T + R)^-1, X += K (y - C X), Joseph P   (eq. 15)
        record(k, ...)     history, divergence checks, smoother inputs

    each calling the same three functions, ``transition``, ``predict`` and ``update``, of
    ident.ekf_kernel (compiled) or ident.ekf_numpy (FilterSettings.kernel).  The coefficient
    block starts from the ekf's (z, Pzz) and goes back to it at ``finish``; ``theta`` and
    ``theta_std`` give the estimate so far (a live stream's)."""

    def __init__(self, ekf: AugmentedEKF, name: str, channels, *, delay: float = 0.0,
                 hold_step: float | None = None, dfr: float = 0.0, smoother: bool = False, hist_every: int = 10):
        from . import ekf_kernel, ekf_numpy
        st = self.settings = ekf.settings
        self.ekf, self.name, self.channels = ekf, name, tuple(channels)
        self.nd = nd = 6 if "x" in self.channels else 4
        self.n = n = nd + ekf.nf
        self.idx = np.ascontiguousarray([STATE_INDEX[c] for c in self.channels], dtype=np.int64)
        m = len(self.idx)
        self.ipsi = self.channels.index("psi") if "psi" in self.channels else -1
        noise = st.noise_std
        rdiag = [noise[c] ** 2 for c in self.channels]
        if not all(r > 0 for r in rdiag):
            raise IdentificationError("measurement noise std must be positive for every channel "
                                      f"({dict((c, noise[c]) for c in self.channels)})", trial=name)
        self.rdiag = np.array(rdiag)                                  # R = diag
        self.qs = np.array([st.process_std[c] ** 2 for c in CHANNELS[:nd]])   # Q of the states per second
        self.qz = st.theta_q ** 2                                     # Q of z per second
        # divergence limit by the number of channels in an update (fewer where a sample is missing)
        self.nis_limits = [0.0] + [st.nis_factor * chi2_999(d) for d in range(1, m + 1)]
        self.limits = (STATE_LIMITS["u"], STATE_LIMITS["v"], STATE_LIMITS["r"])
        self.delay, self.dfr = float(delay), float(dfr)
        self.sub_step = float(hold_step if hold_step is not None else st.max_substep)
        self.kern = ekf_kernel if ekf.compiled else ekf_numpy
        self._state_array = ekf.compiled           # the compiled update works on the state as an array
        self.dense = st.covariance == "dense"
        cm = ekf._compiled_model if ekf.compiled else None
        self._array_theta = cm is not None         # compiled model code takes theta as the array
        self.lin, self._fused = ekf._lin[nd], None
        rk4s = ekf._step
        if cm is not None:                          # the same generated code compiled (ident.compiled)
            self.lin, step_c = cm[f"lin{nd}"], cm["step"]
            self._fused = cm[f"predict{nd}"] if not smoother else None

            def rk4s(s, ca, cm_, cb, wa, wm, wb, th, hs, f):
                return list(step_c(tuple(s), ca, cm_, cb, wa, wm, wb, th, hs, f))
        self.rk4 = rk4s
        # work arrays, allocated once: [F | G] and its composition, [A | B], M, the update's
        self.Ftot, self.Atop, self.Fsub, self.Mbuf = (np.zeros((nd, n)) for _ in range(4))
        self.Abuf, self.phibuf = np.empty(nd * nd), np.empty(len(ekf.theta0))
        self.PCt, self.S, self.KT, self.UT = np.empty((n, m)), np.empty((m, m)), np.empty((m, n)), np.empty((m, n))
        self.dx = np.empty(n)
        self.sa = np.empty(6)
        self.free = np.ascontiguousarray(ekf.free, dtype=np.int64)
        self.WsM = ekf._WsM
        self.smoother, self.hist_every = smoother, max(1, hist_every)
        self._h_last = None
        self.k = -1

    # -- the estimate so far ----------------------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        """All coefficients: theta0 with the free ones at theta0 + scale z (eq. 18)."""
        return self.thv.copy()

    @property
    def Pzz(self) -> np.ndarray:
        return 0.5 * (self.P[self.nd:, self.nd:] + self.P[self.nd:, self.nd:].T)

    @property
    def theta_std(self) -> np.ndarray:
        """Std of the free coefficients."""
        return self.ekf.scale * np.sqrt(np.clip(np.diag(self.Pzz), 0.0, None))

    def levels(self) -> dict:
        """Per channel, the mean of y_a^2 / S_aa over its updates so far (about 1 if consistent)."""
        return {c: float(self.csum[i] / self.ccount[i]) for i, c in enumerate(self.channels) if self.ccount[i]}

    # -- the pass ---------------------------------------------------------------------------
    def start(self, t: float, y, c, w, initial) -> None:
        """The first sample: the dynamic block from ``initial`` = (x0, var0) (ident.data.
        initial_dynamic_state: a None variance is the channel's measurement noise), the
        coefficient block (z, Pzz) from the ekf; then the update with y."""
        ekf, nd, n = self.ekf, self.nd, self.n
        x0, var = initial
        self.s = list(x0[:nd]) + [0.0] * (6 - nd)
        P = self.P = np.zeros((n, n))
        idl = self.idx.tolist()
        for i in range(nd):
            P[i, i] = var[i] if var[i] is not None else self.rdiag[idl.index(i)]
        P[nd:, nd:] = ekf.Pzz
        self.z = ekf.z.copy()
        self.thv = ekf.theta0.copy()
        self.thv[ekf.free] = ekf.theta0[ekf.free] + ekf.scale * self.z     # theta = theta0 + scale z
        self.th = self.thv if self._array_theta else self.thv.tolist()
        self.z_lin = None
        if ekf.theta_lin is not None:     # the model at theta_lin = theta0 + scale z_lin (linearise_at)
            self.z_lin = (ekf.theta_lin[ekf.free] - ekf.theta0[ekf.free]) / ekf.scale
            self.th = ekf.theta_lin.copy() if self._array_theta else ekf.theta_lin.tolist()
        m = len(self.idx)
        self.csum, self.ccount = np.zeros(m), np.zeros(m, dtype=np.int64)
        self._nis, self._dof, self._t, self._states = [], [], [], []
        self._z_hist, self._t_hist = [], []
        self._xs_f, self._Ps_f, self._xs_p, self._Ps_p, self._Fs = [], [], [], [], []
        self._over = 0
        self._in_sa = False
        self.k = 0
        self._c2 = c                      # the controls one sample before the previous ("staircase")
        self._prev = (float(t), tuple(c), tuple(w))
        self._t.append(float(t))
        e, mk = self.update(y)
        self.record(0, e, mk)

    def step(self, t: float, y, c, w, nsub: int | None = None, inputs=None) -> tuple[float, int]:
        """One more sample: predict from the previous one to t, update with y, record.
        Returns (NIS, channels used).  IdentificationError (trial, time) on divergence or a
        time not after the previous sample's.  nsub, inputs: the interval's sub-steps and
        ``interval_inputs``, when the caller has them already (run_trial: for the whole trial)."""
        if self.k < 0:
            raise RuntimeError("TrialFilter.step before start")
        t0, c0, w0 = self._prev
        k = self.k + 1
        if nsub is None:
            nsub = interval_substeps(t - t0, self.sub_step, self.name, t0, k)
        self.predict(t - t0, nsub, c0, c, w0, w, self._c2, inputs)
        self._c2, self._prev, self.k = c0, (t, c, w), k
        self._t.append(t)
        e, mk = self.update(y)
        self.record(k, e, mk)
        return e, mk

    def predict(self, h: float, nsub: int, c0, c1, w0, w1, cprev, inputs=None) -> None:
        """X(k|k-1) by RK4 over nsub sub-steps of h (controls and wind c0 -> c1, w0 -> w1 as
        the hold says), [F | G] composed over the sub-steps (eq. 16), P(k|k-1) (eq. 15)."""
        st, nd, kern = self.settings, self.nd, self.kern
        hs = h / nsub
        if self._h_last is None or abs(h - self._h_last) > 1e-12 * h:     # a new interval length
            self._h_last, self._h2, self._qsh = h, 0.5 * hs * hs, self.qs * h
        h2, qsh, qzh = self._h2, self._qsh, self.qz * h
        th, Ftot, Atop, Fsub, Mbuf, P = self.th, self.Ftot, self.Atop, self.Fsub, self.Mbuf, self.P
        self._in_sa = self._fused is not None and nsub == 1
        if nsub == 1 and inputs is None:
            inputs = interval_inputs(c0, c1, w0, w1, h, st.hold, self.delay)
        if self._in_sa:         # the whole prediction below in one compiled call (ident.compiled.predict4/6)
            ca, cm, cb, wa, wm, wb = inputs
            self._fused(self.sa, ca, cm, cb, wa, wm, wb, th, hs, h2, Ftot, Atop, Fsub, self.Abuf, self.phibuf,
                        self.WsM, self.free, P, Mbuf, qsh, qzh)
        else:
            s = self.s
            for j in range(nsub):
                if nsub == 1:
                    ca, cm, cb, wa, wm, wb = inputs
                else:
                    ca, cm, cb, wa, wm, wb = _sub_inputs(c0, c1, w0, w1, j, nsub, st.hold, self.dfr, cprev, h)
                f, A, phi = self.lin(s[0], s[1], s[2], s[3], ca, wa, th)      # f, A = df/ds, phi at the start
                if self._array_theta:
                    self.Abuf[:] = A
                    self.phibuf[:] = phi
                    A, phi = self.Abuf, self.phibuf
                kern.transition(Ftot, Atop, Fsub, A, phi, self.WsM, self.free, hs, h2, j == 0)   # [F | G]
                s = self.rk4(s, ca, cm, cb, wa, wm, wb, th, hs, f)              # X(k|k-1)
            self.s = s
            if self.dense:
                from .ekf_numpy import predict_dense
                predict_dense(P, Ftot, self.qs * h, qzh)                      # P = Phi P Phi^T + Q
            else:
                kern.predict(P, Ftot, Mbuf, qsh, qzh)                         # the same, block-wise
        if self.z_lin is not None:        # X(k|k-1) += G (z - z_lin): linear in z about theta_lin
            ds = np.dot(Ftot[:, nd:], self.z - self.z_lin)
            if self._in_sa:
                self.sa[:nd] += ds
            else:
                self.s = [a + b for a, b in zip(self.s, ds.tolist())] + self.s[nd:]
        if self.smoother:
            self._Fs.append(Ftot.copy())
            self._xs_p.append(np.concatenate([self.s[:nd], self.z]))
            self._Ps_p.append(P.copy())

    def update(self, y) -> tuple[float, int]:
        """K = P C^T (C P C^T + R)^-1; X += K (y - C X); Joseph-form P (eq. 15), with the
        channels measured in y; theta = theta0 + scale z.  Returns (NIS, channels used)."""
        kern = self.kern
        if type(y) is not np.ndarray:
            y = np.asarray(y, dtype=float)
        if self._state_array:
            if not self._in_sa:
                self.sa[:] = self.s
            x = self.sa
        else:
            x = self.s
        e, info, mk = kern.update(self.P, x, y, self.ipsi, self.idx, self.rdiag, self.PCt, self.S, self.KT, self.UT,
                                  self.dx, self.z, self.thv, self.ekf.theta0, self.ekf.scale, self.free, self.csum,
                                  self.ccount)
        if info:
            self._fail("the innovation covariance C P C^T + R is not positive definite")
        if x is self.sa:
            self.s = self.sa.tolist()
        if not self._array_theta and self.z_lin is None:
            self.th = self.thv.tolist()
        return e, mk

    def record(self, k: int, e: float, mk: int) -> None:
        """The pass's bookkeeping after sample k's update: NIS and channels, divergence checks
        (NaN, NIS far out for nis_steps in a row, state out of range, P not positive definite
        every check_every samples), the state and coefficient history, the smoother's inputs."""
        st, s, nd = self.settings, self.s, self.nd
        if k > 0:
            self._nis.append(e)
            self._dof.append(mk)
            if not math.isfinite(e + s[0] + s[1] + s[2] + s[3]):
                self._fail("the filter produced NaN or infinity (state or covariance)")
            if mk == 0:
                pass
            elif e > self.nis_limits[mk]:
                self._over += 1
                if self._over >= st.nis_steps:
                    self._fail(_nis_reason(self.nis_limits[mk], self._over, e))
            else:
                self._over = 0
        lu, lv, lr = self.limits
        if abs(s[0]) > lu or abs(s[1]) > lv or abs(s[2]) > lr:
            _check_state(s, self.limits, lambda reason, _k: self._fail(reason), k)
        if k % st.check_every == 0:
            _check_pd(self.P, lambda reason, _k: self._fail(reason), k)
        self._states.append(s[:nd])
        if k % self.hist_every == 0:
            self._z_hist.append(self.z.copy())
            self._t_hist.append(self._t[-1])
        if self.smoother:
            self._xs_f.append(np.concatenate([s[:nd], self.z]))
            self._Ps_f.append(self.P.copy())
            if k == 0:
                self._xs_p.append(None)
                self._Ps_p.append(None)

    def _fail(self, reason: str):
        raise IdentificationError(reason, trial=self.name, time_s=self._t[-1])

    def finish(self) -> TrialRun:
        """End of the trial: P checked, the coefficient block (z, Pzz) handed back to the ekf,
        the TrialRun (NIS, levels, history, states; smoothed states with the smoother)."""
        if self.k < 0:
            raise RuntimeError("TrialFilter.finish before start")
        if self.k % self.settings.check_every != 0:
            _check_pd(self.P, lambda reason, _k: self._fail(reason), self.k)
        ekf, nd = self.ekf, self.nd
        ekf.z = self.z
        ekf.Pzz = self.Pzz
        nf = ekf.nf
        t = np.array(self._t)
        run = TrialRun(name=self.name, t=t, channels=self.channels, nis=np.array(self._nis, dtype=float),
                       dof=np.array(self._dof, dtype=np.int64), levels=self.levels(),
                       z_hist=np.array(self._z_hist).reshape(-1, nf), t_hist=np.array(self._t_hist),
                       states=np.array(self._states))
        if self.smoother:
            n = self.n
            xs_p, Ps_p = list(self._xs_p), list(self._Ps_p)
            xs_p[0], Ps_p[0] = np.zeros(n), np.zeros((n, n))
            Fs = np.array(self._Fs).reshape(-1, nd, n)
            xs, Pd = rts_smooth(np.array(self._xs_f), np.array(self._Ps_f), np.array(xs_p), np.array(Ps_p), Fs, nd)
            run.smoothed, run.smoothed_std = xs[:, :nd], np.sqrt(np.clip(Pd, 0, None))
        return run


def _hold_step(trial: TrialData, st: FilterSettings) -> float:
    """The propagation sub-step of a trial: max_substep, or its meta "dt" for the staircase hold."""
    step = st.max_substep
    if st.hold == "staircase":
        try:
            step = float((trial.meta or {}).get("dt", st.max_substep))
        except (TypeError, ValueError):
            step = st.max_substep
    return step


def interval_inputs(c0, c1, w0, w1, h: float, hold: str, delay: float = 0.0):
    """Controls and wind (tuples) at the start, middle and end of the interval of length h
    between two samples (c0, w0) -> (c1, w1): held at the first ("zoh", "staircase"), or on
    the straight line between them shifted by ``delay`` ("linear"); the wind direction the
    short way.  The same numbers as ``hold_inputs`` gives for that interval."""
    if hold in ("zoh", "staircase"):
        c, w = tuple(c0), tuple(w0)
        return c, c, c, w, w, w
    d = float(np.angle(np.exp(1j * (w1[1] - w0[1]))))          # as hold_inputs, to the last bit
    out = []
    for a in (0.0, 0.5, 1.0):
        f = a - delay / h
        out.append(tuple(p + f * (q - p) for p, q in zip(c0, c1)))
        out.append((w0[0] + f * (w1[0] - w0[0]), w0[1] + f * d))
    cs, ws, cm, wm, ce, we = out
    return cs, cm, ce, ws, wm, we



def trial_delay(trial: TrialData, delay: float | None) -> float:
    """Delay [s] of the interpolated controls: the option if given; else half the simulator
    step when the log says it was simulated (meta "model") with step ``dt`` (meta), else 0.

    The simulator holds the actual controls over its own step dt (sim.integrate) and logs the
    value at the start of each step, so between two log samples a rate-limited rudder is a
    staircase whose mean lags the straight line between the samples by dt/2."""
    if delay is not None:
        return float(delay)
    meta = trial.meta or {}
    if "model" not in meta:          # sim.integrate.simulate writes both "model" and "dt"
        return 0.0
    try:
        dt = float(meta.get("dt", 0.0))
    except (TypeError, ValueError):
        dt = 0.0
    return 0.5 * dt if 0.0 < dt < 10.0 else 0.0


MAX_SUBSTEPS_PER_SAMPLE = 100_000    # 10^4 s at the default 0.1 s: a gap no trial log has
MAX_SUBSTEPS_PER_TRIAL = 20_000_000  # about 23 days of log at the default 0.1 s


def substeps(trial: TrialData, hold: str, max_substep: float) -> list:
    """Sub-steps per interval (index k: interval k-1 -> k; 0 at k = 0): intervals no longer
    than max_substep, or, for the "staircase" hold, the simulator's own step (meta "dt").
    IdentificationError (trial, time) where the samples are so far apart (for that step) that
    the propagation would never end: time stretched by 1e300 passes the log reader.)"""
    tl = trial.t.tolist()
    step = max_substep
    if hold == "staircase":
        try:
            step = float((trial.meta or {}).get("dt", max_substep))
        except (TypeError, ValueError):
            step = max_substep
    out, total = [0], 0
    for k in range(1, len(tl)):
        n = interval_substeps(tl[k] - tl[k - 1], step, trial.name, tl[k - 1], k)
        total += n
        out.append(n)
    if total > MAX_SUBSTEPS_PER_TRIAL:
        raise IdentificationError(f"the trial's {tl[-1] - tl[0]:.4g} s would need {total} propagation sub-steps "
                                  f"of {step:g} s (at most {MAX_SUBSTEPS_PER_TRIAL} per trial)", trial=trial.name)
    return out


def interval_substeps(gap: float, step: float, name: str = "", t0: float | None = None, k: int = 0) -> int:
    """Sub-steps of at most ``step`` over the ``gap`` seconds from sample k-1 (time t0) to k;
    IdentificationError for a step that is not a positive number or a gap that would need
    more than MAX_SUBSTEPS_PER_SAMPLE (or is not positive)."""
    if not (math.isfinite(step) and step > 0):
        raise IdentificationError(f"the propagation step must be a positive number of seconds, got {step!r} "
                                  "(max_substep, or meta 'dt' with hold 'staircase')", trial=name or None)
    if not gap > 0:
        raise IdentificationError(f"time is not strictly increasing at sample {k}", trial=name or None, time_s=t0)
    n = gap / step
    if not n <= MAX_SUBSTEPS_PER_SAMPLE:        # also inf / nan (a gap too large for a float)
        raise IdentificationError(
            f"the {gap:.4g} s between samples {k - 1} and {k} would need {n:.3g} propagation sub-steps "
            f"of {step:g} s (at most {MAX_SUBSTEPS_PER_SAMPLE} per sample): the time column is not a "
            "plausible trial's (split the log at the gap)", trial=name or None, time_s=t0)
    return max(1, int(math.ceil(n - 1e-6)))


def hold_inputs(trial: TrialData, hold: str, delay: float = 0.0):
    """Controls and wind (lists of tuples, one per interval k -> k+1) at the start, middle and
    end of each interval: held at the sample value ("zoh"), or on the straight line between the
    samples shifted by ``delay`` ("linear"); wind direction interpolated the short way."""
    C, W = trial.controls, trial.wind
    if hold in ("zoh", "staircase"):
        ctrl = [tuple(r) for r in C[:-1].tolist()]
        wind = [tuple(r) for r in W[:-1].tolist()]
        return ctrl, ctrl, ctrl, wind, wind, wind
    h = np.diff(trial.t)
    dC = C[1:] - C[:-1]
    dW = W[1:] - W[:-1]
    dW[:, 1] = np.angle(np.exp(1j * dW[:, 1]))
    out = []
    for a in (0.0, 0.5, 1.0):
        f = (a - delay / h)[:, None]
        out.append([tuple(r) for r in (C[:-1] + f * dC).tolist()])
        out.append([tuple(r) for r in (W[:-1] + f * dW).tolist()])
    cs, ws, cm, wm, ce, we = out
    return cs, cm, ce, ws, wm, we


def _sub_inputs(c0, c1, w0, w1, j, nsub, hold, dfr=0.0, cprev=None, h=0.0):
    """Controls and wind at the start, middle and end of sub-step j of nsub (dfr: delay as a
    fraction of the interval; cprev: the controls one sample before c0 and h the interval, for
    "staircase")."""
    if hold == "zoh":
        c, w = tuple(c0), tuple(w0)
        return c, c, c, w, w, w
    if hold == "staircase":     # the simulator: held over each of its steps
        c = tuple(_rate_limited(p, q, cprev[i] if cprev is not None else p, RATES[i] * h / nsub, j, nsub)
                  for i, (p, q) in enumerate(zip(c0, c1)))
        a = j / nsub
        w = (w0[0] + a * (w1[0] - w0[0]), w0[1] + a * wrap(w1[1] - w0[1]))
        return c, c, c, w, w, w
    out = []
    for a in (j / nsub, (j + 0.5) / nsub, (j + 1.0) / nsub):
        out.append(tuple(p + (a - dfr) * (q - p) for p, q in zip(c0, c1)))
    ws = []
    for a in (j / nsub, (j + 0.5) / nsub, (j + 1.0) / nsub):
        ws.append((w0[0] + (a - dfr) * (w1[0] - w0[0]), w0[1] + (a - dfr) * wrap(w1[1] - w0[1])))
    return out[0], out[1], out[2], ws[0], ws[1], ws[2]


def _rate_limited(c0: float, c1: float, cp: float, step: float, j: int, n: int) -> float:
    """The actuator position over simulator step j of n between two samples c0 -> c1, for an
    actuator that moves at most ``step`` per simulator step, as sim.integrate.actuate moves it: a ramp that was already running at the previous sample
    (cp -> c0 the same way) runs on and stops at c1 ("ramp, then hold"); otherwise the ramp
    starts inside the interval and is still running at c1 ("hold, then ramp")."""
    d = c1 - c0
    if d == 0.0:
        return c0
    m = abs(d) / step                 # simulator steps spent moving
    sg = 1.0 if d > 0 else -1.0
    dp = c0 - cp
    if dp * d > 0 and abs(dp) > 0.5 * step:            # ongoing ramp: ramp, then hold
        return c0 + sg * min(j * step, abs(d))
    j0 = n + 1 - math.ceil(m - 1e-9)                   # ramp starts at simulator step j0
    return c0 + sg * min(max(0.0, (j - j0 + 1) * step), abs(d))


def _nis_reason(limit, over, e) -> str:
    return (f"the innovations stayed far outside their covariance (NIS above {limit:.3g} for {over} "
            f"steps in a row, last {e:.3g}): the model or the initial guess cannot follow the data")


def _check_state(s, limits, fail, k):
    """Divergence: u, v or r outside the physical range (STATE_LIMITS)."""
    for i in range(3):
        if not abs(s[i]) <= limits[i]:
            if math.isfinite(s[i]):
                fail(f"the state {CHANNELS[i]}={s[i]:.4g} left the physical range (|{CHANNELS[i]}| "
                     f"<= {limits[i]:g})", k)


def _check_pd(P, fail, k):
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        fail("the covariance P is no longer positive definite", k)


def rts_smooth(xf, Pf, xp, Pp, Fs, nd):
    """Rauch-Tung-Striebel smoother over one trial of the augmented state.

    xf, Pf: filtered; xp, Pp: predicted (index k = prediction of sample k from k-1); Fs[k]:
    top block row [F G] of Phi from sample k to k+1.  Returns the smoothed states (N, n) and
    the diagonal of their covariance (N, n).  Heading differences are wrapped."""
    N, n = xf.shape
    xs = xf.copy()
    Ps = Pf[-1].copy()
    dvar = np.empty((N, n))
    dvar[-1] = np.diag(Ps)
    Phi = np.eye(n)
    for k in range(N - 2, -1, -1):
        Phi[:nd, :] = Fs[k]
        # smoother gain Ck = Pf[k] Phi^T Pp[k+1]^-1
        Ck = np.linalg.solve(Pp[k + 1], Phi @ Pf[k]).T
        d = xs[k + 1] - xp[k + 1]
        d[3] = wrap(d[3])
        xs[k] = xf[k] + Ck @ d
        Ps = Pf[k] + Ck @ (Ps - Pp[k + 1]) @ Ck.T
        dvar[k] = np.diag(Ps)
    return xs, dvar


from .ekf_numpy import update_subset  # noqa: E402,F401  (the numpy path; here for its old callers)
