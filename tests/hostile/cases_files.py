"""Cases: the files around a scene (mesh files, ones that escape the scene's folder,
non-regular files), the outputs (bad paths and extensions, outputs that name an input,
unwritable folders), fit targets and options, and command-line misuse."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from .harness import OBJ, case, npy, scene

SHADE = "shade scene.json -o out.npy"
F = "scene.json"
MESH = "mesh file"


def mesh_scene(name):
    return scene(mesh={"file": name})


def bad_mesh(id, category, name, content, *says, argv=SHADE, **kw):
    files = {F: mesh_scene(name), **({name: content} if content is not None else {})}
    return case(id, category, argv, 2, ("mesh.file", *says), files=files, **kw)


def fifo(name):
    return lambda d: os.mkfifo(d / name)


def symlink(name, target):
    def make(d):
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(target, d / name)
    return make


def folder(name):
    return lambda d: (d / name).mkdir(parents=True)


def stl_binary(n_declared, n_real):
    return b"\0" * 80 + struct.pack("<I", n_declared) + b"\0" * (50 * n_real)


MESH_FILES = [
    bad_mesh("missing", "bad mesh files", "missing.obj", None, "does not exist"),
    bad_mesh("extension_txt", "bad mesh files", "m.txt", OBJ, "unsupported extension '.txt'"),
    bad_mesh("garbage_obj", "bad mesh files", "m.obj", b"\x00\xff garbage \x13" * 50, "m.obj"),
    bad_mesh("garbage_ply", "bad mesh files", "m.ply", b"ply\nformat nonsense\nend_header\n\x00\x01", "m.ply"),
    bad_mesh("truncated_stl", "bad mesh files", "m.stl", stl_binary(10, 3)[:-7], "m.stl"),
    bad_mesh("points_only_obj", "bad mesh files", "m.obj", "v 0 0 0\nv 1 0 0\n", "no triangles"),
    bad_mesh("empty_obj", "bad mesh files", "m.obj", "", "m.obj"),
    bad_mesh("nan_vertex", "bad mesh files", "m.obj", "v nan 0 -1\nv 1 0 -1\nv 0 1 -1\nf 1 2 3\n", "NaN"),
    bad_mesh("ply_declares_1e12", "bad mesh files", "m.ply",
             "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n"
             "property float y\nproperty float z\nend_header\n", "1000000000000 vertices"),
    bad_mesh("off_declares_1e10", "bad mesh files", "m.off", "OFF\n10000000000 1 0\n0 0 0\n", "10000000000 vertices"),
    bad_mesh("stl_declares_1e8", "bad mesh files", "m.stl", "solid x\n" + "vertex 0 0 0\n" * 40 + "endsolid\n",
             "40 vertices", patch={"jaxlight.limits.MESH_VERTICES": 30}),
    bad_mesh("obj_over_budget", "bad mesh files", "m.obj", OBJ * 4, "12 vertices",
             patch={"jaxlight.limits.MESH_VERTICES": 10}),
    bad_mesh("mesh_file_over_cap", "bad mesh files", "m.obj", OBJ + "# " + "x" * 2000 + "\n", "at most 1024 bytes",
             patch={"jaxlight.limits.MESH_FILE_BYTES": 1024}),
    bad_mesh("mesh_is_folder", "non-regular files", "m.obj", None, "is a folder", make=folder("m.obj")),
    bad_mesh("mesh_is_fifo", "non-regular files", "m.obj", None, "is a FIFO", make=fifo("m.obj")),
    bad_mesh("mesh_links_to_fifo", "non-regular files", "m.obj", None, "is a FIFO",
             make=lambda d: (os.mkfifo(d / "pipe"), os.symlink("pipe", d / "m.obj"))),
    bad_mesh("mesh_dev_zero_allowed_outside", "non-regular files", "/dev/zero.obj", None, "/dev/zero.obj",
             argv=SHADE + " --allow-outside"),
    case("mesh_ok", "bad mesh files", SHADE, 0, files={F: mesh_scene("m.obj"), "m.obj": OBJ}, outputs=("out.npy",)),
    case("mesh_mtllib_outside_not_read", "bad mesh files", SHADE, 0, files={
        F: mesh_scene("m.obj"), "m.obj": "mtllib ../../../../etc/passwd\nusemtl x\n" + OBJ}, outputs=("out.npy",)),
]

ESCAPES = [
    bad_mesh("relative_escape", "escaping mesh files", "../outside.obj", None, "../outside.obj", "outside the scene's folder",
             make=lambda d: (d.parent / "outside.obj").write_text(OBJ)),
    bad_mesh("absolute_outside", "escaping mesh files", "/etc/hostname.obj", None, "an absolute path",
             "outside the scene's folder"),
    case("symlink_outside", "escaping mesh files", SHADE, 2, ("mesh.file", "a symlink", "outside the scene's folder"),
         files={F: mesh_scene("link.obj")},
         make=lambda d: ((d.parent / "secret.obj").write_text(OBJ), os.symlink(d.parent / "secret.obj", d / "link.obj"))),
    case("symlinked_folder_outside", "escaping mesh files", SHADE, 2, ("mesh.file", "outside the scene's folder"),
         files={F: mesh_scene("sub/m.obj")},
         make=lambda d: ((d.parent / "elsewhere").mkdir(exist_ok=True), (d.parent / "elsewhere" / "m.obj").write_text(OBJ),
                         os.symlink(d.parent / "elsewhere", d / "sub"))),
    case("dotdot_back_inside", "escaping mesh files", "shade scene/scene.json -o out.npy", 0,
         files={"scene/scene.json": mesh_scene("../scene/m.obj"), "scene/m.obj": OBJ}, outputs=("out.npy",)),
    case("subfolder_inside", "escaping mesh files", SHADE, 0, files={F: mesh_scene("meshes/m.obj"), "meshes/m.obj": OBJ},
         outputs=("out.npy",)),
    case("allow_outside_opt_in", "escaping mesh files", "shade scene/scene.json -o out.npy --allow-outside", 0,
         files={"scene/scene.json": mesh_scene("../m.obj"), "m.obj": OBJ}, outputs=("out.npy",)),
    case("render_refuses_too", "escaping mesh files", "render scene/scene.json -o out.png", 2,
         ("mesh.file", "outside"), files={"scene/scene.json": mesh_scene("../m.obj"), "m.obj": OBJ}),
    case("fit_refuses_too", "escaping mesh files",
         "fit scene/scene.json --target t.npy --free front.diffuse -o fit.json --no-progress", 2, ("mesh.file", "outside"),
         files={"scene/scene.json": mesh_scene("../m.obj"), "m.obj": OBJ, "t.npy": npy(np.zeros((8, 8, 4), np.float32))}),
]

NON_REGULAR = [
    case("scene_fifo", "non-regular files", SHADE, 2, (F, "is a FIFO"), make=fifo(F)),
    case("scene_dev_zero", "non-regular files", "shade /dev/zero -o out.npy", 2, ("/dev/zero", "is a character device")),
    case("scene_dev_null", "non-regular files", "shade /dev/null -o out.npy", 2, ("/dev/null", "is a character device")),
    case("scene_folder", "non-regular files", SHADE, 2, (F, "is a folder"), make=folder(F)),
    case("scene_link_to_fifo", "non-regular files", SHADE, 2, (F, "is a FIFO"),
         make=lambda d: (os.mkfifo(d / "pipe"), os.symlink("pipe", d / F))),
    case("scene_missing", "non-regular files", SHADE, 2, (F, "No such file")),
    case("scene_dangling_link", "non-regular files", SHADE, 2, (F, "No such file"), make=symlink(F, "nowhere.json")),
    case("scene_unreadable", "non-regular files", SHADE, 2, (F, "Permission denied"), files={F: scene()},
         make=lambda d: os.chmod(d / F, 0), root_skips=True),
    case("target_fifo", "non-regular files", "fit scene.json --target t.npy --free front.diffuse -o fit.json --no-progress",
         2, ("t.npy", "is a FIFO"), files={F: scene()}, make=fifo("t.npy")),
    case("target_dev_zero", "non-regular files",
         "fit scene.json --target /dev/zero.npy --free front.diffuse -o fit.json --no-progress", 2, ("/dev/zero.npy",),
         files={F: scene()}),
]

OUT = "out.npy"
OUTPUTS = [
    case("shade_o_png", "-o paths and extensions", "shade scene.json -o out.png", 2, ("-o out.png", ".npy"), files={F: scene()}),
    case("shade_o_no_folder", "-o paths and extensions", "shade scene.json -o nowhere/out.npy", 2, ("does not exist",),
         files={F: scene()}),
    case("shade_o_is_folder", "-o paths and extensions", SHADE, 2, ("out.npy", "is a folder"), files={F: scene()},
         make=folder(OUT)),
    case("shade_o_dev_null", "-o paths and extensions", "shade scene.json -o /dev/null", 2,
         ("/dev/null", "is a character device"), files={F: scene()}),
    case("render_o_dev_null", "-o paths and extensions", "render scene.json -o /dev/null", 2,
         ("/dev/null", "is a character device"), files={F: scene()}),
    case("shade_o_empty", "-o paths and extensions", ["shade", F, "-o", ""], 2, ("not a file name",), files={F: scene()}),
    case("shade_o_fifo", "-o paths and extensions", SHADE, 2, ("out.npy", "is a FIFO"), files={F: scene()}, make=fifo(OUT)),
    case("render_o_bmp", "-o paths and extensions", "render scene.json -o out.bmp", 2, ("out.bmp", "'.bmp'"),
         files={F: scene()}),
    case("render_o_no_extension", "-o paths and extensions", "render scene.json -o out", 2, ("-o out",), files={F: scene()}),
    case("render_o_proc", "-o paths and extensions", "render scene.json -o /proc/out.png", 2, ("/proc/out.png",),
         files={F: scene()}),
    case("shade_readonly_folder", "-o paths and extensions", "shade scene.json -o ro/out.npy", 2, ("ro/out.npy",),
         files={F: scene()}, make=lambda d: ((d / "ro").mkdir(), os.chmod(d / "ro", 0o555)), root_skips=True),
    case("shade_back_equals_o", "outputs equal to inputs", "shade scene.json -o out.npy --back out.npy", 2,
         ("different files",), files={F: scene()}),
    case("shade_back_equals_o_via_dot", "outputs equal to inputs", "shade scene.json -o out.npy --back ./out.npy", 2,
         ("different files",), files={F: scene()}),
    case("shade_o_scene", "outputs equal to inputs", "shade scene.json -o scene.json", 2,
         ("-o names the input file scene.json",), files={F: scene()}),
    case("shade_back_scene", "outputs equal to inputs", "shade scene.json -o out.npy --back scene.json", 2,
         ("--back names the input file scene.json",), files={F: scene()}),
    case("shade_secondary_scene", "outputs equal to inputs", "shade scene.json -o out.npy --secondary ./scene.json", 2,
         ("--secondary names the input file scene.json",), files={F: scene()}),
    case("shade_o_symlink_to_scene", "outputs equal to inputs", "shade scene.json -o link.npy", 2,
         ("-o names the input file scene.json",), files={F: scene()}, make=symlink("link.npy", F)),
    case("shade_o_hardlink_to_scene", "outputs equal to inputs", "shade scene.json -o hard.npy", 2,
         ("-o names the input file scene.json",), files={F: scene()}, make=lambda d: os.link(d / F, d / "hard.npy")),
    case("shade_o_mesh_file", "outputs equal to inputs", "shade scene.json -o m.npy", 2, ("-o names the input file",
         "m.obj"), files={F: mesh_scene("m.obj"), "m.obj": OBJ}, make=lambda d: os.link(d / "m.obj", d / "m.npy")),
    case("render_o_scene", "outputs equal to inputs", "render scene.npy -o scene.npy", 2,
         ("-o names the input file scene.npy",), files={"scene.npy": scene()}),
    case("render_o_scene_other_path", "outputs equal to inputs", "render sub/../scene.npy -o ./scene.npy", 2,
         ("-o names the input file sub/../scene.npy",), files={"scene.npy": scene()}, make=folder("sub")),
    case("render_o_mesh_file", "outputs equal to inputs", "render scene.json -o m.png", 2, ("-o names the input file",),
         files={F: mesh_scene("m.obj"), "m.obj": OBJ}, make=lambda d: os.link(d / "m.obj", d / "m.png")),
]

def _png_header(width, height) -> bytes:
    """An 8-bit RGBA PNG that claims width x height pixels (a decompression bomb's header)."""
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b"")


def _pickled() -> bytes:
    import io

    f = io.BytesIO()
    np.save(f, np.array([{"a": 1}], dtype=object), allow_pickle=True)  # what a hostile .npy may hold
    return f.getvalue()


T8 = npy(np.full((8, 8, 4), 0.25, np.float32))
FIT = "fit scene.json --no-progress"


def fit_case(id, category, extra, code, says=(), files=None, target="t.npy", free="front.diffuse", **kw):
    base = {F: scene(), "t.npy": T8}
    argv = f"{FIT} {'--target ' + target if target else ''} {'--free ' + free if free else ''} {extra}"
    return case(id, category, argv, code, says, files={**base, **(files or {})}, **kw)


FIT_CASES = [
    fit_case("o_equals_scene", "outputs equal to inputs", "-o scene.json", 2, "-o names the input file scene.json"),
    fit_case("side_by_side_equals_target", "outputs equal to inputs", "-o fit.json --side-by-side t.png", 2,
             "--side-by-side names the input file t.png", files={"t.png": b""}, target="t.png"),
    fit_case("side_by_side_equals_o", "outputs equal to inputs", "-o fit.json --side-by-side fit.json", 2, ".png"),
    fit_case("o_equals_second_scene", "outputs equal to inputs", "--target t.npy --scene other.json -o other.json", 2,
             "-o names the input file other.json", files={"other.json": scene()}),
    fit_case("view_output_equals_second_scene", "outputs equal to inputs",
             "--target t.npy --scene fit.view1.json -o fit.json", 2, "names the input file fit.view1.json",
             files={"fit.view1.json": scene()}),
    fit_case("side_by_side_equals_mask", "outputs equal to inputs", "--mask m.png -o fit.json --side-by-side m.png", 2,
             "names the input file m.png", files={"m.png": b""}),
    fit_case("target_wrong_size", "fit targets", "-o fit.json", 2, ("t.npy", "16x4", "8x8"),
             files={"t.npy": npy(np.zeros((4, 16, 4), np.float32))}),
    fit_case("target_corrupt_png", "fit targets", "-o fit.json", 2, ("t.png", "cannot be read"),
             files={"t.png": b"\x89PNG\r\n\x1a\n garbage"}, target="t.png"),
    fit_case("target_png_bomb_header", "fit targets", "-o fit.json", 2, ("t.png", "pixels"),
             files={"t.png": _png_header(100_000, 100_000)}, target="t.png"),
    fit_case("target_all_nan", "fit targets", "-o fit.json", 2, ("t.npy", "no pixel left to fit"),
             files={"t.npy": npy(np.full((8, 8, 4), np.nan, np.float32))}),
    fit_case("target_int_npy", "fit targets", "-o fit.json", 2, ("t.npy", "float"),
             files={"t.npy": npy(np.zeros((8, 8, 4), np.int32))}),
    fit_case("target_pickle_npy", "fit targets", "-o fit.json", 2, ("t.npy", "cannot be read"),
             files={"t.npy": _pickled()}),
    fit_case("target_over_pixel_budget", "fit targets", "-o fit.json", 2, ("t.npy", "16x16 pixels", "VIEWPORT_PIXELS"),
             files={"t.npy": npy(np.zeros((16, 16, 4), np.float32))}, patch={"jaxlight.limits.VIEWPORT_PIXELS": 100}),
    fit_case("target_missing", "fit targets", "-o fit.json", 2, "nope.png", target="nope.png"),
    fit_case("target_extension", "fit targets", "-o fit.json", 2, ("t.gif", "unsupported extension"),
             files={"t.gif": b"GIF89a"}, target="t.gif"),
    fit_case("mask_wrong_size", "fit targets", "-o fit.json --mask m.npy", 2, ("m.npy", "viewport"),
             files={"m.npy": npy(np.ones((2, 2), np.float32))}),
    fit_case("free_unknown", "CLI misuse", "-o fit.json", 2, "front.difuse", free="front.difuse"),
    fit_case("free_empty", "CLI misuse", "-o fit.json", 2, "--free: no parameter named", free=","),
    fit_case("bounds_bad", "CLI misuse", "-o fit.json --bounds front.diffuse=1", 2, "--bounds"),
    fit_case("bounds_nan", "CLI misuse", "-o fit.json --bounds front.diffuse=nan:1", 2, "a finite number"),
    fit_case("init_bad", "CLI misuse", "-o fit.json --init front.diffuse=x", 2, "--init front.diffuse"),
    fit_case("max_steps_0", "CLI misuse", "-o fit.json --max-steps 0", 2, "--max-steps"),
    fit_case("o_png", "-o paths and extensions", "-o fit.png", 2, ("-o fit.png", ".json")),
    fit_case("side_by_side_jpg", "-o paths and extensions", "-o fit.json --side-by-side s.jpg", 2, "--side-by-side s.jpg"),
    fit_case("target_nan_pixels_fits", "fit targets", "-o fit.json --max-steps 3", 0, "fit: wrote", slow=True,
             files={"t.npy": npy(np.where(np.eye(8, dtype=bool)[..., None], np.nan, 0.25).astype(np.float32))},
             outputs=("fit.json", "fit_side_by_side.png")),
    fit_case("masks_count", "CLI misuse", "-o fit.json --target t.npy --target t.npy --mask a.npy --mask b.npy", 2,
             "2 --mask for 3 --target"),
]

MISUSE = [
    case("no_arguments", "CLI misuse", [], 2, "required"),
    case("unknown_subcommand", "CLI misuse", "paint scene.json", 2, "invalid choice"),
    case("shade_without_o", "CLI misuse", "shade scene.json", 2, "-o"),
    case("bogus_option", "CLI misuse", "shade scene.json -o out.npy --bogus", 2, "unrecognized arguments: --bogus"),
    case("fit_without_free", "CLI misuse", "fit scene.json --target t.npy -o f.json", 2, "--free"),
    case("faces_per_pixel_0", "CLI misuse", "render scene.json -o o.png --mode soft --faces-per-pixel 0", 2,
         "--faces-per-pixel", files={F: scene()}),
    case("faces_per_pixel_huge", "CLI misuse", "render scene.json -o o.png --mode soft --faces-per-pixel 100000", 2,
         "--faces-per-pixel", files={F: scene()}),
    case("soft_fragments_over_budget", "CLI misuse", "render scene.json -o o.png --mode soft --faces-per-pixel 64", 2,
         "SOFT_FRAGMENTS", files={F: scene(viewport=[64, 64])}, patch={"jaxlight.limits.SOFT_FRAGMENTS": 4096}),
    case("sigma_negative", "CLI misuse", "render scene.json -o o.png --sigma -1", 2, "--sigma", files={F: scene()}),
    case("sigma_nan", "CLI misuse", "render scene.json -o o.png --sigma nan", 2, "--sigma", files={F: scene()}),
    case("sigma_not_a_number", "CLI misuse", "render scene.json -o o.png --sigma x", 2, "--sigma"),
    case("blur_radius_negative", "CLI misuse", "render scene.json -o o.png --blur-radius -2", 2, "--blur-radius",
         files={F: scene()}),
    case("demo_size_0", "CLI misuse", "demo -o d.png --size 0 0", 2, "--size"),
    case("demo_size_huge", "CLI misuse", "demo -o d.png --size 100000 100000", 2, "--size"),
    case("bench_unknown_suite", "CLI misuse", "bench --only nosuch --out b", 2, "nosuch"),
    case("shade_secondary_without_separate", "CLI misuse", "shade scene.json -o out.npy --secondary s.npy", 2,
         "--secondary", files={F: scene()}),
    case("version", "CLI misuse", "--version", 0),
    case("help", "CLI misuse", "shade --help", 0),
]

CASES = MESH_FILES + ESCAPES + NON_REGULAR + OUTPUTS + FIT_CASES + MISUSE
