"""The per-fragment GLSL program of the GLSL oracle, generated from a normalised image plan
(see :mod:`.glsl_oracle` for what it computes and why). Pure Python: no GL here."""

from __future__ import annotations

_VERTEX = """#version 130
out vec3 v_eye;
{interp}out vec3 v_normal;
{interp}out vec4 v_color;
void main() {{
    vec4 e = gl_ModelViewMatrix * gl_Vertex;
    v_eye = e.xyz / e.w;
    vec3 n = gl_NormalMatrix * gl_Normal;
{normal}    v_normal = n;
    v_color = gl_Color;
    gl_Position = ftransform();
}}
"""

_FRAGMENT_HEAD = """#version 130
in vec3 v_eye;
{interp}in vec3 v_normal;
{interp}in vec4 v_color;

float pow0(float x, float s) {{  // x^s with 0^0 = 1 (SPEC / jaxlight)
    return x > 0.0 ? exp2(s * log2(x)) : (s == 0.0 ? 1.0 : 0.0);
}}
vec3 safe_normalize(vec3 v) {{  // the zero vector stays zero
    float d2 = dot(v, v);
    return d2 > 0.0 ? v * (1.0 / sqrt(d2)) : vec3(0.0);
}}
"""

# One face's colour: c = e + a a_cs + sum_i att spot (a a_cl + (n.VP) d d_cl + f (n.h)^s s s_cl)
_FACE = """
void light_{face}(vec3 V, vec3 n, vec4 col, out vec4 primary, out vec4 secondary) {{
    vec4 e_cm = {emission};
    vec4 a_cm = {ambient};
    vec4 d_cm = {diffuse};
    vec4 s_cm = {specular};
    float s_rm = {mat}.shininess;
    vec3 VP_e = {eye_vector};
    vec3 sum = e_cm.rgb + a_cm.rgb * gl_LightModel.ambient.rgb;
    vec3 spec = vec3(0.0);
{lights}
    primary = vec4(sum, d_cm.a);
    secondary = vec4(spec, 0.0);
}}
"""

_LIGHT = """    {{  // GL_LIGHT{i}
        vec4 P = gl_LightSource[{i}].position;
        vec3 VP;
        float att = 1.0;
        if (P.w != 0.0) {{
            vec3 to_light = P.xyz / P.w - V;
            float d = length(to_light);
            VP = d > 0.0 ? to_light * (1.0 / d) : vec3(0.0);
            float den = gl_LightSource[{i}].constantAttenuation + gl_LightSource[{i}].linearAttenuation * d
                      + gl_LightSource[{i}].quadraticAttenuation * d * d;
            att = 1.0 / den;
        }} else {{
            VP = safe_normalize(P.xyz);
        }}
        float spot = 1.0;
        float cutoff = gl_LightSource[{i}].spotCutoff;
        if (cutoff != 180.0) {{
            vec3 s_hat = safe_normalize(gl_LightSource[{i}].spotDirection);
            float v_s = dot(-VP, s_hat);
            // v.s >= cos c, as |v - s|^2 <= 4 sin^2(c/2) for unit v (no cancellation near c = 0)
            float half_c = sin(0.5 * radians(cutoff));
            vec3 chord = -VP - s_hat;
            bool inside = (cutoff == 90.0 || dot(VP, VP) == 0.0) ? v_s >= (cutoff == 90.0 ? 0.0 : cos(radians(cutoff)))
                                                                  : dot(chord, chord) <= 4.0 * half_c * half_c;
            spot = inside ? pow0(max(v_s, 0.0), gl_LightSource[{i}].spotExponent) : 0.0;
        }}
        float n_VP = dot(n, VP);
        vec3 h = safe_normalize(VP + VP_e);
        float f = n_VP > 0.0 ? 1.0 : 0.0;
        float w = att * spot;
        sum += w * (a_cm.rgb * gl_LightSource[{i}].ambient.rgb + max(n_VP, 0.0) * d_cm.rgb * gl_LightSource[{i}].diffuse.rgb);
        spec += w * f * pow0(max(dot(n, h), 0.0), s_rm) * s_cm.rgb * gl_LightSource[{i}].specular.rgb;
    }}"""

_FRAGMENT_MAIN = """
void main() {{
    vec3 V = v_eye;
    vec3 n = safe_normalize(v_normal);
    vec4 primary, secondary;
{body}
{clamp}    gl_FragColor = vec4(primary.rgb + {secondary}, primary.a);
}}
"""


def _replaced(plan: dict, face: str) -> set[str]:
    cm = plan.get("color_material")
    if not plan["lighting"] or cm is None or not cm["enabled"] or cm["face"] not in (face, "FRONT_AND_BACK"):
        return set()
    return {"ambient", "diffuse"} if cm["mode"] == "AMBIENT_AND_DIFFUSE" else {cm["mode"].lower()}


def program_source(plan: dict) -> tuple[str, str]:
    """(vertex, fragment) GLSL for a normalised image plan (see the module docstring)."""
    interp = "flat " if plan["shade_model"] == "FLAT" else ""
    if plan["normalize"]:
        normal = "    n = normalize(n);\n"
    elif plan["rescale_normal"]:
        normal = "    n = n * gl_NormalScale;\n"
    else:
        normal = ""
    vertex = _VERTEX.format(interp=interp, normal=normal)
    frag = _FRAGMENT_HEAD.format(interp=interp)
    clamp_vertex = plan["clamp_vertex_color"]
    if not plan["lighting"]:
        body = "    primary = v_color;\n    secondary = vec4(0.0);\n"
        clamp = "    primary = clamp(primary, 0.0, 1.0);\n" if clamp_vertex else ""
        return vertex, frag + _FRAGMENT_MAIN.format(body=body, clamp=clamp, secondary="vec3(0.0)")
    lm = plan["light_model"]
    enabled = [i for i, light in enumerate(plan["lights"]) if light["enabled"]]
    lights = "\n".join(_LIGHT.format(i=i) for i in enabled)
    eye = "safe_normalize(-V)" if lm.get("local_viewer", False) else "vec3(0.0, 0.0, 1.0)"
    two_side = lm.get("two_side", False)
    for face, mat in (("front", "gl_FrontMaterial"), ("back", "gl_BackMaterial")):
        rep = _replaced(plan, face.upper())
        props = {p: ("col" if p in rep else f"{mat}.{p}") for p in ("emission", "ambient", "diffuse", "specular")}
        frag += _FACE.format(face=face, mat=mat, eye_vector=eye, lights=lights, **props)
    if two_side:
        body = ("    if (gl_FrontFacing) light_front(V, n, v_color, primary, secondary);\n"
                "    else light_back(V, -n, v_color, primary, secondary);\n")
    else:
        body = "    light_front(V, n, v_color, primary, secondary);\n"
    if not plan["separate_specular"]:
        body += "    primary.rgb += secondary.rgb;\n    secondary = vec4(0.0);\n"
    clamp = ("    primary = clamp(primary, 0.0, 1.0);\n    secondary = clamp(secondary, 0.0, 1.0);\n"
             if clamp_vertex else "")
    return vertex, frag + _FRAGMENT_MAIN.format(body=body, clamp=clamp, secondary="secondary.rgb")
