"""invlight: differentiable spherical-harmonic lighting (Ramamoorthi & Hanrahan 2001) in JAX.

Modules by concept, their public functions re-exported here:

- forward model: ``sh`` (``sh_basis``, Â_l), ``irradiance`` (``irradiance``, ``irradiance_matrix``,
  ``shade``), ``frames`` (``rotate_coefficients``, ``change_frame``), ``convert``;
- environment maps: ``envmap`` (formats, directions, solid angles, resampling) and
  ``prefiltering`` (``prefilter``, irradiance maps, the brute-force reference, error analysis);
- colour maths: ``color`` (the sRGB transfer function, tone mapping);
- files: ``io`` (images EXR/HDR/PFM/PNG/JPEG/TIFF, normal maps, coefficient files, environment
  maps, meshes, camera files, depth maps, fit datasets);
- cameras: ``cameras`` (``PinholeCamera``: intrinsics, OpenCV extrinsics and distortion);
- objects: ``geometry`` (look-at cameras, normals by ray casting), ``capture`` (normals of a real
  capture: mesh and cameras, depth maps, a ball), ``transfer`` (cast-shadow transfer vectors),
  ``render``, ``sensor``, ``synth``;
- the inverse problem: ``fit`` (``fit_lighting``);
- the viewer page: ``viewer`` (``write_viewer``: one self-contained WebGL HTML file).

The names re-exported here are listed once, in ``__init__.pyi``; each loads with its module on
first use (lazy_loader, scikit-image's), so ``import invlight`` and the command line start fast.

Conventions (frames, coefficient order, pixel values, cameras, files): docs/conventions.md.
The package map and its import rules: docs/architecture.md.
"""

__version__ = "0.1.0"

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
