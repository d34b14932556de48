"""Mesh files, through trimesh: reading any mesh trimesh reads, writing coloured PLY/GLB.

The colour side of a shaded mesh (exposure, sRGB or linear 8-bit codes) is
:func:`invlight.geometry.export_shaded_mesh`'s; this module only reads and writes files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from invlight.errors import InvlightError
from invlight.io._files import atomic_write, check_readable
from invlight.vocabulary import MESH_OUTPUT_SUFFIXES  # the suffixes write_mesh writes

__all__ = ["MESH_OUTPUT_SUFFIXES", "load_mesh", "check_mesh_output", "write_mesh"]



def load_mesh(path):
    """Read a mesh file with trimesh (OBJ, PLY, STL, GLB/GLTF, OFF, ...), scenes merged into one mesh.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    trimesh.Trimesh

    Raises
    ------
    InvlightError
        The file is missing, not a mesh trimesh reads, or has no faces.
    """
    import trimesh

    path = check_readable(path, "a mesh file (OBJ, PLY, STL, GLB)")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as error:  # trimesh raises many types for unreadable files
        raise InvlightError(f"{path}: not a mesh file trimesh can read ({type(error).__name__}: {error})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InvlightError(f"{path}: contains no triangles")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InvlightError(f"{path}: has vertices that are NaN or Inf")
    return mesh


def check_mesh_output(path) -> Path:
    """``Path(path)`` if its suffix is one :func:`write_mesh` writes; else raise."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_OUTPUT_SUFFIXES:
        raise InvlightError(f"{path}: mesh output must end in .ply or .glb; got {suffix or 'no suffix'!r}")
    return path


def write_mesh(path, mesh) -> Path:
    """Write a trimesh mesh (with its vertex colours) as ``.ply`` or ``.glb``, atomically.

    Parameters
    ----------
    path : str or Path
        Ends in one of :data:`MESH_OUTPUT_SUFFIXES`.
    mesh : trimesh.Trimesh

    Returns
    -------
    Path
    """
    path = check_mesh_output(path)
    return atomic_write(path, mesh.export(file_type=path.suffix.lower()[1:]))
