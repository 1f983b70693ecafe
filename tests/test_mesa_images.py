"""The Mesa image oracle (jaxlight/mesa/image_oracle.py): what Mesa's rasterizer draws.

Each test starts with ``require_mesa()``: it skips without Mesa, but fails under CI=true.
Every test is one small subprocess (a handful of tiny scenes); the file runs in a few seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from jaxlight.mesa import (
    MesaImageError,
    image_info,
    look_at,
    perspective,
    render_images,
    render_images_timed,
    shade_vertices,
)
from tests.mesa_required import require_mesa

pytestmark = pytest.mark.mesa

R, G, B, W = [1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]


def rect(x0, y0, x1, y1, z=0.0):
    """Corners BL, BR, TR, TL (counter-clockwise seen from +z)."""
    return [[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]


def quad_scene(positions, colors=None, w=8, h=8, **extra):
    mesh = {"positions": positions, "triangles": [[0, 1, 2], [0, 2, 3]]}
    if colors is not None:
        mesh["colors"] = colors
    return {"viewport": [w, h], "mesh": mesh, **extra}


def f32(x):
    return np.asarray(x, np.float32).astype(np.float64)


def covered(img, clear=(0.0, 0.0, 0.0, 0.0)):
    return np.any(img != np.asarray(clear), axis=-1)


def test_full_viewport_quad_unlit_is_exactly_the_vertex_colour():
    require_mesa()
    c = [0.3, 0.6, 0.9, 0.5]
    full = rect(-1, -1, 1, 1)
    scenes = [
        quad_scene(full, w=7, h=5, current_color=c),  # current colour
        quad_scene(full, [c] * 4, w=7, h=5),  # per-vertex colours, all equal
        quad_scene(full, [c] * 4, w=7, h=5, shade_model="FLAT", clear_color=[1, 1, 1, 1]),
    ]
    for img in render_images(scenes):
        assert img.shape == (5, 7, 4) and img.dtype == np.float64
        np.testing.assert_array_equal(img, np.broadcast_to(f32(c), img.shape))


def test_clear_colour_where_nothing_is_drawn():
    require_mesa()
    clear = [0.1, 0.2, 0.3, 0.4]
    small = {"viewport": [9, 9], "clear_color": clear,
             "mesh": {"positions": rect(-0.3, -0.3, 0.3, 0.3), "triangles": [[0, 1, 2], [0, 2, 3]]}}
    empty = {"viewport": [5, 3], "clear_color": clear, "mesh": {"positions": [[0, 0, 0]], "triangles": []}}
    # Mesa 22.3 does not clamp the clear colour, even with clamp_fragment_color true.
    hdr = {**empty, "clear_color": [2.0, -1.0, 0.5, 3.0]}
    img, blank, hdr_img = render_images([small, empty, hdr])
    inside = np.zeros((9, 9), bool)
    inside[3:6, 3:6] = True  # pixel centres 3.5..5.5 lie inside window [3.15, 5.85]
    np.testing.assert_array_equal(img[inside], np.broadcast_to(f32(W), (9, 4)))
    np.testing.assert_array_equal(img[~inside], np.broadcast_to(f32(clear), (72, 4)))
    np.testing.assert_array_equal(blank, np.broadcast_to(f32(clear), (3, 5, 4)))
    np.testing.assert_array_equal(hdr_img, np.broadcast_to(f32([2.0, -1.0, 0.5, 3.0]), (3, 5, 4)))


def test_row_zero_is_the_top_of_the_image():
    require_mesa()
    # A triangle in the upper-left quadrant of NDC, and one in the lower half.
    upper_left = {"viewport": [16, 12],
                  "mesh": {"positions": [[-1, 0.1, 0], [-0.1, 0.1, 0], [-1, 1, 0]], "triangles": [[0, 1, 2]]}}
    lower = {"viewport": [16, 12],
             "mesh": {"positions": [[-1, -1, 0], [1, -1, 0], [0, -0.1, 0]], "triangles": [[0, 1, 2]]}}
    a, b = render_images([upper_left, lower])
    ca, cb = covered(a), covered(b)
    assert ca[:6].any() and not ca[6:].any()  # first rows only
    assert ca[:, :8].any() and not ca[:, 8:].any()  # column 0 = left
    assert ca[0, 0] and not ca[5, 7]  # the right angle is at the top-left
    assert cb[6:].any() and not cb[:6].any()
    assert cb[-1, 4:12].all()  # the base lies on the bottom row


def test_fill_rule_each_pixel_exactly_once():
    """Two triangles sharing a diagonal that passes through pixel centres: drawn alone their
    coverages are disjoint and together they cover every pixel; the pixels on a shared edge
    go to one side only. Mesa's rule (as jaxlight/raster/setup.py documents it): in GL
    window coordinates (y up) a triangle owns its left edges and its bottom horizontal edges,
    i.e. gallium's top-left rule in its y-down numbering."""
    require_mesa()
    n = 8
    sq = rect(-1, -1, 1, 1)  # the diagonal (-1,-1)-(1,1) passes through pixel centres (i+.5, i+.5)

    def tri(corners, color):
        return {"viewport": [n, n], "mesh": {"positions": sq, "colors": [color] * 4, "triangles": [corners]}}

    lower_right, upper_left = [0, 1, 2], [0, 2, 3]
    both = {"viewport": [n, n], "mesh": {"positions": sq + sq, "colors": [R] * 4 + [G] * 4,
                                         "triangles": [lower_right, [4, 6, 7]]}}
    # Shared horizontal edge at window y = 2.5 (a pixel-centre row) and vertical at x = 5.5.
    y_edge, x_edge = 2.5 / n * 2 - 1, 5.5 / n * 2 - 1
    horiz = quad_scene(rect(-1, -1, 1, y_edge) + rect(-1, y_edge, 1, 1), [R] * 4 + [G] * 4, n, n)
    vert = quad_scene(rect(-1, -1, x_edge, 1) + rect(x_edge, -1, 1, 1), [R] * 4 + [G] * 4, n, n)
    for s in (horiz, vert):
        s["mesh"]["triangles"] = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
    a, b, ab, hz, vt = render_images([tri(lower_right, R), tri(upper_left, G), both, horiz, vert])
    ca, cb = covered(a), covered(b)
    assert not (ca & cb).any(), "a pixel covered by both triangles"
    assert (ca | cb).all(), "a gap between the triangles"
    np.testing.assert_array_equal(ab, np.where(ca[..., None], a, b))
    # The diagonal pixels (top-row-first: row n-1-i, column i) belong to the lower-right
    # triangle: for it (CCW) the diagonal runs downwards, a left edge.
    diag = np.zeros((n, n), bool)
    diag[np.arange(n)[::-1], np.arange(n)] = True
    assert ca[diag].all()
    # Horizontal edge: the row on it (window row 2 = image row n-3) goes to the upper quad
    # (the edge is that quad's bottom edge); vertical edge: column 5 goes to the right quad.
    for img in (hz, vt):
        assert covered(img).all()  # no gaps
        assert set(map(tuple, img.reshape(-1, 4))) == {tuple(R), tuple(G)}
    assert (hz[: n - 2] == G).all() and (hz[n - 2:] == R).all()
    assert (vt[:, :5] == R).all() and (vt[:, 5:] == G).all()


def test_culling_modes_and_front_face():
    require_mesa()
    # Left: counter-clockwise quad (front by default). Right: clockwise quad.
    ccw = rect(-1, -1, 0, 1)
    cw = [ccw[0], ccw[3], ccw[2], ccw[1]]
    cw = [[x + 1, y, z] for x, y, z in cw]

    def scene(**extra):
        return {"viewport": [8, 4], "mesh": {"positions": ccw + cw, "colors": [R] * 4 + [G] * 4,
                                             "triangles": [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]}, **extra}

    cases = [
        (scene(), True, True),
        (scene(cull_face={"enabled": False, "mode": "FRONT_AND_BACK"}), True, True),
        (scene(cull_face={"enabled": True}), True, False),  # default mode BACK
        (scene(cull_face={"enabled": True, "mode": "GL_FRONT"}), False, True),
        (scene(cull_face={"enabled": True, "mode": "front_and_back"}), False, False),
        (scene(cull_face={"enabled": True, "mode": "BACK"}, front_face="CW"), False, True),
        (scene(cull_face={"enabled": True, "mode": "FRONT"}, front_face="CW"), True, False),
    ]
    images = render_images([c[0] for c in cases])
    for (s, left, right), img in zip(cases, images):
        c = covered(img)
        assert c[:, :4].all() == left and c[:, :4].any() == left, s.get("cull_face")
        assert c[:, 4:].all() == right and c[:, 4:].any() == right, s.get("cull_face")


def test_flat_shading_takes_the_provoking_vertex():
    require_mesa()
    tri = {"viewport": [8, 8], "mesh": {"positions": [[-1, -1, 0], [1, -1, 0], [-1, 1, 0]],
                                        "colors": [R, G, B], "triangles": [[0, 1, 2]]}}
    smooth, flat, flat_first = render_images([
        tri, {**tri, "shade_model": "FLAT"}, {**tri, "shade_model": "flat", "provoking_vertex": "GL_FIRST"}])
    c = covered(flat)
    # Pixel centres with x + y < 8 in window coordinates (those on the hypotenuse x + y = 8
    # are not covered: it is a right edge, not owned).
    assert c.sum() == 28
    np.testing.assert_array_equal(flat[c], np.broadcast_to(B, (28, 4)))  # last vertex
    assert len({tuple(p) for p in smooth[c]}) > 10  # smooth really interpolates
    assert image_info()["provoking_vertex"], "Mesa 22.3 exposes glProvokingVertex"
    np.testing.assert_array_equal(flat_first[c], np.broadcast_to(R, (28, 4)))


def test_unclamped_colours_survive_without_fragment_clamping():
    require_mesa()
    hot = [2.0, -1.0, 0.5, 3.0]
    q = quad_scene(rect(-1, -1, 1, 1), [hot] * 4, 4, 4)
    lit = quad_scene(rect(-1, -1, 1, 1), None, 4, 4, lighting=True,
                     lights=[{"enabled": True, "diffuse": [3, 2, 1, 1], "position": [0, 0, 1, 0]}],
                     material={"diffuse": [1, 1, 1, 0.5], "ambient": [0, 0, 0, 1]})
    raw = dict(clamp_vertex_color=False, clamp_fragment_color=False)
    images = render_images([
        {**q, **raw},
        {**q, "clamp_vertex_color": False},  # fragment clamping (default on) clamps
        {**q, "clamp_fragment_color": False},  # vertex clamping (default on) clamps
        q,
        {**lit, **raw},
        lit,
    ])
    expect = [hot, [1, 0, 0.5, 1], [1, 0, 0.5, 1], [1, 0, 0.5, 1], [3, 2, 1, 0.5], [1, 1, 1, 0.5]]
    for img, e in zip(images, expect):
        np.testing.assert_allclose(img, np.broadcast_to(e, img.shape), rtol=0, atol=1e-6)


def _faceted_sphere(stacks=10, slices=14):
    th = np.linspace(0, np.pi, stacks + 1)
    ph = np.linspace(0, 2 * np.pi, slices + 1)
    t, p = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.cos(t), -np.sin(t) * np.sin(p)], -1).reshape(-1, 3)
    idx = np.arange((stacks + 1) * (slices + 1)).reshape(stacks + 1, slices + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -1)[:-1].reshape(-1, 3), np.stack([a, c, d], -1)[1:].reshape(-1, 3)])
    pos = v[tri]  # (M, 3, 3): unshared corners
    n = np.cross(pos[:, 1] - pos[:, 0], pos[:, 2] - pos[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert (np.einsum("ij,ij->i", n, pos.mean(1)) > 0).all()  # outward = counter-clockwise
    m = len(tri)
    return pos.reshape(-1, 3), np.repeat(n, 3, axis=0), np.arange(3 * m).reshape(m, 3)


def _hit_face(pos, tri, mvp):
    """Index of the nearest face whose projection contains NDC (0, 0), and its smallest
    barycentric (to be sure the centre pixel is well inside it)."""
    clip = np.c_[pos, np.ones(len(pos))] @ mvp.T
    ndc = clip[:, :3] / clip[:, 3:]
    best, best_z, margin = None, np.inf, 0.0
    for f, (i, j, k) in enumerate(tri):
        p0, p1, p2 = ndc[i, :2], ndc[j, :2], ndc[k, :2]
        m = np.array([p1 - p0, p2 - p0]).T
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        u, v = np.linalg.solve(m, -p0)
        bary = np.array([1 - u - v, u, v])
        if bary.min() >= 0:
            z = bary @ ndc[[i, j, k], 2]
            if z < best_z:
                best, best_z, margin = f, z, bary.min()
    return best, margin


def test_lit_centre_pixel_agrees_with_the_vertex_oracle():
    """A faceted sphere lit by a directional light with an infinite viewer: the three
    corners of a face share its normal, so Mesa lights them identically and the centre
    pixel must be exactly that colour (to float32 rounding of the perspective-correct
    interpolation: alpha comes back 1 ulp off). The same with separate specular. A back-facing (clockwise) quad with two-sided
    lighting takes the oracle's back colour."""
    require_mesa()
    pos, nrm, tri = _faceted_sphere()
    rot = look_at([0.8, 0.6, 2.7], [0.0, 0.0, 0.0], [0.1, 1.0, 0.0])  # off-axis view
    proj = perspective(40.0, 1.0, 0.5, 10.0)
    sphere = {
        "viewport": [33, 33], "modelview": rot.tolist(), "projection": proj.tolist(),
        "light_modelview": rot.tolist(),
        "lighting": True,
        "lights": [{"enabled": True, "position": [0.4, 0.8, 0.6, 0.0], "diffuse": [0.9, 0.8, 0.7, 1],
                    "specular": [1, 1, 1, 1], "ambient": [0.05, 0.05, 0.1, 1]}],
        "material": {"diffuse": [0.6, 0.7, 0.2, 0.8], "specular": [0.5, 0.5, 0.5, 1], "shininess": 12},
        "cull_face": {"enabled": True},
        "mesh": {"positions": pos.tolist(), "normals": nrm.tolist(), "triangles": tri.tolist()},
    }
    back = {
        "viewport": [4, 4], "lighting": True, "light_model": {"two_side": True},
        "lights": [{"enabled": True, "position": [0, 0, 1, 0]}],
        "material": {"front": {"diffuse": [0.1, 0.9, 0.1, 1]}, "back": {"diffuse": [0.9, 0.2, 0.1, 1]}},
        "mesh": {"positions": [[-1, -1, 0], [-1, 1, 0], [1, 1, 0], [1, -1, 0]],  # clockwise
                 "normals": [[0, 0, -1]] * 4, "triangles": [[0, 1, 2], [0, 2, 3]]},
    }
    separate = {**sphere, "light_model": {"color_control": "SEPARATE_SPECULAR_COLOR"}}
    img, back_img, sep_img = render_images([sphere, back, separate])
    oracle, back_oracle, sep_oracle = shade_vertices([sphere, back, separate])
    face, margin = _hit_face(pos, tri, proj @ rot)
    assert face is not None and margin > 0.1
    corners = oracle["front"][tri[face]]
    np.testing.assert_allclose(corners, np.broadcast_to(corners[0], (3, 4)), rtol=0, atol=1e-7)
    np.testing.assert_allclose(img[16, 16], corners[0], rtol=0, atol=2e-6)
    assert 0.05 < img[16, 16, :3].min() and img[16, 16, :3].max() < 1  # really lit, not clamped
    # Separate specular: the pixel is primary + secondary (the secondary alpha is 0).
    k = tri[face][0]
    total = sep_oracle["front"][k] + sep_oracle["front_secondary"][k]
    assert total.max() < 1 and sep_oracle["front_secondary"][k, :3].min() > 0.05
    np.testing.assert_allclose(sep_img[16, 16], total, rtol=0, atol=2e-6)
    np.testing.assert_allclose(back_img, np.broadcast_to(back_oracle["back"][0], (4, 4, 4)), rtol=0, atol=2e-6)
    assert not np.allclose(back_oracle["back"][0], back_oracle["front"][0])


def test_depth_test_and_camera():
    require_mesa()
    # Two overlapping quads, the near one (z = -0.5 in NDC) submitted first.
    near_first = quad_scene(rect(-1, -1, 1, 1, -0.5) + rect(-1, -1, 1, 1, 0.5), [R] * 4 + [G] * 4, 4, 4)
    near_first["mesh"]["triangles"] = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
    no_depth = {**near_first, "depth_test": False}
    # Camera: eye 2 units in front of a unit quad with fovy 90: the quad fills the middle half.
    cam = quad_scene(rect(-1, -1, 1, 1), None, 16, 16,
                     camera={"eye": [0, 0, 2], "center": [0, 0, 0], "fovy": 90, "near": 1, "far": 3})
    a, b, c = render_images([near_first, no_depth, cam])
    assert (a == R).all() and (b == G).all()
    expect = np.zeros((16, 16), bool)
    expect[4:12, 4:12] = True
    np.testing.assert_array_equal(covered(c), expect)


def test_timed_render_and_errors():
    require_mesa()
    pos, nrm, tri = _faceted_sphere(6, 8)
    scene = {"viewport": [32, 32], "lighting": True, "lights": [{"enabled": True}],
             "projection": np.diag([0.8, 0.8, 0.5, 1.0]).tolist(),
             "mesh": {"positions": pos.tolist(), "normals": nrm.tolist(), "triangles": tri.tolist()}}
    r = render_images_timed(scene, repeats=5, warmup=1)
    assert r["times"].shape == (5,) and (r["times"] > 0).all() and r["median"] > 0
    assert "llvmpipe" in r["renderer"]
    np.testing.assert_array_equal(r["image"], render_images([scene])[0])
    with pytest.raises(MesaImageError, match=r"mesh\.primitive.*not supported"):
        render_images([{"mesh": {"primitive": {"type": "sphere"}}}])
    with pytest.raises(MesaImageError, match=r"scene 1: mesh\.triangles"):
        render_images([scene, {"mesh": {"positions": [[0, 0, 0]], "triangles": [[0, 0, 1]]}}])
    with pytest.raises(MesaImageError, match="lights\\[0\\].spot_cutoff"):
        render_images([{**scene, "lights": [{"spot_cutoff": 100}]}])
    with pytest.raises(MesaImageError, match="camera"):
        render_images([{**scene, "camera": {"eye": [0, 0, 1]}}])
