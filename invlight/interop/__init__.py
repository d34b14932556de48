"""Lighting out to the tools people use, and back: three.js, Babylon.js, glTF, Filament, Unity,
ARCore, ARKit, and GLSL/HLSL/WGSL shaders.

Each tool stores the nine RGB coefficients in its own frame, scaling, sign convention and layout
(docs/conventions.md, "Export conventions", with the file and line of each tool's source):

==========  =========  ===========================================  =====================
target      frame      stores                                       file
==========  =========  ===========================================  =====================
threejs     gltf       radiance L_lm                                LightProbe JSON, .js
babylon     unity      radiance, Condon–Shortley signs; E/π poly    JSON
gltf        gltf       irradiance Â_l L_lm, Condon–Shortley signs   .gltf, .glb
filament    gltf       E/π polynomial coefficients (pre-scaled)     cmgen ``sh.txt``
unity       unity      E/π polynomial (SphericalHarmonicsL2)        JSON (+ unity_SH*)
arcore      gltf       radiance, Condon–Shortley, RGB interleaved   JSON / 27 floats
                       (+ mainLightDirection, mainLightIntensity;
                       the harmonics then exclude the main light)
arkit       gltf       radiance, planar R[9] G[9] B[9]              JSON / 27 floats
                       (+ primaryLightDirection, primaryLightIntensity)
glsl, wgsl  gltf       eq-12 matrices M (E = [n,1]ᵀ M [n,1])        source
hlsl        unity      eq-12 matrices M                             source
==========  =========  ===========================================  =====================

Modules: ``_conventions`` (frames, scalings, layouts: the numbers), ``_formats`` (each tool's
file, both directions), ``_files`` (a coefficient file's world-frame lighting, a tool's file
written and read). Files are written atomically through :func:`invlight.io.atomic_write`. The
public names are listed once, in ``__init__.pyi``, and load on first use.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
