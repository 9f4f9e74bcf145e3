"""The identification report: markdown (and JSON, and PNG figures) from a result.

``write_report(result, out_md, out_json=None, figures_dir=None, validation=None)`` is a pure
function of its inputs: it computes nothing about the data, it formats what the result
(``result.identifiability``: ident.identifiability.Identifiability.to_dict()), the validation
(ident.validate.validate) and, optionally, the advice (ident.advice) and the truth say.

Coefficient table shaped like the seed's Table 1: coefficient, estimate, std, 95% interval,
posterior/prior std, status and, where the truth is known, the truth and the relative error.
A coefficient that is only determined in combination shows no value of its own (its
combination is in the next table); a coefficient the data does not inform shows no value.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sim.units import KNOT

from .result import _jsonable

Z95 = 1.959963984540054


def _num(v, fmt="{:.5g}"):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return fmt.format(v)


def _truth_dict(truth) -> dict | None:
    if truth is None:
        return None
    if isinstance(truth, dict):
        return {k: float(v) for k, v in truth.items()}
    return dict(truth.coefficients)


def coefficient_rows(result, truth=None) -> list:
    """One dict per free coefficient: name, status, estimate/std/ci95 (None unless identified),
    posterior_over_prior, truth, rel_error."""
    ident = getattr(result, "identifiability", None) or {}
    status = ident.get("status", {})
    ratio = dict(zip(ident.get("names", []), ident.get("posterior_over_prior", [])))
    names = list(result.names)
    theta = np.asarray(result.theta, dtype=float)
    std = None if getattr(result, "std", None) is None else np.asarray(result.std, dtype=float)
    tr = _truth_dict(truth)
    units = {}
    try:
        from sim.mmg import coefficient_units
        units = coefficient_units(result.model.structure)
    except (AttributeError, KeyError, ImportError):
        pass
    free = list(getattr(result, "free", names))
    rows = []
    for nm in free:
        k = names.index(nm)
        st = status.get(nm, "identified" if ident == {} else "not identified")
        row = {"name": nm, "unit": units.get(nm, ""), "status": st,
               "posterior_over_prior": None if nm not in ratio else float(ratio[nm]),
               "estimate": None, "std": None, "ci95": None, "truth": None, "rel_error": None}
        if st == "identified":
            e = float(theta[k])
            s = None if std is None else float(std[k])
            row.update(estimate=e, std=s, ci95=None if s is None else [e - Z95 * s, e + Z95 * s])
            if tr is not None and nm in tr:
                row["truth"] = tr[nm]
                row["rel_error"] = (e - tr[nm]) / tr[nm] if tr[nm] != 0 else None
        elif tr is not None and nm in tr:
            row["truth"] = tr[nm]
        rows.append(row)
    return rows


def combination_rows(result, truth=None) -> list:
    ident = getattr(result, "identifiability", None) or {}
    tr = _truth_dict(truth)
    out = []
    for g in ident.get("groups", []):
        for c in g.get("combinations", []):
            row = {"members": g["members"], "expression": c["expression"], "weights": c["weights"],
                   "informed": c.get("informed", True), "posterior_over_prior": c.get("posterior_over_prior"),
                   "note": g.get("note", ""), "estimate": None, "std": None, "ci95": None,
                   "truth": None, "rel_error": None}
            if row["informed"]:
                e, s = c["estimate"], c["std"]
                row.update(estimate=e, std=s, ci95=[e - Z95 * s, e + Z95 * s])
            if tr is not None and all(n in tr for n in c["weights"]):
                t = sum(w * tr[n] for n, w in c["weights"].items())
                row["truth"] = t
                if row["estimate"] is not None and t != 0:
                    row["rel_error"] = (row["estimate"] - t) / t
            out.append(row)
    return out


def _coef_table(rows, with_truth) -> list:
    head = "| coefficient | unit | estimate | std | 95% interval | post./prior std | status |"
    sep = "|---|---|---:|---:|---|---:|---|"
    if with_truth:
        head += " truth | rel. error |"
        sep += "---:|---:|"
    lines = [head, sep]
    for r in rows:
        if r["status"] == "identified":
            est, sd = _num(r["estimate"]), _num(r["std"], "{:.3g}")
            ci = "—" if r["ci95"] is None else f"[{r['ci95'][0]:.5g}, {r['ci95'][1]:.5g}]"
        elif r["status"] == "combination":
            est, sd, ci = "in combination", "—", "—"
        else:
            est, sd, ci = "not identified", "—", "—"
        line = (f"| {r['name']} | {r['unit']} | {est} | {sd} | {ci} | {_num(r['posterior_over_prior'], '{:.3f}')} "
                f"| {r['status']} |")
        if with_truth:
            rel = "—" if r["rel_error"] is None else f"{100 * r['rel_error']:+.3f}%"
            line += f" {_num(r['truth'])} | {rel} |"
        lines.append(line)
    return lines


def _combo_table(rows, with_truth) -> list:
    if not rows:
        return ["No structurally confounded group: every coefficient is judged on its own."]
    head = "| identifiable combination | estimate | std | 95% interval | post./prior std | why confounded |"
    sep = "|---|---:|---:|---|---:|---|"
    if with_truth:
        head += " truth | rel. error |"
        sep += "---:|---:|"
    lines = [head, sep]
    for r in rows:
        if r["estimate"] is None:
            est, sd, ci = "not informed", "—", "—"
        else:
            est, sd = _num(r["estimate"]), _num(r["std"], "{:.3g}")
            ci = f"[{r['ci95'][0]:.5g}, {r['ci95'][1]:.5g}]"
        line = (f"| {r['expression']} | {est} | {sd} | {ci} | {_num(r['posterior_over_prior'], '{:.3f}')} "
                f"| {r['note']} |")
        if with_truth:
            rel = "—" if r["rel_error"] is None else f"{100 * r['rel_error']:+.3f}%"
            line += f" {_num(r['truth'])} | {rel} |"
        lines.append(line)
    return lines


def _figures(validation, figures_dir: Path, md_dir: Path) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figures_dir.mkdir(parents=True, exist_ok=True)
    out = []
    ref_name = "truth" if validation.get("reference") == "truth" else "measured"
    for k, tr in enumerate(validation.get("trials", [])):
        s = tr.get("series")
        if not s:
            continue
        t = np.asarray(s["t"])
        ref = s.get("truth") or s["log"]
        idl = s.get("closed_loop")
        fig, ax = plt.subplots(2, 2, figsize=(11, 7))
        a = ax[0, 0]
        a.plot(t, np.degrees(ref["psi"]), "k-", lw=1.5, label=ref_name)
        if idl is not None:
            a.plot(t, np.degrees(idl["psi"]), "r--", lw=1.2, label="identified (closed loop)")
        if s.get("open_loop") is not None:
            a.plot(t, np.degrees(s["open_loop"]["psi"]), "b:", lw=1.2, label="identified (logged controls)")
        a.plot(t, np.degrees(s["rudder_log"]), color="0.6", lw=0.8, label="rudder (log) [deg]")
        a.set_xlabel("t [s]"); a.set_ylabel("heading [deg]"); a.legend(fontsize=7); a.grid(alpha=0.3)
        a = ax[0, 1]
        if ref.get("x") is not None:
            a.plot(ref["y"], ref["x"], "k-", lw=1.5, label=ref_name)
        if idl is not None:
            a.plot(idl["y"], idl["x"], "r--", lw=1.2, label="identified (closed loop)")
        if s.get("open_loop") is not None:
            a.plot(s["open_loop"]["y"], s["open_loop"]["x"], "b:", lw=1.2, label="identified (logged controls)")
        a.set_xlabel("east [m]"); a.set_ylabel("north [m]"); a.set_aspect("equal", "datalim")
        a.legend(fontsize=7); a.grid(alpha=0.3)
        a = ax[1, 0]
        if ref.get("u") is not None:
            a.plot(t, np.hypot(ref["u"], ref["v"]) / KNOT, "k-", lw=1.5, label=ref_name)
        if idl is not None:
            a.plot(t, np.hypot(idl["u"], idl["v"]) / KNOT, "r--", lw=1.2, label="identified (closed loop)")
        a.set_xlabel("t [s]"); a.set_ylabel("speed [kn]"); a.legend(fontsize=7); a.grid(alpha=0.3)
        a = ax[1, 1]
        if ref.get("r") is not None:
            a.plot(t, np.degrees(ref["r"]), "k-", lw=1.5, label=ref_name)
        if idl is not None:
            a.plot(t, np.degrees(idl["r"]), "r--", lw=1.2, label="identified (closed loop)")
        a.set_xlabel("t [s]"); a.set_ylabel("yaw rate [deg/s]"); a.legend(fontsize=7); a.grid(alpha=0.3)
        which = "held-out" if validation.get("held_out", True) else "fitted"
        fig.suptitle(f"{which} {tr['name']}: identified model against {ref_name}")
        fig.tight_layout()
        fn = figures_dir / f"validation_{k + 1}_{''.join(c if c.isalnum() else '_' for c in tr['name'])}.png"
        fig.savefig(fn, dpi=90)
        plt.close(fig)
        try:
            rel = fn.relative_to(md_dir)
        except ValueError:
            rel = fn
        out.append((tr["name"], str(rel)))
    return out


def _validation_md(validation, figs) -> list:
    ref = validation.get("reference", "log")
    col = "held-out trial" if validation.get("held_out", True) else "fitted trial"
    lines = [] if validation.get("held_out", True) else [
        "**None of the trials was held out**: these are the trials the model was fitted to, so this "
        "shows how well it reproduces them, not how well it predicts a manoeuvre it has not seen. "
        "Hold trials out of the fit to validate on them (`held_out_trial_ids` of the service, "
        "`acv-ident validate`).", ""]
    lines += [f"Reference: {'the truth model flown the same way' if ref == 'truth' else 'the measured logs'}. "
             "Closed loop: the manoeuvre flown again by the identified model (the zig-zag reverses on its "
             "own heading); open loop: the identified model through the logged controls.", "",
             f"| {col} | run | heading rms / max [deg] | speed rms / max [m/s] | track rms / max [m] |",
             "|---|---|---|---|---|"]
    for tr in validation.get("trials", []):
        for run in ("closed_loop", "open_loop"):
            e = tr.get(run)
            if not e:
                continue
            if "diverged" in e:
                lines.append(f"| {tr['name']} | {run.replace('_', ' ')} | diverged: {e['diverged']} | | |")
                continue
            lines.append(f"| {tr['name']} | {run.replace('_', ' ')} | {_num(e.get('heading_rms_deg'), '{:.3f}')} / "
                         f"{_num(e.get('heading_max_deg'), '{:.3f}')} | {_num(e.get('speed_rms_mps'), '{:.3f}')} / "
                         f"{_num(e.get('speed_max_mps'), '{:.3f}')} | {_num(e.get('track_rms_m'), '{:.2f}')} / "
                         f"{_num(e.get('track_max_m'), '{:.2f}')} |")
    for tr in validation.get("trials", []):
        if tr.get("speed_reference"):
            lines += ["", f"{tr['name']}: speed reference is {tr['speed_reference']}."]
        if tr.get("gaps"):
            lines += ["", f"{tr['name']}: {tr['gaps']}."]
        if tr.get("outlier_note"):
            lines += ["", f"{tr['name']}: {tr['outlier_note']}."]
    lines += ["", f"| {col} | metric | identified | reference | difference | relative |",
              "|---|---|---:|---:|---:|---:|"]
    for tr in validation.get("trials", []):
        for k, c in ((tr.get("metrics") or {}).get("compare") or {}).items():
            rel = "—" if c.get("relative") is None else f"{100 * c['relative']:+.2f}%"
            lines.append(f"| {tr['name']} | {k} | {c['identified']:.4g} | {c['reference']:.4g} | "
                         f"{c['difference']:+.4g} | {rel} |")
    for name, path in figs:
        lines += ["", f"![{name}]({path})"]
    return lines


SHOWN_P = 0.995      # the design table lists the coefficients less likely than this to meet their bar


def _design_md(design) -> list:
    """The design probability (ident.accuracy.design, computed by the analysis stage of identify)."""
    if not design:
        return []
    from .accuracy import design_text
    lines = ["## Design: the chance of meeting 3 % / 15 %", "", design_text(design), "",
             "An efficient estimator's errors are Gaussian with the analysis' covariance; the chance is that every "
             "identified coefficient is within its bar at once (" + design.get("method", "") + "). The bound "
             "\"with prior\" is the analysis' posterior std (the estimators use the prior), \"prior-free\" the "
             "inverse Fisher information alone (ident.accuracy.prior_free_cov). Stds in % of the estimate.", ""]
    rows = [(n, c) for n, c in design.get("coefficients", {}).items() if c["p"] < SHOWN_P]
    if rows:
        lines += ["| identified coefficient | bar | std with prior | prior-free bound | P(within its bar) |",
                  "|---|---:|---:|---:|---:|"]
        for n, c in sorted(rows, key=lambda nc: nc[1]["p"]):
            v = abs(c["value"]) or float("nan")
            pf = "—" if c.get("prior_free_std") is None else f"{100 * c['prior_free_std'] / v:.2f}%"
            lines.append(f"| {n} | {100 * c['bar']:g}% | {100 * c['std'] / v:.2f}% | {pf} | {100 * c['p']:.1f}% |")
        lines.append("")
    lines.append(f"The other identified coefficients are within their bar with a chance of at least "
                 f"{100 * SHOWN_P:g} % each." if len(rows) < len(design.get("coefficients", {})) else "")
    return lines + [""]


def _advice_md(advice) -> list:
    if not advice:
        return []
    lines = ["## Experiment advice", "", advice.get("summary", ""), ""]
    cands = advice.get("candidates", [])
    if cands:
        lines += ["Per candidate: how many of the given trials' unresolved directions it alone informs to "
                  "s >= 3.2 (prior units: posterior/prior <= 0.3 along that direction), the least information "
                  "it adds to any of them, the net number of coefficient statuses improved when it is added, and "
                  "the design probability with it (ident.accuracy: the chance that an efficient estimator meets "
                  "3 % / 15 % on every coefficient identified with it).", "",
                  "| candidate trial | unresolved directions informed | least information on them | statuses improved "
                  "| design probability with it |",
                  "|---|---:|---:|---:|---:|"]
        for c in cands:
            dp = c.get("design_probability")
            lines.append(f"| {c['name']} | {c['resolved']} / {c['unresolved']} | {c['min_gain']:.3g} | "
                         f"{c.get('changed', '—')} | {'—' if dp is None else f'{100 * dp:.1f}%'} |")
    demo = advice.get("demonstration")
    if demo:
        lines += ["", f"Demonstration: adding **{demo['trial']}** to the trials.", "",
                  "| coefficient | status before | status after | post./prior before | after |",
                  "|---|---|---|---:|---:|"]
        for r in demo["rows"]:
            if r["before"] != r["after"] or r.get("show"):
                lines.append(f"| {r['name']} | {r['before']} | {r['after']} | {r['ratio_before']:.3f} | "
                             f"{r['ratio_after']:.3f} |")
    return lines + [""]


def _compare_md(result, others, truth) -> tuple[list, list]:
    """Side-by-side estimates of several methods on the same data (identified coefficients of the
    main result; combinations and not-identified ones show no value)."""
    status = (getattr(result, "identifiability", None) or {}).get("status", {})
    res_all = [result] + list(others)
    head = "| coefficient | " + " | ".join(f"{r.method} estimate (std)" for r in res_all)
    head += (" | truth |" if truth is not None else " |")
    lines = [head, "|---|" + "---:|" * (len(res_all) + (truth is not None))]
    rows = []
    tr = _truth_dict(truth)
    for n in result.free:
        vals = []
        for r in res_all:
            k = list(r.names).index(n) if n in r.names else None
            vals.append(None if k is None or status.get(n) != "identified"
                        else (float(r.theta[k]), float(r.std[k])))
        rows.append({"name": n, "status": status.get(n), "methods": {r.method: v for r, v in zip(res_all, vals)}})
        cells = [("—" if v is None else f"{v[0]:.5g} ({v[1]:.2g})") for v in vals]
        if truth is not None:
            cells.append(_num(tr.get(n)))
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    times = ", ".join(f"{r.method} {getattr(r, 'elapsed_s', 0.0):.1f} s" for r in res_all)
    return ["## Methods side by side on the same data", "", f"Time: {times}.", ""] + lines + [""], rows


_UNITS = {"u": ("m/s", 1.0), "v": ("m/s", 1.0), "r": ("deg/s", 180.0 / math.pi), "psi": ("deg", 180.0 / math.pi),
          "x": ("m", 1.0), "y": ("m", 1.0)}


def online_rows(result, online: dict) -> list:
    """The online estimate against this (batch) one, per coefficient both give: name, online
    value and std, batch value and std (None where the batch does not identify it: the report
    shows no value there), and the difference in stds, (online - batch) / std_batch (the two use
    the same data: where they agree it is well under 1)."""
    rows = coefficient_rows(result)
    by = {r["name"]: r for r in rows}
    out = []
    for n, o in (online.get("coefficients") or {}).items():
        r = by.get(n)
        if r is None:
            continue
        b, sb = r.get("estimate"), r.get("std")
        d = None
        if b is not None and sb is not None:
            d = (float(o["value"]) - float(b)) / float(sb) if float(sb) > 0 else None
        out.append({"name": n, "online": float(o["value"]), "online_std": float(o["std"]), "batch": b,
                    "batch_std": sb, "status": r["status"], "difference_in_std": d})
    return out


def _online_md(online: dict, rows: list) -> list:
    lines = ["## Online estimate against this one", "",
             f"The live stream {online.get('stream_id', '?')}'s estimate at t = {float(online.get('t_s') or 0):.1f} s "
             f"({online.get('samples', '?')} samples) against this batch estimate on its stored trial. Difference in "
             "stds: (online - batch) / batch std; a batch value is shown only where the "
             "batch identifies the coefficient.", "",
             "| coefficient | online value ± std | batch value ± std | difference in stds |", "|---|---|---|---|"]
    for r in rows:
        batch = (f"{_num(r['batch'])} ± {_num(r['batch_std'], '{:.2g}')}" if r["batch"] is not None
                 else ("in combination" if r["status"] == "combination" else r["status"]))
        diff = f"{r['difference_in_std']:+.2f}" if r["difference_in_std"] is not None else "—"
        lines.append(f"| {r['name']} | {_num(r['online'])} ± {_num(r['online_std'], '{:.2g}')} | {batch} | {diff} |")
    return lines


def _noise_md(result) -> list:
    """One line: the measurement noise std the method used per channel the trials log, and where
    it came from."""
    extra = getattr(result, "extra", None) or {}
    noise = extra.get("noise")
    opts = getattr(result, "options", None) or {}
    if noise:
        used, how = noise["used"], "estimated from the trials (ident.noise)"
        if noise.get("given"):
            how += "; given: " + ", ".join(sorted(noise["given"]))
    else:
        from .options import DEFAULT_MEAS_STD
        used, how = {**DEFAULT_MEAS_STD, **(opts.get("meas_std") or {})}, "given (options meas_std, else the defaults)"
    logged = {c for tr in (getattr(result, "trials", None) or []) for c in (tr.get("channels") or [])}
    chans = [c for c in ("u", "v", "r", "psi", "x", "y") if c in used and (not logged or c in logged)]
    vals = ", ".join(f"{c} {used[c] * _UNITS[c][1]:.3g} {_UNITS[c][0]}" for c in chans)
    return [f"Measurement noise std, {how}: {vals}.", ""]


def _trials_md(result) -> list:
    """The fitted trials: samples, duration and channels; a channel logged at a lower rate than
    the rows shows its own number of samples and rate."""
    trials = getattr(result, "trials", None) or []
    if not trials:
        return []
    out = ["## Trials fitted", "", "| trial | samples | duration [s] | channels |", "|---|---|---|---|"]
    for tr in trials:
        n, dur, cs = tr.get("samples", 0), tr.get("duration_s", 0.0), tr.get("channel_samples") or {}
        parts = []
        for c in tr.get("channels", []):
            k = cs.get(c, n)
            parts.append(c if k >= n else f"{c} ({k} samples, about {(k - 1) / dur:.3g} Hz)" if dur > 0 else c)
        out.append(f"| {tr.get('name', '?')} | {n} | {dur:.1f} | {', '.join(parts)} |")
    return out


def write_report(result, out_md, out_json=None, figures_dir=None, validation=None, truth=None,
                 advice=None, title: str = "Identification report", notes: list | None = None,
                 compare: list | None = None, online: dict | None = None) -> dict:
    """Write the report (markdown; JSON and figures when asked); returns the JSON-able dict.
    ``compare``: other results on the same data (e.g. the other methods), shown side by side;
    ``online``: a live stream's estimate ({"stream_id", "t_s", "samples", "coefficients": {name:
    {"value", "std"}}}) compared with this one, coefficient by coefficient (``online_rows``)."""
    out_md = Path(out_md)
    rows = coefficient_rows(result, truth)
    combos = combination_rows(result, truth)
    ident = getattr(result, "identifiability", None) or {}
    with_truth = truth is not None
    counts = {s: sum(r["status"] == s for r in rows) for s in ("identified", "combination", "not identified")}
    md = [f"# {title}", "",
          f"Method: **{getattr(result, 'method', '?')}**; model structure `{result.model.structure}`; "
          f"{len(rows)} free coefficients: {counts['identified']} identified, {counts['combination']} only "
          f"in combination, {counts['not identified']} not identified.", ""]
    md += _noise_md(result)
    for w in list(getattr(result, "warnings", []) or []) + list(ident.get("notes", [])):
        md.append(f"- warning: {w}")
    for n in notes or []:
        md.append(f"- {n}")
    md += [""] + _trials_md(result)
    cal = ((getattr(result, "extra", None) or {}).get("oe") or {}).get("calibration") or {}
    if cal:
        md += ["", "## Sensor calibration (output error)", "",
               "Fitted with the coefficients, shared by the trials (option calibrate; prior 0 +- 10 m, 0 +- 2 deg):", ""]
        if "gnss_fwd_m" in cal:
            md.append(f"- GNSS antenna: {cal['gnss_fwd_m']:.3g} +- {cal['gnss_fwd_m_std']:.2g} m forward, "
                      f"{cal['gnss_stbd_m']:.3g} +- {cal['gnss_stbd_m_std']:.2g} m to starboard of the CG "
                      "(write it in the logs as `# gnss_offset_m:` to fly it with every method)")
        if "heading_bias_rad" in cal:
            md.append(f"- heading bias: the compass reads {math.degrees(cal['heading_bias_rad']):.3g} +- "
                      f"{math.degrees(cal['heading_bias_rad_std']):.2g} deg more than the heading")
    md += ["", "## Coefficients (shaped like the seed's Table 1)", "",
           "Estimate and standard deviation from the method; the 95% interval is estimate ± 1.96 std; "
           "post./prior std is the linearised posterior over prior standard deviation from the trials' "
           "Fisher information (about 1: the data does not inform the coefficient).", ""]
    md += _coef_table(rows, with_truth)
    md += ["", "## Identifiable combinations of confounded coefficients", ""]
    md += _combo_table(combos, with_truth)
    if ident:
        sv = ident.get("singular_values", [])
        cv = ident.get("collinearity_values", [])
        md += ["", "## Identifiability", "",
               f"Channels used: {', '.join(ident.get('channels', []))}; {ident.get('n_samples', '?')} samples. "
               + ("Each trial's initial state is unknown (fitted as the estimators do) and marginalised out. "
                  if ident.get("initial_state", "estimated") == "estimated" else
                  "Each trial's initial state is taken as known (its first sample). ")
               + f"A coefficient or combination counts as identified when its posterior/prior std is at most "
               f"{ident.get('r_max', '?')}; a direction is structurally unresolved when the unit-column "
               f"sensitivity's singular value is below {ident.get('collinear_threshold', '?')}.", "",
               "Singular values of the whitened, prior-scaled sensitivity (information in prior units): "
               + ", ".join(f"{v:.3g}" for v in sv), "",
               "Singular values of the unit-column sensitivity (collinearity): " + ", ".join(f"{v:.3g}" for v in cv),
               ""]
        for g in ident.get("groups", []):
            ex = "; ".join(c["expression"] for c in g.get("combinations", [])) or "none"
            md.append(f"- confounded: {', '.join(g['members'])}: {g.get('note', '')}; identifiable: {ex}"
                      + ("" if g.get("informed", True) else " (but not informed by these trials)"))
        md += [""] + _design_md(ident.get("design"))
    compare_rows = None
    if compare:
        cm, compare_rows = _compare_md(result, compare, truth)
        md += [""] + cm
    online_cmp = None
    if online:
        online_cmp = online_rows(result, online)
        md += [""] + _online_md(online, online_cmp)
    md += [""] + _advice_md(advice)
    figs = []
    if validation:
        if figures_dir is not None:
            figs = _figures(validation, Path(figures_dir), out_md.parent)
        heading = ("Validation on held-out manoeuvres" if validation.get("held_out", True)
                   else "Validation on the fitted trials (none held out)")
        md += [f"## {heading}", ""] + _validation_md(validation, figs) + [""]
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text("\n".join(md) + "\n")
    from .validate import strip_series
    doc = {"title": title, "method": getattr(result, "method", None), "structure": result.model.structure,
           "coefficients": rows, "combinations": combos, "counts": counts,
           "warnings": list(getattr(result, "warnings", []) or []),
           "noise": (getattr(result, "extra", None) or {}).get("noise"),
           "trials": list(getattr(result, "trials", None) or []),
           "identifiability": {k: v for k, v in ident.items() if k not in ("singular_vectors", "correlation")},
           "advice": advice, "validation": strip_series(validation) if validation else None,
           "compare": compare_rows, "online": online_cmp,
           "figures": [p for _, p in figs]}
    doc = _jsonable(doc)
    if out_json is not None:
        Path(out_json).parent.mkdir(parents=True, exist_ok=True)
        Path(out_json).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return doc


