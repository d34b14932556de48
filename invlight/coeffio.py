"""Deprecated alias of :mod:`invlight.io` (coefficient files).

Kept so that ``from invlight.coeffio import read_coefficients`` keeps working; new code imports
from :mod:`invlight.io`.
"""

from invlight.io import (
    COEFFICIENT_FORMAT,
    COEFFICIENT_FORMAT_VERSION,
    atomic_write,
    coefficients_document,
    load_npy,
    read_coefficients,
    write_coefficients,
)

FORMAT_NAME = COEFFICIENT_FORMAT
FORMAT_VERSION = COEFFICIENT_FORMAT_VERSION

__all__ = ["read_coefficients", "write_coefficients", "coefficients_document", "atomic_write"]
