"""The vertex oracle's GL side: runs only in the child process (PyOpenGL imported lazily).

:class:`Child` creates a fresh OSMesa context per plan (from :mod:`.vertex_plan`), sets the
lighting state, and reads Mesa's lit colours back through feedback mode and, for the
secondary colour, an RGBA32F framebuffer object (see :mod:`.vertex_oracle`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .vertex_plan import _CORNER0, MesaOracleError

_FLOATS_PER_TRIANGLE = 2 + 2 + 3 * 12  # pass-through token+tag, polygon token+count, 3 x (xyzw rgba stpq)
_BATCH = 4096  # triangles per feedback buffer
_TILE_COLS = 256  # FBO tiles (2x2 pixels) per row


class Child:
    """Mesa through OSMesa, lighting every vertex of a plan (PyOpenGL is imported here)."""

    def __init__(self) -> None:
        import OpenGL  # noqa: PLC0415

        # No automatic glGetError after each call: it is invalid inside glBegin/glEnd for
        # the raw entry points of the hot loop. Errors are checked explicitly instead.
        OpenGL.ERROR_CHECKING = False
        from OpenGL import GL, osmesa  # noqa: PLC0415
        from OpenGL.raw.GL.VERSION import GL_1_0 as raw  # noqa: PLC0415

        self.GL, self.osmesa, self.raw = GL, osmesa, raw

    # --- context -------------------------------------------------------------------
    def make_context(self):
        GL, osmesa = self.GL, self.osmesa
        import ctypes  # noqa: PLC0415

        ctx = osmesa.OSMesaCreateContextExt(osmesa.OSMESA_RGBA, 24, 0, 0, None)
        if not ctx:
            raise MesaOracleError("OSMesaCreateContextExt failed")
        self._window = (ctypes.c_ubyte * (16 * 16 * 4))()
        if not osmesa.OSMesaMakeCurrent(ctx, self._window, GL.GL_UNSIGNED_BYTE, 16, 16):
            raise MesaOracleError("OSMesaMakeCurrent failed")
        return ctx

    def destroy_context(self, ctx) -> None:
        self.osmesa.OSMesaDestroyContext(ctx)

    # --- state ---------------------------------------------------------------------
    def _gl(self, path: str, fn, *args):
        fn(*args)
        err = self.GL.glGetError()
        if err != self.GL.GL_NO_ERROR:
            name = {0x500: "GL_INVALID_ENUM", 0x501: "GL_INVALID_VALUE", 0x502: "GL_INVALID_OPERATION"}.get(err, hex(err))
            shown = [a.tolist() if isinstance(a, np.ndarray) else a for a in args]
            raise MesaOracleError(f"{path}: OpenGL rejected {shown!r} with {name}")

    def apply_state(self, plan: dict) -> None:
        GL = self.GL
        g = lambda name: getattr(GL, "GL_" + name)  # noqa: E731
        GL.glMatrixMode(GL.GL_MODELVIEW)
        GL.glLoadMatrixd(np.asarray(plan["light_modelview"], np.float64).T.copy())
        for i, light in enumerate(plan["lights"]):
            lid = GL.GL_LIGHT0 + i
            p = f"lights[{i}]"
            if light["enabled"]:
                self._gl(f"{p}.enabled", GL.glEnable, lid)
            for k in ("ambient", "diffuse", "specular", "position"):
                if k in light:
                    self._gl(f"{p}.{k}", GL.glLightfv, lid, g(k.upper()), np.asarray(light[k], np.float32))
            if "spot_direction" in light:
                self._gl(f"{p}.spot_direction", GL.glLightfv, lid, GL.GL_SPOT_DIRECTION,
                         np.asarray(light["spot_direction"], np.float32))
            for k in ("spot_exponent", "spot_cutoff", "constant_attenuation", "linear_attenuation",
                      "quadratic_attenuation"):
                if k in light:
                    self._gl(f"{p}.{k}", GL.glLightf, lid, g(k.upper()), float(light[k]))
        for face, key, values, path in plan["material"]:
            if key == "shininess":
                self._gl(path, GL.glMaterialf, g(face), GL.GL_SHININESS, float(values[0]))
            else:
                self._gl(path, GL.glMaterialfv, g(face), g(key.upper()), np.asarray(values, np.float32))
        lm = plan["light_model"]
        if "ambient" in lm:
            self._gl("light_model.ambient", GL.glLightModelfv, GL.GL_LIGHT_MODEL_AMBIENT,
                     np.asarray(lm["ambient"], np.float32))
        if "local_viewer" in lm:
            self._gl("light_model.local_viewer", GL.glLightModeli, GL.GL_LIGHT_MODEL_LOCAL_VIEWER, int(lm["local_viewer"]))
        if "two_side" in lm:
            self._gl("light_model.two_side", GL.glLightModeli, GL.GL_LIGHT_MODEL_TWO_SIDE, int(lm["two_side"]))
        if "color_control" in lm:
            self._gl("light_model.color_control", GL.glLightModeli, GL.GL_LIGHT_MODEL_COLOR_CONTROL,
                     g(lm["color_control"]))
        cm = plan.get("color_material")
        if cm is not None:
            # glColorMaterial before glEnable(GL_COLOR_MATERIAL), after the glMaterial calls.
            self._gl("color_material", GL.glColorMaterial, g(cm["face"]), g(cm["mode"]))
            if cm["enabled"]:
                self._gl("color_material.enabled", GL.glEnable, GL.GL_COLOR_MATERIAL)
        if plan["lighting"]:
            GL.glEnable(GL.GL_LIGHTING)
        if plan["normalize"]:
            GL.glEnable(GL.GL_NORMALIZE)
        if plan["rescale_normal"]:
            GL.glEnable(GL.GL_RESCALE_NORMAL)
        if "clamp_vertex_color" in plan:
            self._gl("clamp_vertex_color", GL.glClampColor, GL.GL_CLAMP_VERTEX_COLOR,
                     GL.GL_TRUE if plan["clamp_vertex_color"] else GL.GL_FALSE)
        # The drawing modelview.
        GL.glMatrixMode(GL.GL_MODELVIEW)
        if "camera_rot" in plan:
            GL.glLoadIdentity()
            GL.glMultMatrixf(np.asarray(plan["camera_rot"], np.float32).T.copy())
            ex, ey, ez = plan["camera_eye"]
            GL.glTranslated(-ex, -ey, -ez)
        else:
            GL.glLoadMatrixd(np.asarray(plan["modelview"], np.float64).T.copy())
        GL.glDisable(GL.GL_CULL_FACE)
        GL.glDisable(GL.GL_DEPTH_TEST)
        GL.glPolygonMode(GL.GL_FRONT_AND_BACK, GL.GL_FILL)
        GL.glFrontFace(GL.GL_CCW)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaOracleError(f"OpenGL error {err:#x} after setting the scene state")

    # --- drawing -------------------------------------------------------------------
    def _draw_triangles(self, plan: dict, items, per_triangle) -> None:
        """items: iterable of (vertex index, back?) ; per_triangle(t, i, back) is called
        before each triangle (outside glBegin/glEnd). Uses the raw entry points (no
        PyOpenGL wrapper) in this hot loop; errors are checked by the caller."""
        GL = self.GL
        from OpenGL.raw.GL.VERSION import GL_1_0 as r  # noqa: PLC0415

        pos, nrm, col, helpers = plan["_pos"], plan["_nrm"], plan["_col"], plan["_helpers"]
        proj = plan["_proj_cm"]
        glBegin, glEnd, glColor4d, glNormal3d, glVertex4d = (
            r.glBegin, r.glEnd, r.glColor4d, r.glNormal3d, r.glVertex4d)
        glMatrixMode, glLoadMatrixd = r.glMatrixMode, r.glLoadMatrixd
        PROJECTION, MODELVIEW, TRIANGLES = GL.GL_PROJECTION, GL.GL_MODELVIEW, GL.GL_TRIANGLES
        for t, (i, back) in enumerate(items):
            per_triangle(t, i, back)
            glMatrixMode(PROJECTION)
            glLoadMatrixd(proj[i])
            glMatrixMode(MODELVIEW)
            h = helpers[i]
            corners = (pos[i], h[4:8], h[0:4]) if back else (pos[i], h[0:4], h[4:8])
            c, n = col[i], nrm[i]
            glBegin(TRIANGLES)
            for v in corners:
                glColor4d(c[0], c[1], c[2], c[3])
                glNormal3d(n[0], n[1], n[2])
                glVertex4d(v[0], v[1], v[2], v[3])
            glEnd()

    def feedback_colors(self, plan: dict) -> tuple[np.ndarray, np.ndarray]:
        import ctypes  # noqa: PLC0415

        GL, raw = self.GL, self.raw
        n = len(plan["_pos"])
        items = [(i, back) for back in (False, True) for i in range(n)]
        out = np.full((len(items), 4), np.nan, np.float32)
        vw = 64
        GL.glViewport(0, 0, vw, vw)
        expect_xy = (_CORNER0[0] + 1) * vw / 2
        for start in range(0, len(items), _BATCH):
            chunk = items[start:start + _BATCH]
            size = _FLOATS_PER_TRIANGLE * len(chunk) + 16
            buf = (ctypes.c_float * size)()
            raw.glFeedbackBuffer(size, GL.GL_4D_COLOR_TEXTURE, buf)
            raw.glRenderMode(GL.GL_FEEDBACK)
            self._draw_triangles(plan, chunk, lambda t, i, back: raw.glPassThrough(float(start + t)))
            count = raw.glRenderMode(GL.GL_RENDER)
            if count < 0:
                raise MesaOracleError("feedback buffer overflow")
            fb = np.frombuffer(buf, dtype=np.float32, count=count)
            k, tag = 0, None
            seen = 0
            while k < count:
                token = int(fb[k])
                if token == GL.GL_PASS_THROUGH_TOKEN:
                    tag = int(fb[k + 1])
                    k += 2
                elif token == GL.GL_POLYGON_TOKEN:
                    nv = int(fb[k + 1])
                    if nv != 3 or tag is None:
                        raise MesaOracleError(f"unexpected feedback polygon with {nv} vertices (tag {tag})")
                    v0 = fb[k + 2:k + 2 + 12]
                    if abs(v0[0] - expect_xy) > 1e-2 or abs(v0[1] - expect_xy) > 1e-2 or abs(v0[3] - 1) > 1e-3:
                        raise MesaOracleError(
                            f"feedback corner 0 of triangle {tag} is at {v0[:4]}, expected ({expect_xy}, {expect_xy}, *, 1)")
                    out[tag] = v0[4:8]
                    seen += 1
                    tag = None
                    k += 2 + 12 * nv
                else:
                    raise MesaOracleError(f"unexpected feedback token {token} at {k}")
            if seen != len(chunk):
                raise MesaOracleError(f"feedback returned {seen} triangles, expected {len(chunk)} (some were clipped or culled)")
        if np.isnan(out).any():
            raise MesaOracleError("feedback did not return every vertex")
        return out[:n], out[n:]

    def secondary_colors(self, plan: dict) -> tuple[np.ndarray, np.ndarray]:
        GL = self.GL
        n = len(plan["_pos"])
        items = [(i, back) for back in (False, True) for i in range(n)]
        tiles = len(items)
        width = 2 * min(tiles, _TILE_COLS)
        height = 2 * ((tiles + _TILE_COLS - 1) // _TILE_COLS)
        fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        rb_color, rb_depth = GL.glGenRenderbuffers(2)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb_color)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA32F, width, height)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, rb_color)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb_depth)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, width, height)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, rb_depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise MesaOracleError(f"RGBA32F framebuffer incomplete: {status:#x}")
        GL.glDrawBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glClampColor(GL.GL_CLAMP_FRAGMENT_COLOR, GL.GL_FALSE)
        GL.glClampColor(GL.GL_CLAMP_READ_COLOR, GL.GL_FALSE)
        sentinel = -12345.0
        GL.glClearColor(sentinel, sentinel, sentinel, sentinel)
        GL.glClear(GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT)
        # A 1x1 zero texture in REPLACE mode: the primary colour becomes (0,0,0,0) and the
        # colour sum that follows texturing adds the secondary colour.
        tex = GL.glGenTextures(1)
        GL.glBindTexture(GL.GL_TEXTURE_2D, tex)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_NEAREST)
        GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_NEAREST)
        GL.glTexImage2D(GL.GL_TEXTURE_2D, 0, GL.GL_RGBA32F, 1, 1, 0, GL.GL_RGBA, GL.GL_FLOAT,
                        np.zeros(4, np.float32))
        GL.glTexEnvi(GL.GL_TEXTURE_ENV, GL.GL_TEXTURE_ENV_MODE, GL.GL_REPLACE)
        GL.glEnable(GL.GL_TEXTURE_2D)
        GL.glShadeModel(GL.GL_FLAT)
        GL.glProvokingVertex(GL.GL_FIRST_VERTEX_CONVENTION)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaOracleError(f"OpenGL error {err:#x} while setting up the secondary-colour pass")

        def viewport(t, i, back):
            GL.glViewport(2 * (t % _TILE_COLS), 2 * (t // _TILE_COLS), 2, 2)

        self._draw_triangles(plan, items, viewport)
        GL.glFinish()
        pix = GL.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_FLOAT)
        pix = np.asarray(pix, np.float32).reshape(height, width, 4)
        t = np.arange(tiles)
        out = pix[2 * (t // _TILE_COLS), 2 * (t % _TILE_COLS)]
        if np.any(np.all(out == sentinel, axis=1)):
            raise MesaOracleError("secondary-colour pass left a tile uncovered")
        # Restore the feedback state (not needed afterwards, but keep the context tidy).
        GL.glDisable(GL.GL_TEXTURE_2D)
        GL.glShadeModel(GL.GL_SMOOTH)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, 0)
        return out[:n], out[n:]

    def shade(self, plan: dict) -> dict[str, np.ndarray]:
        import ctypes  # noqa: PLC0415

        # Plain Python floats for the hot loop (the raw entry points take C doubles).
        plan["_pos"] = [tuple(p) for p in plan["positions"]]
        plan["_nrm"] = [tuple(p) for p in plan["normals"]]
        plan["_col"] = [tuple(p) for p in plan["colors"]]
        h = np.asarray(plan["helpers"], np.float64)
        plan["_helpers"] = [tuple(row) for row in h[:, :8].tolist()]
        # column-major projection matrices for glLoadMatrixd
        plan["_proj_cm"] = [(ctypes.c_double * 16)(*p.reshape(4, 4).T.reshape(-1)) for p in h[:, 8:24]]
        ctx = self.make_context()
        # On an error the context is left alive (not destroyed): it may be mid-feedback,
        # and OSMesaDestroyContext can crash then. The child process ends soon anyway.
        self.apply_state(plan)
        front, back = self.feedback_colors(plan)
        result = {"front": front, "back": back}
        if plan["separate_specular"]:
            fs, bs = self.secondary_colors(plan)
            result["front_secondary"], result["back_secondary"] = fs, bs
        err = self.GL.glGetError()
        if err != self.GL.GL_NO_ERROR:
            raise MesaOracleError(f"OpenGL error {err:#x} while drawing")
        self.destroy_context(ctx)
        return result


def child_main(argv: list[str]) -> int:
    """``--probe`` (print GL_VERSION | GL_RENDERER) or ``IN.json OUT.npz`` (shade every plan)."""
    child = Child()
    if argv[:1] == ["--probe"]:
        ctx = child.make_context()
        renderer = child.GL.glGetString(child.GL.GL_RENDERER).decode()
        version = child.GL.glGetString(child.GL.GL_VERSION).decode()
        child.destroy_context(ctx)
        print(f"{version} | {renderer}")
        return 0
    inp, out = argv
    plans = json.loads(Path(inp).read_text())
    arrays: dict[str, np.ndarray] = {}
    errors: dict[str, str] = {}
    for i, plan in enumerate(plans):
        try:
            for k, v in child.shade(plan).items():
                arrays[f"{i}/{k}"] = v
        except MesaOracleError as exc:
            errors[str(i)] = str(exc)
    np.savez(out, errors=np.array(json.dumps(errors)), **arrays)
    return 0
