"""Identification of the MMG model's coefficients from trial logs (numpy/scipy; uses sim).

``identify(trials, method="ekf"|"ls"|"oe", options=None, progress=None, cancel=None,
base_model=None) -> IdentificationResult``; errors ``IdentificationError``, ``Cancelled``.
"""
from .api import IdentifyOptions, identify
from .errors import Cancelled, IdentificationError
from .result import IdentificationResult

__all__ = ["identify", "IdentifyOptions", "IdentificationResult", "IdentificationError", "Cancelled"]
