"""The public names of ``invlight.interop``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
Type checkers and the API reference read the file as the package's stub (``X as X``: a
re-export). A new public name is one line here.
"""

# a coefficient file's lighting; each tool's file written and read back
from ._files import (
    export_lighting as export_lighting,
    import_lighting as import_lighting,
    export_text as export_text,
    world_coefficients as world_coefficients,
    world_lighting as world_lighting,
)
# each tool's frame, scaling, signs and layout
from ._conventions import (
    TARGETS as TARGETS,
    SHADER_TARGETS as SHADER_TARGETS,
    IMPORT_SOURCES as IMPORT_SOURCES,
    Target as Target,
    check_target as check_target,
    CONDON_SHORTLEY as CONDON_SHORTLEY,
    POLYNOMIAL_CONSTANTS as POLYNOMIAL_CONSTANTS,
    LUMINANCE as LUMINANCE,
    MAIN_LIGHT_KEYS as MAIN_LIGHT_KEYS,
    tool_values as tool_values,
    from_tool_values as from_tool_values,
    strongest_light as strongest_light,
    main_light_values as main_light_values,
    from_main_light_values as from_main_light_values,
)
# each tool's file, both directions
from ._formats import (
    BABYLON_HARMONICS as BABYLON_HARMONICS,
    BABYLON_POLYNOMIAL as BABYLON_POLYNOMIAL,
    UNITY_CONSTANTS as UNITY_CONSTANTS,
    GLTF_EXTENSION as GLTF_EXTENSION,
    SPECULAR_SIZE as SPECULAR_SIZE,
    irradiance_matrices as irradiance_matrices,
    specular_faces as specular_faces,
    rgbd_encode as rgbd_encode,
    detect_source as detect_source,
)
