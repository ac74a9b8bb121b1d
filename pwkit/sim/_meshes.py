"""Render-speed mesh decimation for the robot models (cached on disk).

The Panda and Robotiq meshes hold ~190k triangles, which dominates software (llvmpipe) render
time. Meshes above ``max_faces`` are simplified by quadric decimation (Open3D) once and cached
under ``$PWKIT_CACHE/sim/meshes`` (default ``~/.cache/pwkit``); kinematics and collision
geometry are unaffected in any way that matters at 320x180.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from pwkit._io import atomic_path, cache_dir


def mesh_cache_dir() -> Path:
    """Where decimated meshes are cached: ``pwkit.utils.cache_dir("sim", "meshes")``."""
    return cache_dir("sim", "meshes")


def decimated(src: str | os.PathLike, max_faces: int) -> Path:
    """Path of a copy of mesh ``src`` with at most ``max_faces`` triangles (``src`` if smaller)."""
    src = Path(src)
    h = hashlib.sha1(src.read_bytes()).hexdigest()[:12]
    out = mesh_cache_dir() / f"{src.stem}-{h}-{max_faces}.obj"
    if out.exists():
        return out
    import open3d as o3d

    m = o3d.io.read_triangle_mesh(str(src))
    if len(m.triangles) <= max_faces:
        return src
    # UV seams split vertices; weld them first or the decimation tears the surface apart.
    m.triangle_uvs = o3d.utility.Vector2dVector()
    m.textures = []
    m.vertex_normals = o3d.utility.Vector3dVector()
    m.remove_duplicated_vertices()
    m.remove_degenerate_triangles()
    with _quiet_o3d(o3d):
        s = m.simplify_quadric_decimation(int(max_faces))
    s.remove_unreferenced_vertices()
    with atomic_path(out, keep_suffix=True) as tmp:
        try:
            o3d.io.write_triangle_mesh(
                str(tmp), s, write_triangle_uvs=False, write_vertex_colors=False, write_vertex_normals=False
            )
        finally:
            tmp.with_suffix(".mtl").unlink(missing_ok=True)
    return out


class _quiet_o3d:
    def __init__(self, o3d):
        self.o3d = o3d

    def __enter__(self):
        self.level = self.o3d.utility.get_verbosity_level()
        self.o3d.utility.set_verbosity_level(self.o3d.utility.VerbosityLevel.Error)

    def __exit__(self, *exc):
        self.o3d.utility.set_verbosity_level(self.level)
        return False


def decimate_spec_meshes(spec, *, max_faces: int = 3000) -> None:
    """Point every mesh of ``spec`` above ``max_faces`` triangles at a decimated copy.

    Without Open3D the original meshes are kept (slower software rendering, same geometry).
    """
    try:
        import open3d  # noqa: F401
    except ImportError:
        import warnings

        warnings.warn("open3d is not installed: robot meshes are not decimated (rendering is "
                      "slower); pip install open3d-cpu", stacklevel=2)
        return
    base = Path(spec.modelfiledir or ".")
    meshdir = spec.meshdir or ""
    for mesh in spec.meshes:
        if not mesh.file:
            continue
        p = Path(mesh.file)
        if not p.is_absolute():
            p = base / meshdir / p
        if p.suffix.lower() not in (".obj", ".stl"):
            continue
        mesh.file = str(decimated(p, max_faces))
