"""Model files: JSON with name, structure, coefficients (SI), units, constants, provenance.

    {"name": ..., "structure": "mmg-3dof-v1", "coefficients": {"X_Au": ..., ...},
     "units": {"X_Au": "N s/m", ...}, "constants": {"mass": ..., "propulsion": {...}},
     "provenance": {...}}

A physics-model file has structure "lcac-physics-v1" and its parameters in "constants".
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from . import mmg, physics

DEFAULT_MODEL_PATH = Path(__file__).parent / "data" / "default_mmg.json"


class ModelFileError(ValueError):
    pass


def model_to_dict(model, provenance: dict | None = None, name: str | None = None) -> dict:
    d = {"name": name or model.name, **model.to_dict()}
    if d["structure"] in mmg.STRUCTURES:
        d["units"] = mmg.coefficient_units(d["structure"])
    d["provenance"] = provenance or {}
    return d


def model_from_dict(d: Any):
    if not isinstance(d, dict):
        raise ModelFileError("a model file must be a JSON object")
    structure = d.get("structure")
    name = str(d.get("name", structure))
    try:
        if structure in mmg.STRUCTURES:
            co = d.get("coefficients")
            if not isinstance(co, dict):
                raise ModelFileError("'coefficients' must be an object of name: value")
            for k, v in co.items():
                if not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ModelFileError(f"coefficient {k!r} must be a finite number, got {v!r}")
            return mmg.MMGModel(co, mmg.MMGConstants.from_dict(d.get("constants", {})), name=name,
                                structure=structure)
        if structure == physics.STRUCTURE:
            return physics.PhysicsModel(physics.PhysicsParams.from_dict(d.get("constants", {})), name=name)
    except (TypeError, ValueError) as e:
        if isinstance(e, ModelFileError):
            raise
        raise ModelFileError(str(e)) from e
    known = ", ".join([*mmg.STRUCTURES, physics.STRUCTURE])
    raise ModelFileError(f"unknown model structure {structure!r}; known: {known}")


def load_model(path: str | Path):
    try:
        d = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ModelFileError(f"{path}: not valid JSON ({e})") from e
    except OSError as e:
        raise ModelFileError(f"{path}: cannot read the model file ({e.strerror or e})") from e
    except UnicodeDecodeError as e:
        raise ModelFileError(f"{path}: not a text file ({e.reason} at byte {e.start})") from e
    return model_from_dict(d)


def save_model(model, path: str | Path, provenance: dict | None = None) -> dict:
    d = model_to_dict(model, provenance)
    Path(path).write_text(json.dumps(d, indent=2) + "\n")
    return d


def default_model():
    """The default MMG model (sim/data/default_mmg.json)."""
    return load_model(DEFAULT_MODEL_PATH)


def load_named(spec: str):
    """'physics' -> the physics model; 'mmg' -> the default MMG file; else a path."""
    if spec == "physics":
        return physics.PhysicsModel()
    if spec == "mmg":
        return default_model()
    return load_model(spec)
