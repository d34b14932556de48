"""Geometry to normals: cameras, the analytic sphere, ray-cast meshes, per-vertex shading.

Every check compares against something computed another way: the sphere's silhouette and
depth from closed forms in the image plane, a box's normals from which coordinate of the hit
point touches its side, the analytic sphere for a ray-cast icosphere.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from invlight import geometry
from invlight.errors import InvlightError


def angles_degrees(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def image_plane(width, height, view_height):
    """Pixel-centre coordinates (u, v) in world units on an orthographic image plane."""
    half = view_height / 2
    u = (2 * (np.arange(width) + 0.5) / width - 1) * half * width / height
    v = (1 - 2 * (np.arange(height) + 0.5) / height) * half
    return np.meshgrid(u, v)


ORTHO = geometry.orthographic_camera((3.0, 0.0, 0.0), width=96, height=80, view_height=2.4)


def test_camera_basis_is_orthonormal_and_right_handed():
    camera = geometry.orthographic_camera((2.0, -1.0, 1.5), target=(0.1, 0.2, -0.1))
    right, up, forward = camera.basis()
    matrix = np.stack([right, up, forward])
    np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-12)
    # right = forward × up: a camera looking along −x with z up has image right = +y... check
    side = geometry.orthographic_camera((3.0, 0.0, 0.0)).basis()
    np.testing.assert_allclose(side[0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(side[1], [0.0, 0.0, 1.0], atol=1e-12)


def test_analytic_sphere_mask_is_the_disc_and_normals_are_radial():
    gbuffer = geometry.sphere_normals(ORTHO, radius=0.9)
    u, v = image_plane(96, 80, 2.4)
    # Camera at +x looking at the origin: image right = +y, image up = +z.
    disc = u * u + v * v < 0.9**2
    np.testing.assert_array_equal(gbuffer.mask, disc)
    normals = gbuffer.normals[disc]
    expected = np.stack([np.sqrt(0.81 - u[disc] ** 2 - v[disc] ** 2), u[disc], v[disc]], -1) / 0.9
    np.testing.assert_allclose(normals, expected, atol=2e-6)  # float32 storage
    assert np.all(gbuffer.normals[~disc] == 0)
    # depth: the eye plane is at x = 3, the surface at x = sqrt(r² − u² − v²)
    np.testing.assert_allclose(gbuffer.depth[disc], 3.0 - 0.9 * expected[:, 0], atol=1e-5)
    assert np.all(np.isinf(gbuffer.depth[~disc]))


def test_perspective_sphere_silhouette_is_the_cone_of_half_angle_asin_r_over_d():
    camera = geometry.perspective_camera((0.0, -4.0, 1.0), width=64, fov=35.0)
    gbuffer = geometry.sphere_normals(camera)
    _, directions = camera.rays()
    to_centre = -np.asarray(camera.eye) / np.linalg.norm(camera.eye)
    inside = angles_degrees(directions, to_centre) < math.degrees(math.asin(1 / math.sqrt(17)))
    np.testing.assert_array_equal(gbuffer.mask, inside)
    # the normal faces the eye wherever the sphere is seen
    assert np.all(np.sum(gbuffer.normals[inside] * directions[inside], -1) < 0)


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
def test_icosphere_smooth_normals_match_the_analytic_sphere(projection):
    camera = geometry.Camera(eye=(2.5, 1.0, 1.2), width=128, projection=projection, fov=50.0)
    analytic = geometry.sphere_normals(camera)
    mesh = geometry.primitive("icosphere", subdivisions=5)
    cast = geometry.render_normals(mesh, camera)
    both = analytic.mask & cast.mask
    error = angles_degrees(analytic.normals[both], cast.normals[both])
    # Tolerance: subdivision 5 has ~2° edges; interpolated normals at the same pixel differ from
    # the sphere's by 0.02° on average (measured), worst at the grazing silhouette (0.5°).
    assert error.mean() < 0.05
    assert np.percentile(error, 99) < 0.3
    assert error.max() < 1.0
    # At the mesh's own hit points the interpolation error is smaller still (< 0.1°).
    radial = cast.points[cast.mask] / np.linalg.norm(cast.points[cast.mask], axis=-1, keepdims=True)
    assert angles_degrees(radial, cast.normals[cast.mask]).max() < 0.1
    np.testing.assert_allclose(np.linalg.norm(cast.normals[cast.mask], axis=-1), 1.0, atol=1e-6)


def test_icosphere_mask_lies_inside_the_disc_and_differs_only_at_its_edge():
    mesh = geometry.primitive("icosphere", subdivisions=4)
    cast = geometry.render_normals(mesh, ORTHO)
    u, v = image_plane(96, 80, 2.4)
    radius = np.hypot(u, v)
    disc = radius < 1.0
    assert not np.any(cast.mask & ~disc)  # the mesh is inscribed in the sphere
    missing = disc & ~cast.mask
    pixel = 2.4 / 80
    assert np.all(radius[missing] > 1.0 - pixel)  # only a one-pixel ring at the silhouette
    assert missing.sum() < 0.01 * disc.sum()


def test_flat_box_normals_are_its_face_normals():
    extents = np.array([1.2, 0.8, 1.0])
    mesh = geometry.primitive("box", extents=tuple(extents))
    camera = geometry.perspective_camera((2.5, -2.0, 1.8), width=96, fov=45.0)
    cast = geometry.render_normals(mesh, camera, smooth=False)
    assert cast.mask.sum() > 1000
    points = cast.points[cast.mask]
    # Independent: the side a point lies on is the coordinate at ± half the extent.
    relative = np.abs(points) / (extents / 2)
    axis = np.argmax(relative, axis=-1)
    expected = np.zeros_like(points)
    expected[np.arange(len(points)), axis] = np.sign(points[np.arange(len(points)), axis])
    np.testing.assert_allclose(cast.normals[cast.mask], expected, atol=1e-6)
    np.testing.assert_allclose(relative.max(axis=-1), 1.0, atol=1e-6)  # hit points on the box
    # The three faces seen from this eye: +x, −y, +z.
    assert set(map(tuple, np.unique(expected, axis=0).astype(int))) == {(1, 0, 0), (0, -1, 0), (0, 0, 1)}
    # Same as the faces trimesh reports for the hit triangles.
    np.testing.assert_allclose(cast.normals[cast.mask], mesh.face_normals[cast.face_index[cast.mask]], atol=1e-6)


def test_flat_torus_normals_are_the_hit_faces_normals():
    mesh = geometry.primitive("torus")
    camera = geometry.orthographic_camera((1.0, -2.0, 2.0), width=64)
    cast = geometry.render_normals(mesh, camera, smooth=False)
    np.testing.assert_allclose(cast.normals[cast.mask], mesh.face_normals[cast.face_index[cast.mask]], atol=1e-6)
    # First hits face the camera.
    _, directions = camera.rays()
    assert np.all(np.sum(cast.normals[cast.mask] * directions[cast.mask], -1) < 0)


def test_embree_and_triangle_engines_agree(monkeypatch):
    pytest.importorskip("embreex")
    # Several calls of the chunked pure-numpy engine, with a chunk that does not divide the rays.
    monkeypatch.setattr(geometry.ChunkedIntersector, "RAYS_PER_CALL", 157)
    mesh = geometry.primitive("blob", subdivisions=3)
    camera = geometry.perspective_camera((2.0, 2.5, -1.0), width=40, fov=50.0)
    fast = geometry.render_normals(mesh, camera, engine="embree")
    slow = geometry.render_normals(mesh, camera, engine="triangle")
    np.testing.assert_array_equal(fast.mask, slow.mask)
    np.testing.assert_allclose(fast.normals, slow.normals, atol=1e-5)
    np.testing.assert_allclose(fast.depth[fast.mask], slow.depth[slow.mask], atol=1e-5)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_mesh_files_load_and_render_like_the_original(tmp_path, suffix):
    mesh = geometry.primitive("capsule")
    path = tmp_path / f"capsule{suffix}"
    mesh.export(path)
    loaded = geometry.load_mesh(path)
    camera = geometry.orthographic_camera((2.0, 1.0, 0.5), width=48)
    original = geometry.render_normals(mesh, camera, smooth=False)
    again = geometry.render_normals(loaded, camera, smooth=False)
    np.testing.assert_array_equal(original.mask, again.mask)
    np.testing.assert_allclose(original.normals, again.normals, atol=1e-5)


def test_bad_inputs_raise_clear_errors(tmp_path):
    with pytest.raises(InvlightError, match="up"):
        geometry.orthographic_camera((0.0, 0.0, 3.0))  # looking along −z with z up
    with pytest.raises(InvlightError, match="width"):
        geometry.orthographic_camera((3.0, 0.0, 0.0), width=0)
    with pytest.raises(InvlightError, match="eye and target"):
        geometry.orthographic_camera((0.0, 0.0, 0.0))
    with pytest.raises(InvlightError, match="no such file"):
        geometry.load_mesh(tmp_path / "missing.obj")
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a mesh")
    with pytest.raises(InvlightError, match="garbage.ply"):
        geometry.load_mesh(garbage)
    with pytest.raises(InvlightError, match="primitive must be one of"):
        geometry.primitive("teapot")


def test_orbit_cameras_look_at_the_target_even_from_the_pole():
    cameras = geometry.orbit_cameras([[0, 0, 1], [1, 0, 0], [0, -1, -1]], distance=3.0)
    for camera, direction in zip(cameras, [[0, 0, 1], [1, 0, 0], [0, -1, -1]]):
        _, _, forward = camera.basis()
        np.testing.assert_allclose(forward, -np.asarray(direction) / np.linalg.norm(direction), atol=1e-12)
        assert geometry.camera_from_dict(camera.to_dict()) == camera


def test_vertex_irradiance_and_shading():
    mesh = geometry.primitive("icosphere", subdivisions=3)
    coeffs = np.zeros((9, 3))
    coeffs[0] = 2 * math.sqrt(math.pi)  # uniform unit radiance: E = π
    coeffs[2] = [0.5, 0.2, 0.0]  # L10: E gains 2 c2 L10 z (eq 13, c2 = 0.511664)
    z = mesh.vertex_normals[:, 2:3]
    expected = math.pi + 2 * 0.511664 * coeffs[2] * z
    np.testing.assert_allclose(geometry.vertex_irradiance(mesh, coeffs), expected, rtol=1e-5)
    shaded = geometry.vertex_shading(mesh, coeffs, albedo=(0.5, 0.25, 1.0))
    np.testing.assert_allclose(shaded, expected * np.array([0.5, 0.25, 1.0]) / math.pi, rtol=1e-5)


def test_export_shaded_mesh_writes_srgb_vertex_colours(tmp_path):
    from invlight.color import linear_to_srgb

    mesh = geometry.primitive("icosphere", subdivisions=2)
    colors = np.random.default_rng(0).uniform(0, 1, (len(mesh.vertices), 3))
    path = geometry.export_shaded_mesh(tmp_path / "shaded.ply", mesh, colors)
    loaded = trimesh.load(path, process=False)
    expected = np.round(linear_to_srgb(colors) * 255).astype(np.uint8)
    np.testing.assert_array_equal(loaded.visual.vertex_colors[:, :3], expected)
    glb = geometry.export_shaded_mesh(tmp_path / "shaded.glb", mesh, colors)
    loaded = trimesh.load(glb, force="mesh", process=False)
    # glTF 2.0 defines COLOR_0 as linear: the codes are the linear values, not sRGB.
    np.testing.assert_array_equal(loaded.visual.vertex_colors[:, :3], np.round(colors * 255).astype(np.uint8))
    with pytest.raises(InvlightError, match="colors must have shape"):
        geometry.export_shaded_mesh(tmp_path / "bad.ply", mesh, colors[:10])
    assert not (tmp_path / "bad.ply").exists()


def test_surface_albedo_from_a_texture_and_from_vertex_colours():
    from PIL import Image

    from invlight.color import srgb_to_linear

    mesh = geometry.primitive("icosphere", subdivisions=3)
    texture = np.zeros((8, 8, 3), np.uint8)
    texture[:, :4] = [255, 128, 0]  # u < 0.5: orange
    texture[:, 4:] = [0, 0, 255]  # u >= 0.5: blue
    mesh.visual = trimesh.visual.TextureVisuals(uv=mesh.vertices[:, :2] * 0.5 + 0.5, image=Image.fromarray(texture))
    camera = geometry.orthographic_camera((0.0, 0.0, 3.0), up=(0.0, 1.0, 0.0), width=32)  # image right = +x
    gbuffer = geometry.render_normals(mesh, camera)
    albedo = geometry.surface_albedo(mesh, gbuffer)
    x = gbuffer.points[..., 0]
    orange = np.asarray(srgb_to_linear(np.array([1.0, 128 / 255, 0.0])), np.float32)
    np.testing.assert_allclose(albedo[gbuffer.mask & (x < -0.05)], np.broadcast_to(orange, albedo[gbuffer.mask & (x < -0.05)].shape), atol=1e-6)
    assert np.all(albedo[gbuffer.mask & (x > 0.05)] == [0.0, 0.0, 1.0])
    assert np.all(albedo[~gbuffer.mask] == 0)
    # Vertex colours: a constant colour interpolates to itself.
    plain = geometry.primitive("box")
    plain.visual.vertex_colors = [64, 128, 255, 255]
    boxed = geometry.render_normals(plain, geometry.orthographic_camera((2.0, 1.0, 1.5), width=24))
    expected = np.asarray(srgb_to_linear(np.array([64, 128, 255]) / 255.0), np.float32)
    np.testing.assert_allclose(geometry.surface_albedo(plain, boxed)[boxed.mask], np.broadcast_to(expected, (boxed.mask.sum(), 3)), atol=1e-6)


def test_embree_intersector_is_the_meshs_own_until_the_mesh_changes():
    """The Embree scene is built once per mesh (not per camera), and rebuilt when it moves."""
    pytest.importorskip("embreex")
    mesh = geometry.primitive("icosphere", subdivisions=2)
    first = geometry.ray_intersector(mesh, "embree")
    assert geometry.ray_intersector(mesh, "auto") is first
    origin, direction = np.array([[-5.0, 0.3, 0.2]]), np.array([[1.0, 0.0, 0.0]])
    before = first.intersects_location(origin, direction)[0][:, 0].min()
    mesh.apply_translation((1.0, 0.0, 0.0))
    after = geometry.ray_intersector(mesh, "embree").intersects_location(origin, direction)[0][:, 0].min()
    assert after == pytest.approx(before + 1.0, abs=1e-5)
