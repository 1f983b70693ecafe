"""Cases: what a scene file holds (JSON syntax and nesting, encoding, numbers, fields, types,
shapes, non-finite values, GL ranges, sizes, meshes, float32 overflow, the spot cone, and the
geometric extremes that must give a finite answer)."""

from __future__ import annotations

from .harness import BASE, TRI, case, light, raw, scene

SHADE = "shade scene.json -o out.npy"
RENDER = "render scene.json -o out.npy"
F = "scene.json"


def bad(id, category, content, *says, argv=SHADE, **kw):
    """A scene file that must be refused: exit 2 naming the file and ``says``."""
    return case(id, category, argv, 2, (F, *says), files={F: content, **kw.pop("files", {})}, **kw)


def ok(id, category, content, argv=SHADE, outputs=("out.npy",), **kw):
    """A valid scene that must give a finite answer. A render compiles a program of its own
    (its geometry sets the rasterizer's capacities): slow, unless ``slow=False``."""
    kw.setdefault("slow", argv == RENDER)
    return case(id, category, argv, 0, files={F: content, **kw.pop("files", {})}, outputs=outputs, **kw)


def deep(n, open_="[", close="]"):
    return open_ * n + close * n


MALFORMED = [
    bad("empty_file", "malformed JSON", "", "not valid JSON"),
    bad("only_brace", "malformed JSON", "{", "not valid JSON"),
    bad("trailing_comma", "malformed JSON", '{"lighting": true,}', "not valid JSON"),
    bad("single_quotes", "malformed JSON", "{'lighting': true}", "not valid JSON"),
    bad("comment", "malformed JSON", '// a comment\n{"mesh": {}}', "not valid JSON"),
    bad("unterminated_string", "malformed JSON", '{"name": "abc', "not valid JSON"),
    bad("top_level_list", "malformed JSON", "[1, 2]", "a JSON object"),
    bad("top_level_string", "malformed JSON", '"scene"', "a JSON object"),
    bad("top_level_null", "malformed JSON", "null", "a JSON object"),
    bad("nan_literal", "malformed JSON", raw(light(spot_exponent="@X@"), X="NaN"), "NaN is not allowed"),
    bad("infinity_literal", "malformed JSON", raw(scene(material={"shininess": "@X@"}), X="Infinity"), "Infinity"),
    bad("minus_infinity", "malformed JSON", raw(scene(current_color=[1, 1, 1, "@X@"]), X="-Infinity"), "-Infinity"),
    bad("duplicate_key", "malformed JSON", '{"lighting": true, "lighting": false, "mesh": {}}', "lighting: the field is given twice"),
    bad("utf8_bom", "malformed JSON", "\ufeff" + raw(BASE), "not valid JSON"),
    bad("two_documents", "malformed JSON", raw(BASE) + raw(BASE), "not valid JSON"),
]

DEEP = [
    bad("lists_5000", "deep JSON", deep(5000), "not valid JSON: nested too deeply"),
    bad("lists_100000", "deep JSON", deep(100_000), "not valid JSON: nested too deeply"),
    bad("objects_5000", "deep JSON", '{"a":' * 5000 + "1" + "}" * 5000, "not valid JSON: nested too deeply"),
    bad("unclosed_100000", "deep JSON", "[" * 100_000, "not valid JSON: nested too deeply"),
    bad("in_lights0", "deep JSON", raw(scene(lights=[{"enabled": True, "ambient": "@X@"}]), X=deep(5000)),
        "not valid JSON: nested too deeply"),
    bad("in_positions", "deep JSON", raw(scene(mesh={**TRI, "positions": "@X@"}), X=deep(100_000)), "nested too deeply"),
    bad("just_over_limit", "deep JSON", raw(scene(name="@X@"), X=deep(32)), "nested too deeply"),
    bad("within_limit_wrong_type", "deep JSON", raw(scene(name="@X@"), X=deep(30)), "name = ", "is a list"),
    ok("brackets_inside_a_string", "deep JSON", scene(name="[" * 100_000, description="{" * 1000)),
]

ENCODING = [
    bad("binary_garbage", "encoding", bytes([0xA5, 0x00, 0xFF, 0x13]) * 64, "not UTF-8 text"),
    bad("utf16", "encoding", raw(BASE).encode("utf-16"), "not UTF-8 text"),
    bad("latin1_in_string", "encoding", raw(scene(name="@X@"), X='"caf\xe9"').encode("latin-1"), "not UTF-8 text",
        "offset"),
    bad("nul_byte", "encoding", raw(BASE)[:10] + "\0" + raw(BASE)[10:], "not valid JSON"),
    bad("escape_in_unknown_key", "encoding", raw({**BASE, "\u001b[31mred": 1}), "unknown field", "\\x1b[31mred"),
    bad("newline_in_unknown_key", "encoding", raw({**BASE, "a\nb": 1}), "a b: unknown field"),
    bad("lone_surrogate_key", "encoding", raw(BASE)[:-1] + ', "\\ud800": 1}', "unknown field", "\\ud800"),
    ok("non_ascii_name", "encoding", scene(name="Würfel 立方体 \u2603")),
]

NUMBERS = [
    bad("digits_5001_shininess", "numbers", raw(scene(material={"shininess": "@X@"}), X="1" * 5001),
        "material.shininess: number too long"),
    bad("digits_5001_viewport", "numbers", raw(scene(viewport=["@X@", 8]), X="9" * 5001), "viewport[0]: number too long"),
    bad("digits_400_emission", "numbers", raw(scene(material={"emission": ["@X@", 0, 0, 1]}), X="7" * 400),
        "material.emission[0]: number too long"),
    bad("digits_5001_index", "numbers", raw(scene(mesh={**TRI, "triangles": [[0, 1, "@X@"]]}), X="2" * 5001),
        "mesh.triangles[0][2]: number too long"),
    bad("digits_5001_position", "numbers", raw(scene(mesh={**TRI, "positions": [[0, 0, -1], [1, 0, -1], ["@X@", 1, -1]]}),
                                              X="-" + "3" * 5001), "mesh.positions[2][0]: number too long"),
    bad("digits_5001_segments", "numbers", raw(scene(mesh={"primitive": {"type": "sphere", "segments": "@X@"}}),
                                              X="4" * 5001), "mesh.primitive.segments: number too long"),
    bad("digits_309_int_as_float", "numbers", raw(scene(light_model={"ambient": [0, 0, "@X@", 1]}), X="1" + "0" * 308),
        "light_model.ambient[2]: number too long"),
    bad("exponent_overflow", "numbers", raw(scene(material={"shininess": "@X@"}), X="1e400"), "material.shininess",
        "not finite"),
    bad("beyond_float32", "numbers", scene(material={"emission": [1e39, 0, 0, 1]}), "material.emission[0]",
        "beyond the range of float32"),
    bad("beyond_float32_position", "numbers", scene(mesh={**TRI, "positions": [[0, 0, -1], [-1e39, 0, -1], [0, 1, -1]]}),
        "mesh.positions[1][0]", "beyond the range of float32"),
    bad("int_beyond_float64_in_table", "numbers",
        raw(scene(mesh={**TRI, "normals": [[0, 0, 1], [0, 0, 1], [0, 0, "@X@"]]}), X="9" * 300), "mesh.normals"),
    ok("long_float_literal", "numbers", raw(scene(material={"shininess": "@X@"}), X="1." + "0" * 5000 + "1")),
    ok("negative_zero_and_exponents", "numbers", scene(current_color=[-0.0, 1e-300, 0.5e0, 1E0])),
]

FIELDS = [
    bad("top_level_typo", "unknown fields", scene(lightz=[]), "lightz: unknown field", 'did you mean "lights"'),
    bad("light_typo", "unknown fields", light(diffuze=[1, 1, 1, 1]), "lights[0].diffuze: unknown field"),
    bad("material_typo", "unknown fields", scene(material={"shinyness": 5}), "material.shinyness: unknown field"),
    bad("mesh_typo", "unknown fields", scene(mesh={"positons": [[0, 0, 0]], "triangles": []}), "mesh.positons"),
    bad("camera_typo", "unknown fields", scene(camera={"fov": 45}), "camera.fov: unknown field"),
    bad("viewport_typo", "unknown fields", scene(viewport={"w": 8}), "viewport.w: unknown field"),
    bad("light_model_typo", "unknown fields", scene(light_model={"two_sided": True}), "light_model.two_sided"),
    bad("cull_face_typo", "unknown fields", scene(cull_face={"mod": "BACK"}), "cull_face.mod"),
    bad("primitive_typo", "unknown fields", scene(mesh={"primitive": {"type": "sphere", "radious": 1}}),
        "mesh.primitive.radious"),
    bad("two_mesh_sources", "unknown fields", scene(mesh={**TRI, "file": "m.obj"}), "mesh: 2 mesh sources"),
    bad("no_mesh", "unknown fields", scene(mesh=None), "mesh: missing"),
]

TYPES = [
    bad("shininess_string", "types", scene(material={"shininess": "high"}), "material.shininess", "is a string"),
    bad("shininess_bool", "types", scene(material={"shininess": True}), "material.shininess", "is a boolean"),
    bad("lighting_int", "types", scene(lighting=1), "lighting = 1", "true or false"),
    bad("lights_object", "types", scene(lights={"0": {}}), "lights = ", "a list of light objects"),
    bad("light_list", "types", scene(lights=[[1, 2]]), "lights[0]", "an object"),
    bad("position_string", "types", light(position="0 0 1 0"), "lights[0].position", "is a string"),
    bad("viewport_string", "types", scene(viewport="8x8"), "viewport", "is a string"),
    bad("viewport_float", "types", scene(viewport={"width": 8.0}), "viewport.width = 8.0", "an integer"),
    bad("index_float", "types", scene(mesh={**TRI, "triangles": [[0, 1, 2.0]]}), "mesh.triangles[0][2]"),
    bad("name_number", "types", scene(name=5), "name = 5", "a string"),
    bad("mesh_null", "types", scene(mesh={"primitive": None}), "mesh.primitive"),
    bad("material_list", "types", scene(material=[1]), "material", "an object"),
    bad("enum_bad", "types", scene(shade_model="PHONG"), "shade_model", "SMOOTH"),
    bad("segments_float", "types", scene(mesh={"primitive": {"type": "sphere", "segments": 8.5}}),
        "mesh.primitive.segments"),
]

SHAPES = [
    bad("position_3_components", "shapes", light(position=[0, 0, 1]), "lights[0].position", "has 3 components"),
    bad("ambient_5_components", "shapes", scene(material={"ambient": [1, 1, 1, 1, 1]}), "material.ambient"),
    bad("modelview_3_rows", "shapes", scene(modelview=[[1, 0, 0, 0]] * 3), "modelview", "has 3 rows"),
    bad("positions_2_wide", "shapes", scene(mesh={"positions": [[0, 0]] * 3, "triangles": []}), "mesh.positions[0]"),
    bad("normals_count", "shapes", scene(mesh={**TRI, "normals": [[0, 0, 1]]}), "mesh.normals", "has 1 rows"),
    bad("colors_3_wide", "shapes", scene(mesh={**TRI, "colors": [[1, 1, 1]] * 3}), "mesh.colors[0]"),
    bad("quad_index", "shapes", scene(mesh={**TRI, "triangles": [[0, 1, 2, 0]]}), "mesh.triangles[0]", "has 4 components"),
    bad("ragged_positions", "shapes", scene(mesh={"positions": [[0, 0, 0], [1, 0, 0, 1]], "triangles": []}),
        "mesh.positions[1]"),
    bad("projection_ragged", "shapes", scene(projection=[[1, 0, 0, 0]] * 3 + [[1, 0, 0]]), "projection[3]"),
]

RANGES = [
    bad("cutoff_95", "GL ranges", light(spot_cutoff=95), "lights[0].spot_cutoff = 95", "[0, 90] or exactly 180"),
    bad("cutoff_negative", "GL ranges", light(spot_cutoff=-1), "lights[0].spot_cutoff"),
    bad("spot_exponent_129", "GL ranges", light(spot_exponent=129), "lights[0].spot_exponent"),
    bad("shininess_negative", "GL ranges", scene(material={"shininess": -1}), "material.shininess"),
    bad("shininess_200", "GL ranges", scene(material={"back": {"shininess": 200}}), "material.back.shininess"),
    bad("attenuation_negative", "GL ranges", light(linear_attenuation=-0.5), "lights[0].linear_attenuation"),
    bad("fovy_180", "GL ranges", scene(camera={"fovy": 180}), "camera.fovy"),
    bad("near_0", "GL ranges", scene(camera={"near": 0}), "camera.near"),
    bad("far_below_near", "GL ranges", scene(camera={"near": 2, "far": 1}), "camera.far"),
    bad("max_lights_0", "GL ranges", scene(max_lights=0), "max_lights = 0"),
    bad("max_lights_2000", "GL ranges", scene(max_lights=2000), "max_lights = 2000", "[1, 1024]"),
    bad("lights_over_max", "GL ranges", scene(lights=[{}] * 9), "lights: 9 lights given", "max_lights = 8"),
    bad("singular_modelview", "GL ranges", scene(modelview=[[0] * 4] * 4), "modelview", "singular"),
]

SIZES = [
    bad("sphere_40000", "huge sizes", scene(mesh={"primitive": {"type": "sphere", "segments": 40000, "rings": 40000}}),
        "mesh.primitive.segments = 40000", "vertices"),
    bad("torus_1e9", "huge sizes", scene(mesh={"primitive": {"type": "torus", "segments": 10**9}}), "mesh.primitive.segments"),
    bad("plane_5000", "huge sizes", scene(mesh={"primitive": {"type": "plane", "segments_x": 5000, "segments_y": 5000}}),
        "mesh.primitive.segments_x = 5000"),
    bad("cylinder_1e12", "huge sizes", scene(mesh={"primitive": {"type": "cylinder", "segments": 10**12}}),
        "mesh.primitive.segments"),
    bad("viewport_side", "huge sizes", scene(viewport=[40000, 8]), "viewport[0] = 40000"),
    bad("viewport_pixels", "huge sizes", scene(viewport=[32768, 32768]), "viewport", "1073741824 pixels"),
    bad("lights_1e5", "huge sizes", raw(scene(lights="@X@"), X="[" + ",".join(["{}"] * 100_000) + "]"),
        "lights: 100000 lights given"),
    bad("inline_vertices_over_budget", "huge sizes", scene(mesh={"positions": [[0, 0, -1]] * 8, "triangles": []}),
        "mesh.positions: 8 rows", patch={"jaxlight.limits.MESH_VERTICES": 5}),
    bad("scene_file_over_cap", "huge sizes", scene(description="x" * 5000), "at most 4096 bytes",
        patch={"jaxlight.limits.SCENE_FILE_BYTES": 4096}),
    bad("too_many_containers", "huge sizes", raw(scene(name="@X@"), X="[" + "[]," * 3000 + "[]]"),
        "arrays and objects", patch={"jaxlight.scene.json_text.JSON_CONTAINERS": 1000}),
]

MESHES = [
    bad("no_vertices", "empty meshes and bad indices", scene(mesh={"positions": [], "triangles": []}),
        "mesh.positions", "no vertices"),
    bad("index_out_of_range", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": [[0, 1, 3]]}),
        "mesh.triangles[0][2] = 3", "[0, 3)"),
    bad("index_negative", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": [[-1, 1, 2]]}),
        "mesh.triangles[0][0] = -1"),
    bad("index_string", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": [[0, "1", 2]]}),
        "mesh.triangles[0][1]"),
    bad("index_bool", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": [[0, True, 2]]}),
        "mesh.triangles[0][1]"),
    ok("no_triangles_shade", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": []})),
    bad("no_triangles_render", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": []}), "mesh.triangles",
        "no triangles", argv=RENDER),
    ok("repeated_index", "empty meshes and bad indices", scene(mesh={**TRI, "triangles": [[0, 0, 0], [0, 1, 2]]}),
       argv=RENDER),
]

OVERFLOW = [
    bad("emission_plus_ambient_3e38", "float32 overflow", scene(
        clamp_vertex_color=False, material={"emission": [3e38, 3e38, 3e38, 1], "ambient": [3e38, 3e38, 3e38, 1]},
        light_model={"ambient": [1, 1, 1, 1]}), "material.emission", "clamp_vertex_color false", "can reach 6e+38"),
    bad("product_overflow_clamped", "float32 overflow", scene(
        material={"ambient": [3e38, 1, 1, 1]}, lights=[{"enabled": True, "ambient": [3e38, 0, 0, 1]}]),
        "material.ambient x lights[0].ambient", "overflows"),
    bad("light_sum_unclamped", "float32 overflow", scene(
        clamp_vertex_color=False, lights=[{"enabled": True, "diffuse": [2e38, 0, 0, 1]}],
        material={"diffuse": [1, 0, 0, 1]}), "material.diffuse x lights[0].diffuse"),
    ok("emission_3e38_clamped", "float32 overflow", scene(material={"emission": [3e38, 3e38, 3e38, 1]})),
    ok("emission_1e38_unclamped", "float32 overflow", scene(clamp_vertex_color=False,
                                                            material={"emission": [1e38, -1e38, 0, 1]})),
    ok("disabled_light_ignored", "float32 overflow", scene(
        clamp_vertex_color=False, lights=[{"enabled": False, "diffuse": [3e38, 3e38, 3e38, 1]}])),
]

SPOT = [
    ok("cutoff_0", "spot cone", light(position=[0, 0, 0, 1], spot_cutoff=0, ambient=[0.5, 0.5, 0.5, 1])),
    ok("cutoff_tiny", "spot cone", light(position=[0, 0, 0, 1], spot_cutoff=1e-6, spot_exponent=128)),
    ok("cutoff_0_render", "spot cone", light(position=[0, 0, 0, 1], spot_cutoff=0), argv=RENDER),
]

EXTREMES = [
    ok("homogeneous_w0", "homogeneous w, far lights, normals",
       scene(mesh={"positions": [[0, 0, -1, 0], [1, 0, -1, 1], [0, 1, -1, 1]], "triangles": [[0, 1, 2]]}), argv=RENDER),
    ok("homogeneous_w_negative", "homogeneous w, far lights, normals",
       scene(mesh={"positions": [[0, 0, 1, -1], [1, 0, -1, 1], [0, 1, -2, 2]], "triangles": [[0, 1, 2]]})),
    ok("far_light_1e15", "homogeneous w, far lights, normals", light(position=[1e15, 1e15, 1e15, 1], quadratic_attenuation=1)),
    ok("directional_huge", "homogeneous w, far lights, normals", light(position=[3e38, 3e38, -3e38, 0])),
    bad("far_light_1e30", "homogeneous w, far lights, normals", light(position=[1e30, 0, 0, 1]), "lights[0].position",
        "EYE_DISTANCE"),
    bad("far_light_tiny_w", "homogeneous w, far lights, normals", light(position=[1, 1, 1, 1e-30]), "lights[0].position"),
    bad("far_vertex", "homogeneous w, far lights, normals",
        scene(mesh={**TRI, "positions": [[0, 0, -1], [1e30, 0, -1], [0, 1, -1]]}), "mesh.positions[1]"),
    ok("huge_normals", "homogeneous w, far lights, normals",
       scene(mesh={**TRI, "normals": [[0, 0, 3e38]] * 3}, material={"specular": [1, 1, 1, 1], "shininess": 128})),
    ok("tiny_normals_normalize", "homogeneous w, far lights, normals",
       scene(mesh={**TRI, "normals": [[0, 0, 1e-30]] * 3}, normalize=True)),
    ok("zero_normals", "homogeneous w, far lights, normals", scene(mesh={**TRI, "normals": [[0, 0, 0]] * 3}, normalize=True)),
    ok("light_at_vertex", "homogeneous w, far lights, normals", light(position=[0, 0, -1, 1], constant_attenuation=0,
                                                                     linear_attenuation=1)),
]

CAMERAS = [
    bad("eye_equals_center", "cameras and triangles", scene(camera={"eye": [1, 1, 1], "center": [1, 1, 1]}),
        "camera.center", "equals camera.eye"),
    bad("up_parallel", "cameras and triangles", scene(camera={"center": [0, 1, 0], "up": [0, 2, 0]}), "camera.up"),
    bad("camera_and_modelview", "cameras and triangles", scene(camera={}, modelview=[[1, 0, 0, 0], [0, 1, 0, 0],
                                                                                     [0, 0, 1, 0], [0, 0, 0, 1]]),
        "camera: given together with modelview"),
    ok("zero_projection", "cameras and triangles", scene(projection=[[0] * 4] * 4), argv=RENDER, slow=False),
    ok("camera_looking_away", "cameras and triangles", scene(camera={"center": [0, 0, 1]}), argv=RENDER),
    ok("degenerate_triangle", "cameras and triangles", scene(mesh={"positions": [[0, 0, -1]] * 3, "triangles": [[0, 1, 2]]}),
       argv=RENDER),
    ok("sliver_triangle", "cameras and triangles",
       scene(mesh={"positions": [[-1, 0, -1], [1, 0, -1], [0, 1e-7, -1]], "triangles": [[0, 1, 2]]}), argv=RENDER),
    ok("triangle_through_the_eye", "cameras and triangles",
       scene(camera={"near": 0.1}, mesh={"positions": [[0, 0, 1], [1, 0, -1], [0, 1, -1]], "triangles": [[0, 1, 2]]}),
       argv=RENDER),
    ok("viewport_1x1", "cameras and triangles", scene(viewport=[1, 1]), argv=RENDER),
]

CASES = MALFORMED + DEEP + ENCODING + NUMBERS + FIELDS + TYPES + SHAPES + RANGES + SIZES + MESHES + OVERFLOW + SPOT \
    + EXTREMES + CAMERAS

CASES.append(case("x64_beyond_float32_output", "numbers", SHADE + " --x64", 2,
                  ("out.npy", "not finite in float32", "nothing written"),
                  files={F: scene(clamp_vertex_color=False, material={"emission": [1e39, 0, 0, 1]})}))
CASES.append(ok("x64_reads_float64_ranges", "numbers", scene(material={"emission": [1e30, 0, 0, 1]}),
                argv=SHADE + " --x64"))
