"""The WebGL2 viewer in a real browser (headless Chromium, SwiftShader) against our rasterizer.

Pages are driven over the DevTools protocol (gradmesh.viewer.headless): the
viewport size and devicePixelRatio are set exactly, screenshots and the
shader's float output are read back, and wheel, drag and key events go
through the browser's own input pipeline.
"""

import base64
import os

import numpy as np
import pytest

from gradmesh.cli.main import main
from gradmesh.formats import gmz, jsonfile
from gradmesh.fit import fit_regular
from gradmesh.io import read_image
from gradmesh.mesh import GradientMesh
from gradmesh.names import PRESETS
from gradmesh.pipeline import VectorizeOptions, start_mesh
from gradmesh.raster import render
from gradmesh.simplify import simplify
from gradmesh.viewer import DIST_FILES, displayed, html_page, module_dir, write_html
from gradmesh.viewer.headless import Browser, find_browser

from test_gmz import moved_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
NO_BROWSER = "no Chromium: install Debian's chromium-headless-shell (.ci/run does)"
needs_browser = pytest.mark.skipif(find_browser() is None, reason=NO_BROWSER)


def crop(name, size=64):
    img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
    h, w = img.pixels.shape[:2]
    return img, np.ascontiguousarray(img.pixels[h // 2 - size // 2:h // 2 + size // 2,
                                                w // 2 - size // 2:w // 2 + size // 2])


def default_mesh(px, channels):
    options = VectorizeOptions(**PRESETS["balanced"])
    mesh = start_mesh(px, options, channels=channels)[0]
    return simplify(mesh, px, options.threshold, metric=options.metric)[0].mesh


def with_interpolant(mesh, name):
    return GradientMesh(mesh.positions, mesh.faces, width=mesh.width, height=mesh.height,
                        channels=mesh.channels, colors=mesh.colors, gradients=mesh.gradients,
                        interpolant=name)


def shifted_mesh():
    """64x64, 8x8 cells, interior nodes moved by +1/8 px: at 4x, pixel centres
    (c + 0.5) / 4 fall exactly on interior edges and nodes."""
    m = GradientMesh.regular(64, 64, 8, 8, ("R", "G", "B"))
    pos = m.positions.copy()
    inner = (pos > 0) & (pos < 64)
    pos[inner] += 0.125
    rng = np.random.default_rng(5)
    return GradientMesh(pos, m.faces, width=64, height=64, channels=m.channels,
                        colors=rng.uniform(0.1, 0.9, (m.n_nodes, 3)),
                        gradients=rng.normal(scale=0.02, size=(m.n_nodes, 3, 2)))


def jittered_mesh():
    """64x64, 8x8 cells, every interior node moved by up to 1.5 px, steep random data: many
    pixel centres lie within the rasterizer's sub-pixel snapping of some edge."""
    m = GradientMesh.regular(64, 64, 8, 8, ("R", "G", "B"))
    rng = np.random.default_rng(7)
    pos = m.positions.copy()
    inner = np.all((pos > 0) & (pos < 64), axis=1)
    pos[inner] += rng.uniform(-1.5, 1.5, (int(inner.sum()), 2))
    return GradientMesh(pos, m.faces, width=64, height=64, channels=m.channels,
                        colors=rng.uniform(0.1, 0.9, (m.n_nodes, 3)),
                        gradients=rng.normal(scale=0.1, size=(m.n_nodes, 3, 2)))


def torn_mesh():
    """64x64, 8x8 cells, torn along x = 24 from the top border to the bottom one and along
    y = 32 from the left border to node (16, 32) inside, random data per sector."""
    m = GradientMesh.regular(64, 64, 8, 8, ("R", "G", "B"))
    m.tears = np.array([[i * 9 + 3, i * 9 + 12] for i in range(8)] + [[36, 37], [37, 38]])
    sector, owner = m.corner_sectors()
    rng = np.random.default_rng(11)
    m.set_sector_data(sector, rng.uniform(0.1, 0.9, (len(owner), 3)),
                      rng.normal(scale=0.02, size=(len(owner), 3, 2)))
    m.validate()
    return m


@pytest.fixture(scope="module")
def meshes():
    """Default-preset meshes of every sample's centre crop, alpha (gray and RGB),
    mean value and Wachspress meshes, and two meshes with nodes off the lattice."""
    out = {}
    for name in SAMPLES:
        img, px = crop(name)
        out[name] = default_mesh(px, img.channels)
    yy, xx = np.mgrid[0:64, 0:64] + 0.5
    alpha = (0.1 + 0.9 * xx / 64 * np.exp(-((yy - 30) / 40) ** 2))[..., None].astype(np.float32)
    _, px = crop("chelsea")
    out["chelsea_rgba"] = default_mesh(np.concatenate([px, alpha], axis=2), ("R", "G", "B", "A"))
    _, px = crop("camera")
    out["camera_ya"] = default_mesh(np.concatenate([px, alpha], axis=2), ("Y", "A"))
    out["coffee_mv"] = with_interpolant(out["coffee"], "mv")
    _, px = crop("astronaut")
    out["astronaut_wachspress"] = with_interpolant(fit_regular(px, cell=8), "wachspress")
    out["moved"] = moved_mesh()
    out["shifted"] = shifted_mesh()
    out["jittered"] = jittered_mesh()
    out["torn"] = torn_mesh()
    return out


@pytest.fixture(scope="module")
def browser():
    if find_browser() is None:
        pytest.skip(NO_BROWSER)
    with Browser() as b:
        yield b


_visits = [0]


def open_mesh(browser, tmp_path, data, width, height, fragment="ui=0", dpr=1.0):
    """Open an exported page of mesh bytes; returns the page's ready value."""
    path = tmp_path / "view.html"
    write_html(data, path)
    _visits[0] += 1  # a new query each time: a real navigation, not a fragment change
    return browser.open(f"{path.as_uri()}?v={_visits[0]}#{fragment}", width, height, dpr)


def shot(browser):
    import cv2

    png = np.frombuffer(browser.screenshot(), np.uint8)
    return cv2.imdecode(png, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float64) / 255


def psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((a - b) ** 2))


def rasterized(mesh, scale=1):
    """``gradmesh rasterize`` at ``scale`` (clipped, 8-bit), as the page shows it."""
    return displayed(render(mesh, scale=scale), mesh.n_channels)


# ----------------------------------------------------------------------
# Without a browser

def test_page_is_self_contained_and_small(meshes):
    for name, mesh in meshes.items():
        data = gmz.encode(mesh)
        page = html_page(data)
        assert len(page.encode()) <= 1.4 * len(data) + 80 * 1024, name
        assert "http:" not in page and "https:" not in page and "//cdn" not in page
        assert base64.b64encode(data).decode()[:120] in page
    # The vendored licence travels with the code.
    assert "Copyright (c) 2020 Arjun Barrett" in page


def test_cli_export_html_and_viewer_js(meshes, tmp_path, capsys):
    mesh_path = tmp_path / "m.gmz"
    gmz.write(meshes["moved"], mesh_path)
    out = tmp_path / "view.html"
    assert main(["export", str(mesh_path), "-o", str(out)]) == 0
    assert f"wrote {out} ({out.stat().st_size} bytes" in capsys.readouterr().out
    # The .gmz file's own bytes, base64.
    b64 = base64.b64encode(mesh_path.read_bytes()).decode()
    assert "".join(out.read_text().split('"gm-mesh">')[1].split("</script>")[0].split()) == b64
    js = tmp_path / "js"
    assert main(["viewer-js", "-o", str(js)]) == 0
    for name in DIST_FILES:
        with open(os.path.join(module_dir(), name), "rb") as f:
            assert (js / name).read_bytes() == f.read()
    capsys.readouterr()
    assert main(["export", str(mesh_path), "-o", str(tmp_path / "view.htm")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and ".html" in err


# ----------------------------------------------------------------------
# In the browser

def decoded_arrays(browser):
    get = browser.evaluate_bytes
    m = "gradmeshViewer.mesh"
    return {"positions": np.frombuffer(get(f"{m}.positions"), "<f8"),
            "colors": np.frombuffer(get(f"{m}.colors"), "<f8"),
            "gradients": np.frombuffer(get(f"{m}.gradients"), "<f8"),
            "offsets": np.frombuffer(get(f"{m}.faceOffsets"), "<i4"),
            "nodes": np.frombuffer(get(f"{m}.faceNodes"), "<i4"),
            "tears": np.frombuffer(get(f"{m}.tears"), "<i4"),
            "overrides": np.frombuffer(get(f"{m}.overrideCorners"), "<i4"),
            "corner_colors": np.frombuffer(get(f"{m}.overrideColors"), "<f8"),
            "corner_gradients": np.frombuffer(get(f"{m}.overrideGradients"), "<f8"),
            "header": browser.evaluate(f"[{m}.width, {m}.height, {m}.channels, {m}.interpolant]")}


@needs_browser
@pytest.mark.parametrize("kind", ["gmz", "gmz against an image", "exact", "json", "v1"])
def test_js_decoder_agrees_with_python_value_for_value(browser, meshes, tmp_path, kind):
    if kind == "v1":   # the version-1 fixtures of test_gmz
        meshes = {name: None for name in ("moved_v1.gmz", "moved_v1_exact.gmz")}
    for name, mesh in meshes.items():
        if kind == "v1":
            with open(os.path.join(os.path.dirname(__file__), "data", name), "rb") as f:
                data = f.read()
        elif kind == "gmz against an image":
            img = render(mesh)
            data = gmz.encode(mesh, image=img + np.random.default_rng(3).normal(0, 0.02, img.shape))
        else:
            data = (jsonfile.to_text(mesh).encode() if kind == "json"
                    else gmz.encode(mesh, exact=kind == "exact"))
        ref = gmz.decode(data) if kind != "json" else jsonfile.from_dict(jsonfile.to_dict(mesh))
        assert open_mesh(browser, tmp_path, data, 32, 32)["error"] is None
        got = decoded_arrays(browser)
        flat, offsets = ref.flat_faces()
        assert got["header"] == [ref.width, ref.height, list(ref.channels), ref.interpolant]
        assert np.array_equal(got["offsets"], offsets) and np.array_equal(got["nodes"], flat)
        # Bit patterns, so -0.0 and every last bit count.
        for key, want in (("positions", ref.positions), ("colors", ref.colors),
                          ("gradients", ref.gradients), ("corner_colors", ref.corner_colors),
                          ("corner_gradients", ref.corner_gradients)):
            assert np.array_equal(got[key].view("<u8"), want.ravel().view("<u8")), (name, key)
        assert np.array_equal(got["tears"], ref.tears.ravel())
        assert np.array_equal(got["overrides"], ref._override_corners(flat, offsets))


@needs_browser
@pytest.mark.parametrize("name", SAMPLES + ["chelsea_rgba", "camera_ya", "coffee_mv",
                                            "astronaut_wachspress"])
def test_screenshot_matches_rasterize_at_1x(browser, meshes, tmp_path, name):
    mesh = meshes[name]
    r = open_mesh(browser, tmp_path, gmz.encode(mesh), mesh.width, mesh.height)
    assert r["error"] is None
    got = shot(browser)
    assert got.shape == (mesh.height, mesh.width, 3)
    assert psnr(got, rasterized(mesh)) >= 45.0


@needs_browser
@pytest.mark.parametrize("name", ["astronaut", "chelsea_rgba", "shifted"])
def test_4x_zoom_crop_matches_rasterize_scale_4_at_device_pixel_ratio_2(browser, meshes,
                                                                       tmp_path, name):
    # A 48 x 40 CSS-pixel window at devicePixelRatio 2: a 96 x 80 canvas showing
    # the region of the 4x render whose top-left pixel is (row 90, column 70).
    mesh = meshes[name]
    c0, r0, wc, hc = 70, 90, 96, 80
    frag = f"zoom=4&cx={(c0 + wc / 2) / 4}&cy={(r0 + hc / 2) / 4}&ui=0"
    assert open_mesh(browser, tmp_path, gmz.encode(mesh), 48, 40, frag, dpr=2)["error"] is None
    assert browser.evaluate("[gradmeshViewer.canvas.width, gradmeshViewer.canvas.height]") == [wc, hc]
    want = displayed(render(mesh, scale=4)[r0:r0 + hc, c0:c0 + wc], mesh.n_channels)
    assert psnr(shot(browser), want) >= 40.0


@needs_browser
@pytest.mark.parametrize("name", ["astronaut", "camera_ya", "coffee_mv", "astronaut_wachspress",
                                  "moved", "shifted", "jittered", "torn"])
def test_shader_values_match_float64_render(browser, meshes, tmp_path, name):
    """The unclipped float32 output against the float64 rasterizer: at 1x, and at 4x where
    (for "shifted") pixel centres lie exactly on edges and nodes; "jittered" has pixel
    centres a sub-pixel snap away from edges (each must be evaluated in its own face)."""
    mesh = meshes[name]
    k = mesh.n_channels
    assert open_mesh(browser, tmp_path, gmz.encode(mesh), mesh.width, mesh.height)["error"] is None
    got = np.frombuffer(browser.evaluate_bytes("gradmeshViewer.readFloat()"), "<f4")
    ref = render(gmz.decode(gmz.encode(mesh)))
    assert np.abs(got.reshape(ref.shape) - ref).max() < 2e-5
    frag = f"zoom=4&cx={24 / 4}&cy={20 / 4}&ui=0"   # the 48 x 40 top-left corner of the 4x render
    assert open_mesh(browser, tmp_path, gmz.encode(mesh), 48, 40, frag)["error"] is None
    got = np.frombuffer(browser.evaluate_bytes("gradmeshViewer.readFloat()"), "<f4")
    ref = render(gmz.decode(gmz.encode(mesh)), scale=4)[:40, :48]
    assert np.abs(got.reshape(40, 48, k) - ref).max() < 2e-5


def edge_distance(mesh, h, w, zoom, cx, cy):
    """Distance (device pixels) from each canvas pixel centre to the nearest mesh edge."""
    j, i = np.mgrid[0:h, 0:w] + 0.5
    x, y = cx + (i - w / 2) / zoom, cy + (j - h / 2) / zoom
    best = np.full((h, w), np.inf)
    for a, b in mesh.edges():
        p, q = mesh.positions[a], mesh.positions[b]
        d = q - p
        t = np.clip(((x - p[0]) * d[0] + (y - p[1]) * d[1]) / (d @ d), 0, 1)
        best = np.minimum(best, np.hypot(x - p[0] - t * d[0], y - p[1] - t * d[1]) * zoom)
    return best


@needs_browser
def test_wireframe_key_changes_pixels_only_near_edges(browser, meshes, tmp_path):
    mesh = meshes["chelsea"]
    zoom, cx, cy = 2.2, 31.7, 32.3   # edges off the pixel boundaries
    frag = f"zoom={zoom}&cx={cx}&cy={cy}&ui=0"
    assert open_mesh(browser, tmp_path, gmz.encode(mesh), 128, 128, frag)["error"] is None
    plain = shot(browser)
    frames = browser.evaluate("gradmeshViewer.frames")
    browser.key("w")
    browser.wait_frame(frames)
    wired = shot(browser)
    assert "wire=1" in browser.evaluate("location.hash")
    changed = np.any(wired != plain, axis=2)
    dist = edge_distance(mesh, 128, 128, zoom, cx, cy)
    assert changed.any() and dist[changed].max() <= 2.5   # 1-px lines, 3-px node dots
    assert changed[dist < 0.3].mean() > 0.7                # and the edges are drawn
    browser.key("w")
    browser.wait_frame(frames + 1)
    assert np.array_equal(shot(browser), plain)


@needs_browser
def test_wheel_zoom_keeps_the_point_under_the_cursor(browser, meshes, tmp_path):
    mesh = meshes["coffee"]
    w, h = 120, 100
    assert open_mesh(browser, tmp_path, gmz.encode(mesh), w, h,
                     "zoom=1.5&cx=30&cy=35&ui=0")["error"] is None

    def view():
        v = dict(p.split("=") for p in browser.evaluate("location.hash")[1:].split("&"))
        return float(v["zoom"]), float(v["cx"]), float(v["cy"])

    def under(v, px, py):
        zoom, cx, cy = v
        return np.array([cx + (px - w / 2) / zoom, cy + (py - h / 2) / zoom])

    for (px, py), delta in (((20, 70), -300), ((95, 15), -120), ((60, 40), 500)):
        before = view()
        frames = browser.evaluate("gradmeshViewer.frames")
        browser.mouse("mouseWheel", px, py, deltaX=0, deltaY=delta)
        browser.wait_frame(frames)
        after = view()
        assert (after[0] > before[0]) == (delta < 0)
        moved = np.abs(under(after, px, py) - under(before, px, py)) * after[0]
        assert moved.max() < 1.0  # device pixels
    # Drag: the image follows the pointer; "0": the whole image fits again.
    before = view()
    frames = browser.evaluate("gradmeshViewer.frames")
    browser.mouse("mousePressed", 50, 50, button="left", clickCount=1, buttons=1)
    browser.mouse("mouseMoved", 70, 35, button="left", buttons=1)
    browser.mouse("mouseReleased", 70, 35, button="left", clickCount=1, buttons=0)
    browser.wait_frame(frames)
    after = view()
    frames = browser.evaluate("gradmeshViewer.frames")
    assert np.allclose(under(after, 70, 35), under(before, 50, 50), atol=1e-6)
    browser.key("0")
    browser.wait_frame(frames)
    assert np.allclose(view(), (min(w / 64, h / 64), 32, 32))


@needs_browser
def test_view_follows_fragment_changes(browser, meshes, tmp_path):
    mesh = meshes["smooth"]
    assert open_mesh(browser, tmp_path, gmz.encode(mesh), 64, 48)["error"] is None
    frames = browser.evaluate("gradmeshViewer.frames")
    browser.evaluate("location.hash = '#zoom=2&cx=26&cy=22&ui=0'")
    browser.wait_frame(frames)
    # Canvas 64 x 48 at zoom 2 around (26, 22): the 2x render from column 20, row 20.
    want = displayed(render(mesh, scale=2)[20:68, 20:84], 3)
    assert psnr(shot(browser), want) >= 45.0
    assert browser.evaluate("document.querySelector('.gm-overlay').hidden") is True
    browser.evaluate("location.hash = '#zoom=2&cx=26&cy=22'")
    browser.wait_frame(frames + 1)
    text = browser.evaluate("document.querySelector('.gm-overlay').hidden ? '' : "
                            "document.querySelector('.gm-info').textContent")
    assert f"64 x 64 px, {mesh.n_nodes} nodes, {mesh.n_faces} faces" in text and "zoom 2" in text


@needs_browser
def test_corrupt_payload_shows_the_error_in_the_page(browser, meshes, tmp_path):
    data = bytearray(gmz.encode(meshes["moved"]))
    flipped = bytes(data[:30]) + bytes([data[30] ^ 0x40]) + bytes(data[31:])
    cases = [(flipped, "checksum mismatch"), (bytes(data[:-9]), "truncated"),
             (b'{"format": "gradmesh", "version": 1', "not a mesh file"),
             (b"\x89GMZ\r\n\x1a\n\x07\x00" + bytes(20), "unsupported .gmz version 7")]
    for payload, words in cases:
        r = open_mesh(browser, tmp_path, payload, 64, 48)
        assert words in r["error"]
        msg = browser.evaluate("[document.querySelector('.gm-message').hidden, "
                               "document.querySelector('.gm-message').textContent]")
        assert msg[0] is False and msg[1].startswith("Cannot show this mesh:") and words in msg[1]
    # Bytes that are not base64 at all.
    path = tmp_path / "bad.html"
    path.write_text(html_page(b"x").replace(base64.b64encode(b"x").decode(), "@@@@"))
    r = browser.open(path.as_uri(), 64, 48)
    assert "not valid base64" in r["error"]


@needs_browser
def test_page_makes_no_network_request(browser, meshes, tmp_path):
    assert open_mesh(browser, tmp_path, gmz.encode(meshes["astronaut"]), 64, 64,
                     "")["error"] is None
    browser.key("w")
    urls = browser.requests()
    page = (tmp_path / "view.html").as_uri()
    assert urls and all(u.startswith(page) or u.startswith("blob:") for u in urls), urls


@needs_browser
def test_without_webgl2_the_page_says_so():
    mesh = moved_mesh()
    import tempfile

    with tempfile.TemporaryDirectory() as tmp, Browser(flags=["--disable-webgl"]) as b:
        path = os.path.join(tmp, "view.html")
        write_html(gmz.encode(mesh), path)
        r = b.open("file://" + path, 64, 48)
        assert "no WebGL2" in r["error"]
        assert "no WebGL2" in b.evaluate("document.querySelector('.gm-message').textContent")
