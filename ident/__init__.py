"""Identification of the MMG model's coefficients from trial logs (numpy/scipy; uses sim).

``identify(trials, method="ekf"|"ls"|"oe", options=None, progress=None, cancel=None,
base_model=None) -> IdentificationResult``; errors ``IdentificationError``, ``Cancelled``.

The names are imported on first use (PEP 562): ``import ident.identifiability`` or the CLI's
``validate`` do not load the options schema (pydantic) or the estimators.
"""
_LAZY = {"identify": ".api", "IdentifyOptions": ".options", "IdentificationResult": ".result",
         "IdentificationError": ".errors", "Cancelled": ".errors"}

__all__ = ["identify", "IdentifyOptions", "IdentificationResult", "IdentificationError", "Cancelled"]


def __getattr__(name):
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
