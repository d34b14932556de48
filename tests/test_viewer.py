"""The viewer page (``invlight view``, ``invlight fit --report``, :mod:`invlight.viewer`).

The page is checked in two ways: its embedded data against invlight's own functions (no
browser), and in headless Chromium (Debian's ``chromium``, driven by Playwright): a screenshot
of a fixed view whose sphere pixels must equal invlight's rendering of the same camera through
the same display transform within 2/255, from ``file://`` with the network off, and no console
message. The browser tests skip, with the reason, where Chromium or Playwright is missing,
except in CI (``CI`` set), where they fail instead: ``.ci/run`` installs both.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight.cli import app
from invlight.color import tonemap
from invlight import geometry
from invlight.geometry import Camera, render_normals, sphere_normals
from invlight.io import read_coefficients, write_coefficients, write_exr
from invlight.prefiltering import irradiance_map
from invlight.render import render_image
from invlight.viewer import LATLONG_SHAPE, photo_comparisons, viewer_page, write_viewer

from helpers import multiview, random_lighting, render

runner = CliRunner()
SAMPLE = Path(__file__).resolve().parents[1] / "data_synth" / "sample"


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


def embedded(page: str) -> dict:
    match = re.search(r'<script type="application/json" id="invlight-data">(.*?)</script>', page, re.S)
    return json.loads(match.group(1))


def half(entry) -> np.ndarray:
    values = np.frombuffer(base64.b64decode(entry["float16"]), "<f2").astype(np.float64)
    return values.reshape(entry["shape"]) * entry["scale"]


# ---- the page's content, without a browser -------------------------------------------------

def test_page_is_self_contained_and_its_policy_allows_only_its_own_code():
    coeffs = random_lighting(3).astype(np.float64)
    page = viewer_page(coeffs)
    # No address of any kind: nothing to fetch, nothing that works only online.
    assert re.search(r"https?:|//cdn|\bsrc=|\bhref=|@import|url\(", page) is None
    policy = re.search(r'http-equiv="Content-Security-Policy" content="([^"]+)"', page).group(1)
    assert "default-src 'none'" in policy and "connect-src 'none'" in policy
    # The policy's hashes are those of the page's one inline script and one style element.
    scripts = re.findall(r"<script>(.*?)</script>", page, re.S)
    styles = re.findall(r"<style>(.*?)</style>", page, re.S)
    assert len(scripts) == 1 and len(styles) == 1
    for text in (scripts[0], styles[0]):
        digest = base64.b64encode(hashlib.sha256(text.encode()).digest()).decode()
        assert f"'sha256-{digest}'" in policy


def test_page_data_are_the_librarys_quadratic_form_and_irradiance_map_in_the_world_frame():
    coeffs = random_lighting(5).astype(np.float64)
    rh01 = np.asarray(il.change_frame(coeffs, source="world", target="rh01"), np.float64)
    data = embedded(viewer_page(rh01, frame="rh01"))
    # The matrices (column-major 4 × 4) are eq 12's for the world-frame coefficients.
    expected = np.asarray(il.irradiance_matrix(coeffs.astype(np.float32)), np.float64)
    matrices = np.asarray(data["matrices"]).reshape(3, 4, 4).transpose(0, 2, 1)
    np.testing.assert_allclose(matrices, expected, atol=2e-6)
    # The lat-long panel is E/π of the world-frame map, to float16's precision.
    latlong = half(data["latlong"])
    reference = np.asarray(irradiance_map(coeffs, format="latlong", shape=LATLONG_SHAPE)) / math.pi
    assert latlong.shape == LATLONG_SHAPE + (3,)
    np.testing.assert_allclose(latlong, reference, rtol=1e-3, atol=1e-4)
    # The table holds the coefficients as given, in their own frame; no fit, no errors.
    np.testing.assert_allclose([row["values"] for row in data["coefficients"]], rh01)
    assert data["fit"] is None and data["coefficients"][4]["name"] == "L2-2"


def test_table_carries_standard_errors_weak_marks_and_the_verdict():
    coeffs = random_lighting(6).astype(np.float64)
    errors = np.full((9, 3), 1e-3)
    errors[7] = 0.25
    fit = {"standard_errors": errors.tolist(), "weakly_determined": ["L21"], "verdict": "good fit: test",
           "pixels_used": 100}
    data = embedded(viewer_page(coeffs, fit=fit))
    assert data["coefficients"][7] == {"name": "L21", "values": coeffs[7].tolist(), "errors": [0.25] * 3,
                                       "weak": True}
    assert data["fit"]["verdict"] == "good fit: test" and data["fit"]["pixels_used"] == 100


def test_photo_comparisons_residuals_and_block_means():
    coeffs = random_lighting(8)
    normals = multiview(16)[:2]                      # (2, 16, 16, 3), background zero
    images = render(coeffs, normals) + 0.01          # a known residual of +0.01 everywhere used
    result = photo_comparisons(coeffs, images, normals, names=["a", "b"], panel_size=8)
    used = il.valid_normals(normals)
    assert [c.name for c in result] == ["a", "b"]
    for comparison, mask in zip(result, np.asarray(used)):
        np.testing.assert_allclose(comparison.rms, 0.01, rtol=1e-3)
        assert comparison.photo.shape == (8, 8, 3)  # 16 → 8: means over 2 × 2 blocks
        # A block is NaN only when none of its pixels was used.
        blocks = mask.reshape(8, 2, 8, 2).any(axis=(1, 3))
        np.testing.assert_array_equal(np.isfinite(comparison.residual[..., 0]), blocks)
        np.testing.assert_allclose(comparison.residual[blocks], 0.01, atol=1e-5)
    with pytest.raises(il.InvlightError, match="normals must have shape"):
        photo_comparisons(coeffs, images, normals[:, :8])
    images[1, 8, 8] = np.nan  # a used pixel (the disc's centre)
    with pytest.raises(il.InvlightError, match=r"images\[1\] \(b\) has 1 NaN or Inf pixels"):
        photo_comparisons(coeffs, images, normals, names=["a", "b"])


def test_write_viewer_refuses_other_suffixes_and_bad_coefficients(tmp_path):
    with pytest.raises(il.InvlightError, match=r"\.html"):
        write_viewer(tmp_path / "page.png", random_lighting(1))
    bad = np.asarray(random_lighting(1), np.float64)
    bad[3, 1] = np.nan
    with pytest.raises(il.InvlightError, match="NaN"):
        write_viewer(tmp_path / "page.html", bad)
    with pytest.raises(il.InvlightError, match=r"\(9, 3\)"):
        write_viewer(tmp_path / "page.html", np.zeros((16, 3)))
    assert list(tmp_path.iterdir()) == []


# ---- the command line: bad input --------------------------------------------------------------

def _bad_inputs(tmp_path):
    malformed = tmp_path / "malformed.json"
    malformed.write_text('{"format": "invlight-sh", "version": 1, "coefficients": [[1, 2')
    not_numbers = tmp_path / "nan.json"
    document = json.loads((SAMPLE / "truth.json").read_text())
    document["coefficients"][2][1] = float("nan")
    not_numbers.write_text(json.dumps(document))  # json writes NaN; the reader refuses it
    order_3 = tmp_path / "order3.npy"
    np.save(order_3, np.zeros((16, 3)))
    return {
        "missing": ([tmp_path / "absent.json"], "absent.json: no such file"),
        "malformed": ([malformed], "malformed.json: not a JSON coefficient file"),
        "nan": ([not_numbers], "nan.json: coefficients contain NaN or Inf"),
        "order 3": ([order_3], "order3.npy: the viewer shows order-2 lighting"),
        "images without normals": ([SAMPLE / "truth.json", "--images", SAMPLE / "images"],
                                   "--normals and --images go together"),
    }


@pytest.mark.parametrize("case", ["missing", "malformed", "nan", "order 3", "images without normals"])
def test_view_bad_input_is_one_line_exit_1_and_no_page(tmp_path, case):
    arguments, message = _bad_inputs(tmp_path)[case]
    output = tmp_path / "view.html"
    result = runner.invoke(app, ["view", *map(str, arguments), "-o", str(output)])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error: ") and message in lines[0], result.stderr
    assert not output.exists() and not list(tmp_path.glob(".view.html*"))


def test_view_refuses_an_output_that_is_not_html(tmp_path):
    result = runner.invoke(app, ["view", str(SAMPLE / "truth.json"), "-o", str(tmp_path / "view.png")])
    assert result.exit_code == 1 and "must end in .html" in result.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_fit_report_is_the_viewer_page_of_the_fit_just_made(tmp_path):
    truth = random_lighting(40)
    normals = multiview(16)[[0, 5]]
    (tmp_path / "images").mkdir()
    for index, image in enumerate(render(truth, normals)):
        write_exr(tmp_path / "images" / f"view_{index}.exr", image)
    np.save(tmp_path / "normals.npy", normals)
    report = tmp_path / "report.html"
    result = runner.invoke(app, ["fit", str(tmp_path / "images"), str(tmp_path / "normals.npy"),
                                 "-o", str(tmp_path / "coeffs.json"), "--report", str(report)])
    assert result.exit_code == 0, result.output
    coeffs, document = read_coefficients(tmp_path / "coeffs.json", with_document=True)
    data = embedded(report.read_text())
    assert data["fit"]["verdict"] == document["fit"]["verdict"]
    np.testing.assert_allclose([row["errors"] for row in data["coefficients"]],
                               document["fit"]["standard_errors"])
    assert [photo["name"] for photo in data["photos"]] == ["view_0.exr", "view_1.exr"]
    # Noiseless 9-term data: the re-rendering equals the photo, the residual is ~0.
    for photo in data["photos"]:
        np.testing.assert_allclose(half(photo["rendering"]), half(photo["photo"]), atol=2e-3, equal_nan=True)
        assert max(photo["rms"]) < 1e-4


# ---- in headless Chromium ---------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
VIEW = {"azimuth": 35.0, "elevation": 25.0, "view": 2.2, "exposure": 0.0}


def _browser_or_skip():
    reason = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = "Playwright for Python is not installed (pip install -e '.[test]')"
        sync_playwright = None
    if CHROMIUM is None:
        reason = "Debian's chromium is not installed (apt-get install chromium)"
    if reason:
        if os.environ.get("CI"):
            pytest.fail(f"{reason}; .ci/run installs it")
        pytest.skip(reason)
    return sync_playwright


def camera_of(view) -> Camera:
    """invlight's camera for the page's view: orthographic, from (cos e cos a, cos e sin a, sin e)."""
    a, e = math.radians(view["azimuth"]), math.radians(view["elevation"])
    direction = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    return Camera(eye=tuple(4 * direction), width=320, height=320, projection="orthographic",
                  view_height=view["view"])


@pytest.fixture(scope="module")
def browser_page(tmp_path_factory):
    """The page of ``invlight view`` (a fit's file, a mesh, photos) opened from file:// offline."""
    sync_playwright = _browser_or_skip()
    folder = tmp_path_factory.mktemp("viewer")
    coeffs = read_coefficients(SAMPLE / "truth.json")
    errors = np.full((9, 3), 2e-3)
    write_coefficients(folder / "coeffs.json", coeffs, metadata={
        "fit": {"standard_errors": errors.tolist(), "weakly_determined": [], "verdict": "good fit: browser test"}})
    normals = multiview(24)[:2]
    (folder / "images").mkdir()
    for index, image in enumerate(render(coeffs.astype(np.float32), normals)):
        write_exr(folder / "images" / f"view_{index}.exr", image)
    np.save(folder / "normals.npy", normals)
    page_path = folder / "view.html"
    result = runner.invoke(app, ["view", str(folder / "coeffs.json"), "--mesh", "icosphere", "--normals",
                                 str(folder / "normals.npy"), "--images", str(folder / "images"),
                                 "-o", str(page_path)])
    assert result.exit_code == 0, result.output
    messages, requests = [], []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=[
            # WebGL without a GPU: ANGLE on SwiftShader; colours as written (no display profile).
            "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--force-color-profile=srgb"])
        try:
            context = browser.new_context(offline=True, device_scale_factor=1,
                                          viewport={"width": 800, "height": 900})
            page = context.new_page()
            page.on("console", lambda message: messages.append(f"{message.type}: {message.text}"))
            page.on("pageerror", lambda error: messages.append(f"page error: {error}"))
            page.on("request", lambda request: requests.append(request.url))
            hash_ = "&".join(f"{key}={value}" for key, value in VIEW.items())
            page.goto(page_path.as_uri() + "#" + hash_)
            page.wait_for_selector("body[data-ready]", timeout=30_000)
            yield {"page": page, "coeffs": coeffs, "messages": messages, "requests": requests,
                   "url": page_path.as_uri()}
        finally:
            browser.close()


def screenshot(page, selector) -> np.ndarray:
    from PIL import Image
    import io

    box = page.locator(selector).bounding_box()
    assert all(float(v).is_integer() for v in box.values()), box  # no resampling of the canvas
    png = page.screenshot(clip=box)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def assert_sphere_matches(shot, coeffs, view):
    gbuffer = sphere_normals(camera_of(view))
    expected = tonemap(render_image(coeffs, gbuffer.normals), exposure=view["exposure"], method="clip")
    difference = np.abs(shot - expected.astype(int))[gbuffer.mask]
    assert gbuffer.mask.sum() > 0.3 * gbuffer.mask.size  # the sphere is in view
    assert difference.max() <= 2, (difference.max(), np.mean(difference > 0))
    # The background is the page's, not the sphere's colour.
    assert np.all(shot[~gbuffer.mask] == [48, 49, 52])


@pytest.mark.slow
def test_browser_sphere_of_the_fixed_view_matches_invlights_rendering(browser_page):
    shot = screenshot(browser_page["page"], "#sphere")
    assert_sphere_matches(shot, browser_page["coeffs"], VIEW)


@pytest.mark.slow
def test_browser_view_and_exposure_follow_the_url_hash(browser_page):
    page = browser_page["page"]
    frames = page.evaluate("document.body.dataset.frames")
    other = {"azimuth": -120.0, "elevation": -40.0, "view": 2.6, "exposure": 1.5}
    page.evaluate(f"window.location.hash = {json.dumps('&'.join(f'{k}={v}' for k, v in other.items()))}")
    page.wait_for_function(f"document.body.dataset.frames !== {json.dumps(frames)}", polling=100)
    assert page.locator("#exposure-value").inner_text() == "1.5"
    assert_sphere_matches(screenshot(page, "#sphere"), browser_page["coeffs"], other)
    page.evaluate(f"window.location.hash = {json.dumps('&'.join(f'{k}={v}' for k, v in VIEW.items()))}")
    page.wait_for_function("document.getElementById('exposure-value').textContent === '0.0'", polling=100)


@pytest.mark.slow
def test_browser_latlong_panel_mesh_table_and_photos(browser_page):
    page, coeffs = browser_page["page"], browser_page["coeffs"]
    shot = screenshot(page, "#latlong")
    reference = np.asarray(irradiance_map(coeffs, format="latlong", shape=LATLONG_SHAPE)) / math.pi
    assert np.abs(shot - tonemap(reference, method="clip").astype(int)).max() <= 2
    # The mesh (an icosphere, convex: no silhouette inside its outline), centred and scaled
    # into the unit ball as the page does, ray cast by invlight: the same pixels away from the
    # outline (the page antialiases its edge).
    from scipy.ndimage import binary_erosion

    mesh = geometry.primitive("icosphere")
    vertices = np.asarray(mesh.vertices)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    mesh.vertices = (vertices - centre) / np.max(np.linalg.norm(vertices - centre, axis=1))
    gbuffer = render_normals(mesh, camera_of(VIEW))
    inner = binary_erosion(gbuffer.mask, iterations=2)
    expected = tonemap(render_image(coeffs, gbuffer.normals), exposure=VIEW["exposure"], method="clip")
    assert inner.sum() > 0.5 * inner.size
    assert np.abs(screenshot(page, "#mesh") - expected.astype(int))[inner].max() <= 2
    text = page.locator("#coefficients").inner_text()
    assert "R ± standard error" in text and "± 2.0e-3" in text
    assert page.locator("#verdict").inner_text() == "good fit: browser test"
    assert page.locator(".photo-row canvas").count() == 6  # 2 photos × (photo, rendering, residual)


@pytest.mark.slow
def test_browser_page_works_offline_from_file_url_without_console_messages(browser_page):
    page = browser_page["page"]
    assert page.evaluate("window.location.protocol") == "file:"
    assert page.locator("#warning").is_hidden()
    # The network was off (context offline), and the page asked for nothing but itself.
    assert {url.split("#")[0] for url in browser_page["requests"]} == {browser_page["url"]}
    assert browser_page["messages"] == []
