"""Export an MMG model file as an FMI 2.0 co-simulation FMU (``acv-ident export-fmu``,
``GET /api/models/{id}/fmu``).

The FMU holds
- ``modelDescription.xml`` (ident.fmu_description): the outputs x_m .. drift_deg, the inputs
  rudder_deg .. wind_from_deg, the initial state x0_m .. r0_degps, the internal step rk4_step_s
  and one parameter per coefficient, named as in the model file, with its unit and its term
  (ident.fmu_variables);
- ``sources/<id>.c`` (ident.fmu_source): the model's equations, generated from sim.mmg's term
  table through ident.ekf's generated forces, fixed-step RK4 in ``fmi2DoStep`` and the FMI 2.0
  API; it compiles alone with any C99 compiler (``-lm``), for the platforms that have no binary;
- ``binaries/linux64/<id>.so``: that file compiled here at export time (``$CC``, else ``cc``,
  else ``gcc``).  Without a compiler the export fails (``CompilerError``) unless
  ``sources_only`` is asked for, which ships the sources alone;
- ``resources/model.json``: the model file it was made from.

No Python at run time.  The same model file gives the same FMU, byte for byte, with the same
compiler: fixed zip timestamps and order, no generation date, a GUID hashed from the model.
A model file that is not a complete MMG model (a missing or non-finite coefficient, an unknown
one, constants that make the equations singular) raises ``FMUExportError`` naming what is wrong.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from sim import mmg
from sim.modelfile import ModelFileError, model_from_dict

from .fmu_description import model_description
from .fmu_source import c_source
from .fmu_variables import variables

GENERATOR = "ident.fmu 1"            # part of the GUID: a change of the generated code changes it
COMPILE_TIMEOUT_S = 120.0            # one gcc -O2 of the file takes about a second here
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)    # the earliest date a zip entry can hold: no build time in the file
_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-fvisibility=hidden")


class FMUExportError(ValueError):
    """The model file cannot be made into an FMU (the message says what and where)."""


class CompilerError(RuntimeError):
    """No C compiler, or it failed on the generated source."""


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_model_file(d) -> mmg.MMGModel:
    """The MMG model of a model file, or FMUExportError naming the first problem."""
    if not isinstance(d, dict):
        raise FMUExportError("a model file must be a JSON object")
    structure = d.get("structure")
    if structure not in mmg.STRUCTURES:
        raise FMUExportError(f"structure {structure!r} cannot be exported: an FMU is made from the term table of an "
                             f"MMG model (structures {', '.join(sorted(mmg.STRUCTURES))})")
    co = d.get("coefficients")
    if not isinstance(co, dict):
        raise FMUExportError("'coefficients' must be an object of name: value")
    names = [t.name for t in mmg.STRUCTURES[structure]]
    missing = [n for n in names if n not in co]
    if missing:
        raise FMUExportError(f"missing coefficient(s) {', '.join(missing)}: the FMU of structure {structure} needs "
                             f"every one of its {len(names)} coefficients in 'coefficients'")
    unknown = sorted(set(co) - set(names))
    if unknown:
        raise FMUExportError(f"unknown coefficient(s) {', '.join(unknown)} for structure {structure}")
    for n in names:
        if not _finite(co[n]):
            raise FMUExportError(f"coefficient {n!r} must be a finite number, got {co[n]!r}")
    if "name" in d and not isinstance(d["name"], str):
        raise FMUExportError("'name' must be a string")
    constants = d.get("constants", {})
    if not isinstance(constants, dict) or not isinstance(constants.get("propulsion", {}), dict):
        raise FMUExportError("'constants' (and its 'propulsion') must be an object of name: value")
    for where, group in (("constants", constants), ("constants.propulsion", constants.get("propulsion", {}))):
        for k, v in group.items():
            if k != "propulsion" and not _finite(v):
                raise FMUExportError(f"{where}.{k} must be a finite number, got {v!r}")
    try:
        model = model_from_dict(d)
    except ModelFileError as e:
        raise FMUExportError(str(e)) from e
    c, p = model.constants, model.constants.propulsion
    for label, value in (("mass + m_x", c.mass + c.m_x), ("mass + m_y", c.mass + c.m_y), ("Iz + J_z", c.Iz + c.J_z),
                         ("propulsion.V0", p.V0), ("propulsion.rho_a", p.rho_a), ("propulsion.A_d", p.A_d)):
        if not value > 0.0:
            raise FMUExportError(f"constants: {label} must be positive (the equations divide by it), got {value!r}")
    return model


def model_identifier(name: str) -> str:
    """A C identifier for the FMU's binary and functions' file, from the model's name."""
    s = re.sub(r"[^A-Za-z0-9_]+", "_", name or "").strip("_")[:48]
    return "acv_" + (s or "model")


def _guid(model: mmg.MMGModel, name: str) -> str:
    text = json.dumps({"generator": GENERATOR, "name": name, **model.to_dict()}, sort_keys=True)
    h = hashlib.sha256(text.encode()).hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}" + "}"


def _tool() -> str:
    try:
        from importlib.metadata import version
        v = version("acv-trainer")
    except Exception:  # noqa: BLE001 (not installed: a checkout on sys.path)
        v = "0.1.0"
    return f"acv-trainer {v} ({GENERATOR})"


def find_compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc) or (cc if os.path.isfile(cc) and os.access(cc, os.X_OK) else None)
    return shutil.which("cc") or shutil.which("gcc")


def compile_shared(source: str, identifier: str, cc: str | None = None) -> bytes:
    """The linux64 shared library of ``source`` (CompilerError without a compiler or on failure)."""
    cc = cc or find_compiler()
    if not cc:
        raise CompilerError("no C compiler found (set CC, or install gcc): the FMU's linux64 binary is compiled at "
                            "export time; export with --sources-only to ship the C sources without it")
    with tempfile.TemporaryDirectory(prefix="acv-fmu-") as tmp:
        src, out = Path(tmp) / f"{identifier}.c", Path(tmp) / f"{identifier}.so"
        src.write_text(source)
        try:
            r = subprocess.run([cc, *_CFLAGS, "-o", out.name, src.name, "-lm"], cwd=tmp, capture_output=True,
                               text=True, timeout=COMPILE_TIMEOUT_S)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise CompilerError(f"the C compiler {cc} could not be run: {e}") from e
        if r.returncode != 0 or not out.exists():
            raise CompilerError(f"the C compiler {cc} failed on the generated source (exit {r.returncode}): "
                                f"{(r.stderr or r.stdout).strip()[:2000]}")
        return out.read_bytes()


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name in sorted(files):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3                                     # Unix: the mode below is read
            info.external_attr = (0o755 if name.endswith(".so") else 0o644) << 16
            z.writestr(info, files[name])
    return buf.getvalue()


def build_fmu(model_file: dict, *, sources_only: bool = False, cc: str | None = None) -> bytes:
    """The FMU (zip bytes) of a model file (a dict as sim.modelfile reads it)."""
    model = check_model_file(model_file)
    name = model_file.get("name") or model.structure
    ident = model_identifier(name)
    guid = _guid(model, name)
    vs = variables(model.structure, model.coefficients)
    title = f"FMU of the ACV model {name!r} ({model.structure})"
    src = c_source(model, vs, guid, title)
    xml = model_description(vs, model_name=name, identifier=ident, guid=guid, tool=_tool(),
                            description=f"{title}: 3-DOF craft motion, fixed-step RK4", source_file=f"{ident}.c")
    files = {"modelDescription.xml": xml.encode(), f"sources/{ident}.c": src.encode(),
             "resources/model.json": (json.dumps(model_file, indent=2, sort_keys=True) + "\n").encode()}
    if not sources_only:
        files[f"binaries/linux64/{ident}.so"] = compile_shared(src, ident, cc)
    return _zip(files)


def export_fmu(model_file: dict, path: str | Path, **kw) -> int:
    """Write the FMU of ``model_file`` to ``path``; its size in bytes."""
    data = build_fmu(model_file, **kw)
    Path(path).write_bytes(data)
    return len(data)
