"""Deprecated alias of :mod:`invlight.io` (reading a fit's dataset).

Kept so that ``from invlight.fitio import read_fit_inputs`` keeps working; new code imports
from :mod:`invlight.io`.
"""

from invlight.io import FitInputs, collect_image_paths, parse_albedo, read_fit_inputs, read_mask

__all__ = ["FitInputs", "collect_image_paths", "read_fit_inputs", "read_mask", "parse_albedo"]
