"""The image oracle's GL side: runs only in the child process (PyOpenGL imported lazily).

:class:`ImageChild` draws a plan of :mod:`.image_plan` into an RGBA32F framebuffer object
with Mesa's fixed-function pipeline; :class:`GLSLChild` binds the per-fragment program of
:mod:`.glsl_program` first (see :mod:`.image_oracle` and :mod:`.glsl_oracle`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .glsl_program import program_source
from .image_plan import MesaImageError
from .vertex_child import Child
from .vertex_plan import MesaOracleError

class ImageChild(Child):
    """The vertex child's context and lighting state, drawing a whole scene into an FBO."""

    def _fbo(self, width: int, height: int, depth: str):
        GL = self.GL
        fbo = GL.glGenFramebuffers(1)
        GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, fbo)
        rb_color, rb_depth = GL.glGenRenderbuffers(2)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb_color)
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA32F, width, height)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, rb_color)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, rb_depth)
        fmt = GL.GL_DEPTH_COMPONENT32F if depth == "32F" else GL.GL_DEPTH_COMPONENT24
        GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, fmt, width, height)
        GL.glFramebufferRenderbuffer(GL.GL_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, rb_depth)
        status = GL.glCheckFramebufferStatus(GL.GL_FRAMEBUFFER)
        if status != GL.GL_FRAMEBUFFER_COMPLETE:
            raise MesaImageError(f"RGBA32F framebuffer {width}x{height} (depth {depth}) incomplete: {status:#x}")
        GL.glDrawBuffer(GL.GL_COLOR_ATTACHMENT0)
        GL.glReadBuffer(GL.GL_COLOR_ATTACHMENT0)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaImageError(f"OpenGL error {err:#x} while creating the {width}x{height} framebuffer")

    def _buffer(self, target, data: np.ndarray):
        GL = self.GL
        buf = GL.glGenBuffers(1)
        GL.glBindBuffer(target, buf)
        GL.glBufferData(target, data.nbytes, data, GL.GL_STATIC_DRAW)
        return buf

    def _read(self, width: int, height: int) -> np.ndarray:
        import ctypes  # noqa: PLC0415

        GL = self.GL
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 4)
        pix = np.empty((height, width, 4), np.float32)
        self.raw.glReadPixels(0, 0, width, height, GL.GL_RGBA, GL.GL_FLOAT, pix.ctypes.data_as(ctypes.c_void_p))
        return pix[::-1].copy()  # GL's row 0 is the bottom row

    def render(self, plan: dict, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        import time  # noqa: PLC0415

        GL = self.GL
        g = lambda name: getattr(GL, "GL_" + name)  # noqa: E731
        w, h = plan["width"], plan["height"]
        ctx = self.make_context()
        self.renderer = GL.glGetString(GL.GL_RENDERER).decode()
        self._fbo(w, h, plan["depth"])
        GL.glViewport(0, 0, w, h)
        for cap in (GL.GL_DITHER, GL.GL_MULTISAMPLE, GL.GL_BLEND):
            GL.glDisable(cap)
        # The vertex oracle's lighting state (it leaves cull/depth off and FrontFace CCW;
        # everything it does not set keeps the fresh context's default).
        self.apply_state(plan)
        self._gl("clamp_vertex_color", GL.glClampColor, GL.GL_CLAMP_VERTEX_COLOR,
                 GL.GL_TRUE if plan["clamp_vertex_color"] else GL.GL_FALSE)
        self._gl("clamp_fragment_color", GL.glClampColor, GL.GL_CLAMP_FRAGMENT_COLOR,
                 GL.GL_TRUE if plan["clamp_fragment_color"] else GL.GL_FALSE)
        self._gl("(read clamp)", GL.glClampColor, GL.GL_CLAMP_READ_COLOR, GL.GL_FALSE)
        GL.glMatrixMode(GL.GL_PROJECTION)
        GL.glLoadMatrixd(np.asarray(plan["draw_projection"], np.float64).T.copy())
        GL.glMatrixMode(GL.GL_MODELVIEW)
        GL.glLoadMatrixd(np.asarray(plan["draw_modelview"], np.float64).T.copy())
        self._gl("shade_model", GL.glShadeModel, g(plan["shade_model"]))
        self._gl("provoking_vertex", GL.glProvokingVertex,
                 GL.GL_FIRST_VERTEX_CONVENTION if plan["provoking_vertex"] == "FIRST" else GL.GL_LAST_VERTEX_CONVENTION)
        if plan["cull_enabled"]:
            GL.glEnable(GL.GL_CULL_FACE)
        self._gl("cull_face.mode", GL.glCullFace, g(plan["cull_mode"]))
        self._gl("front_face", GL.glFrontFace, g(plan["front_face"]))
        GL.glDepthFunc(GL.GL_LESS)
        GL.glDepthMask(GL.GL_TRUE)
        GL.glClearDepth(1.0)
        if plan["depth_test"]:
            GL.glEnable(GL.GL_DEPTH_TEST)
        else:
            GL.glDisable(GL.GL_DEPTH_TEST)
        GL.glClearColor(*plan["clear_color"])
        # Current normal / colour for attributes the mesh does not give.
        GL.glNormal3d(0.0, 0.0, 1.0)
        GL.glColor4d(*plan["current_color"])
        # Mesh as buffer-object vertex arrays.
        pos = np.ascontiguousarray(arrays["positions"], np.float32)
        self._buffer(GL.GL_ARRAY_BUFFER, pos)
        GL.glEnableClientState(GL.GL_VERTEX_ARRAY)
        GL.glVertexPointer(plan["pos_size"], GL.GL_FLOAT, 0, None)
        if plan["has_normals"]:
            self._buffer(GL.GL_ARRAY_BUFFER, np.ascontiguousarray(arrays["normals"], np.float32))
            GL.glEnableClientState(GL.GL_NORMAL_ARRAY)
            GL.glNormalPointer(GL.GL_FLOAT, 0, None)
        if plan["has_colors"]:
            self._buffer(GL.GL_ARRAY_BUFFER, np.ascontiguousarray(arrays["colors"], np.float32))
            GL.glEnableClientState(GL.GL_COLOR_ARRAY)
            GL.glColorPointer(4, GL.GL_FLOAT, 0, None)
        tri = np.ascontiguousarray(arrays["triangles"], np.uint32)
        self._buffer(GL.GL_ELEMENT_ARRAY_BUFFER, tri)
        count = int(tri.size)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaImageError(f"OpenGL error {err:#x} after setting the scene state")

        clear_bits = GL.GL_COLOR_BUFFER_BIT | GL.GL_DEPTH_BUFFER_BIT
        from OpenGL.raw.GL.VERSION.GL_1_1 import glDrawElements  # noqa: PLC0415

        glClear, glFinish = self.raw.glClear, self.raw.glFinish
        TRI, UINT = GL.GL_TRIANGLES, GL.GL_UNSIGNED_INT

        def frame() -> None:
            glClear(clear_bits)
            if count:
                glDrawElements(TRI, count, UINT, None)
            glFinish()

        frame()
        result = {"image": self._read(w, h)}
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaImageError(f"OpenGL error {err:#x} while drawing")
        if plan["repeats"]:
            for _ in range(plan["warmup"]):
                frame()
            times = np.empty(plan["repeats"])
            clock = time.perf_counter
            for k in range(plan["repeats"]):
                t0 = clock()
                frame()
                times[k] = clock() - t0
            # The timed frames must draw the same image as the first.
            if not np.array_equal(self._read(w, h), result["image"], equal_nan=True):
                raise MesaImageError("timed frames drew a different image from the first frame")
            result["times"] = times
            # The same frames without the draw (clear + glFinish only), for reference.
            clear_times = np.empty(plan["repeats"])
            for k in range(plan["repeats"]):
                t0 = clock()
                glClear(clear_bits)
                glFinish()
                clear_times[k] = clock() - t0
            result["clear_times"] = clear_times
        self.destroy_context(ctx)
        return result

    def probe(self) -> dict:
        GL = self.GL
        ctx = self.make_context()
        info = {
            "renderer": GL.glGetString(GL.GL_RENDERER).decode(),
            "version": GL.glGetString(GL.GL_VERSION).decode(),
            "max_renderbuffer_size": int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE)),
        }
        try:
            self._fbo(4, 4, "32F")
            GL.glProvokingVertex(GL.GL_FIRST_VERTEX_CONVENTION)
            first = int(GL.glGetIntegerv(GL.GL_PROVOKING_VERTEX)) == GL.GL_FIRST_VERTEX_CONVENTION
            info["provoking_vertex"] = bool(first and GL.glGetError() == GL.GL_NO_ERROR)
            GL.glClampColor(GL.GL_CLAMP_READ_COLOR, GL.GL_FALSE)
            GL.glClearColor(2.0, -1.0, 0.5, 1.0)
            GL.glClear(GL.GL_COLOR_BUFFER_BIT)
            info["clear_probe"] = self._read(4, 4)[0, 0].tolist()
            err = GL.glGetError()
            if err != GL.GL_NO_ERROR:
                info["error"] = f"OpenGL error {err:#x}"
        except MesaOracleError as exc:
            info["error"] = str(exc)
        self.destroy_context(ctx)
        return info


class GLSLChild(ImageChild):
    """The image child with the generated program bound after the fixed-function state
    (which the program reads through the built-in uniforms) is set."""

    def _compile(self, kind, source: str, what: str):
        GL = self.GL
        sh = GL.glCreateShader(kind)
        GL.glShaderSource(sh, source)
        GL.glCompileShader(sh)
        if not GL.glGetShaderiv(sh, GL.GL_COMPILE_STATUS):
            log = GL.glGetShaderInfoLog(sh)
            raise MesaImageError(f"{what} shader does not compile: {log!r}\n{source}")
        return sh

    def apply_state(self, plan: dict) -> None:
        super().apply_state(plan)
        GL = self.GL
        vs, fs = program_source(plan)
        prog = GL.glCreateProgram()
        GL.glAttachShader(prog, self._compile(GL.GL_VERTEX_SHADER, vs, "vertex"))
        GL.glAttachShader(prog, self._compile(GL.GL_FRAGMENT_SHADER, fs, "fragment"))
        GL.glLinkProgram(prog)
        if not GL.glGetProgramiv(prog, GL.GL_LINK_STATUS):
            raise MesaImageError(f"GLSL program does not link: {GL.glGetProgramInfoLog(prog)!r}")
        GL.glUseProgram(prog)
        err = GL.glGetError()
        if err != GL.GL_NO_ERROR:
            raise MesaImageError(f"OpenGL error {err:#x} while binding the GLSL program")


def child_main(argv: list[str], child_class: type | None = None) -> int:
    """``--probe`` (print the FBO probe as JSON) or ``IN.json OUT.npz`` (draw every plan)."""
    child = (child_class or ImageChild)()
    if argv[:1] == ["--probe"]:
        print(json.dumps(child.probe()))
        return 0
    inp, out = argv
    spec = json.loads(Path(inp).read_text())
    plans = spec["plans"]
    outputs: dict[str, np.ndarray] = {}
    errors: dict[str, str] = {}
    with np.load(Path(inp).parent / spec["arrays"]) as data:
        for i, plan in enumerate(plans):
            prefix = f"{i}/"
            arrays = {k[len(prefix):]: data[k] for k in data.files if k.startswith(prefix)}
            try:
                for k, v in child.render(plan, arrays).items():
                    outputs[f"{i}/{k}"] = v
            except MesaOracleError as exc:
                errors[str(i)] = str(exc)
    meta = {"renderer": getattr(child, "renderer", "")}
    np.savez(out, errors=np.array(json.dumps(errors)), meta=np.array(json.dumps(meta)), **outputs)
    return 0
