#version 450
// Front-to-back ray casting in world space through every layer's own grid.
#include "layers.glsl"

uniform vec3 eye_local;       // camera position in the local frame
uniform vec3 cam_right;       // screen right (world, unit), scaled below by tan(fov/2)·aspect
uniform vec3 cam_up;
uniform vec3 cam_forward;
uniform vec2 tan_half;        // tan(fov_y/2)·aspect, tan(fov_y/2)
uniform vec2 viewport;
uniform float step_mm;        // sample spacing along the ray
uniform float reference_mm;   // the distance the transfer-function opacity is defined for
uniform float jitter;         // 0 or 1: offset each ray's first sample by a per-pixel fraction of a step
uniform float termination;    // stop when accumulated opacity reaches this (early ray termination)
uniform int mode;             // 0 composite, 1 maximum intensity projection, 2 first-hit isosurface
uniform float iso_level[MAX_LAYERS];  // isosurface: the world value of each layer's surface
uniform int iso_use[MAX_LAYERS];      // isosurface: 1 when the layer has a surface
uniform float gradient_mm;            // isosurface: central-difference distance for normals
#define SURFACE_G 0.75
uniform sampler2D tf3d;       // 256 × MAX_LAYERS RGBA: colour and opacity per unit reference distance
uniform int use_crop;         // 1: keep only the world box [crop_min, crop_max] (local frame)
uniform vec3 crop_min;
uniform vec3 crop_max;
uniform int use_clip;         // 1: keep only the half-space dot(clip.xyz, p) + clip.w >= 0 (local frame)
uniform vec4 clip;
#define MAX_CONTACTS 256
uniform int n_contacts;
uniform vec4 contact[MAX_CONTACTS];         // centre (local frame) and radius, mm
uniform vec3 contact_colour[MAX_CONTACTS];
out vec4 frag;

// Nearest ray–sphere hit (t >= 0) among the contacts; -1 when none.
float hit_contacts(vec3 o, vec3 d, out int which) {
    float best = 1e30;
    which = -1;
    for (int i = 0; i < MAX_CONTACTS; ++i) {
        if (i >= n_contacts) break;
        vec3 oc = o - contact[i].xyz;
        float b = dot(oc, d);
        float c = dot(oc, oc) - contact[i].w * contact[i].w;
        float disc = b * b - c;
        if (disc < 0.0) continue;
        float t = -b - sqrt(disc);
        if (t < 0.0) t = -b + sqrt(disc);  // the eye inside a contact sees its far side
        if (t >= 0.0 && t < best) { best = t; which = i; }
    }
    return which >= 0 ? best : -1.0;
}

// Diffuse shading with a head light: the surface facing the eye is brightest.
vec3 shade_contact(int i, vec3 p, vec3 d) {
    vec3 n = normalize(p - contact[i].xyz);
    return contact_colour[i] * (0.35 + 0.65 * max(dot(n, -d), 0.0));
}

// 1/v with zero components replaced by a tiny value of the same sign: a ray parallel to a face whose
// origin lies exactly on it gives 0·huge = 0, not 0·inf = NaN (which would empty the ray).
vec3 safe_inverse(vec3 v) {
    vec3 s = vec3(v.x < 0.0 ? -1.0 : 1.0, v.y < 0.0 ? -1.0 : 1.0, v.z < 0.0 ? -1.0 : 1.0);
    return 1.0 / (s * max(abs(v), vec3(1e-12)));
}

// Ray–box in texture space: [0,1]^3 of layer i; returns (t_enter, t_exit), empty when enter > exit.
vec2 hit_layer(int i, vec3 o, vec3 d) {
    vec3 to = (world_to_tex[i] * vec4(o, 1.0)).xyz;
    vec3 td = (world_to_tex[i] * vec4(d, 0.0)).xyz;
    vec3 inv = safe_inverse(td);
    vec3 a = (vec3(0.0) - to) * inv, b = (vec3(1.0) - to) * inv;
    vec3 lo = min(a, b), hi = max(a, b);
    return vec2(max(max(lo.x, lo.y), lo.z), min(min(hi.x, hi.y), hi.z));
}

float hash(vec2 p) {  // a stable per-pixel fraction in [0, 1)
    return fract(sin(dot(p, vec2(12.9898, 78.233))) * 43758.5453);
}

// The windowed value g in [0, 1] of layer i at p, or valid = false outside its grid or on NaN.
float sample_g(int i, vec3 p, out bool valid) {
    vec3 t = (world_to_tex[i] * vec4(p, 1.0)).xyz;
    valid = inside_unit(t);
    if (!valid) return 0.0;
    float raw = texture(volume[i], t).r;
    if (isnan(raw)) { valid = false; return 0.0; }
    return clamp((value_map[i].x * raw + value_map[i].y - window_lo_width[i].x) / window_lo_width[i].y, 0.0, 1.0);
}

// The layer's value in world units (HU for CT) at p; valid = false outside its grid or on NaN.
float world_value(int i, vec3 p, out bool valid) {
    vec3 t = (world_to_tex[i] * vec4(p, 1.0)).xyz;
    valid = inside_unit(t);
    if (!valid) return 0.0;
    float raw = texture(volume[i], t).r;
    valid = !isnan(raw);
    return value_map[i].x * raw + value_map[i].y;
}

// First crossing of layer surfaces along [ta, tb]: refined by bisection; returns t or -1, and the layer.
float first_surface(vec3 o, vec3 d, float ta, float tb, out int layer_hit) {
    layer_hit = -1;
    bool below[MAX_LAYERS];
    for (int i = 0; i < MAX_LAYERS; ++i) below[i] = true;
    float t_prev = ta;
    for (int n = 0; n < 100000; ++n) {
        float t = ta + float(n) * step_mm;
        if (t > tb) break;
        for (int i = 0; i < MAX_LAYERS; ++i) {
            if (i >= n_layers) break;
            if (iso_use[i] == 0) continue;
            bool valid;
            float v = world_value(i, o + t * d, valid);
            if (valid && v >= iso_level[i] && below[i]) {
                float lo = t_prev, hi = t;
                for (int k = 0; k < 12; ++k) {  // bisection to 1/4096 of a step
                    float mid = 0.5 * (lo + hi);
                    bool ok;
                    float vm = world_value(i, o + mid * d, ok);
                    if (ok && vm >= iso_level[i]) hi = mid; else lo = mid;
                }
                layer_hit = i;
                return hi;
            }
            below[i] = !valid || v < iso_level[i];
        }
        t_prev = t;
    }
    return -1.0;
}

vec3 surface_normal(int i, vec3 p) {
    bool ok;
    float c = world_value(i, p, ok);
    vec3 grad;
    for (int k = 0; k < 3; ++k) {
        vec3 e = vec3(0.0);
        e[k] = gradient_mm;
        bool a_ok, b_ok;
        float a = world_value(i, p + e, a_ok), b = world_value(i, p - e, b_ok);
        grad[k] = ((a_ok ? a : c) - (b_ok ? b : c)) / (2.0 * gradient_mm);
    }
    return length(grad) > 0.0 ? -normalize(grad) : vec3(0.0);
}

vec4 transfer(int i, float g) {
    return texture(tf3d, vec2(g * (255.0 / 256.0) + 0.5 / 256.0, (float(i) + 0.5) / float(MAX_LAYERS)));
}

void main() {
    vec2 ndc = (gl_FragCoord.xy / viewport) * 2.0 - 1.0;
    vec3 dir = normalize(cam_forward + ndc.x * tan_half.x * cam_right + ndc.y * tan_half.y * cam_up);
    float t0 = 1e30, t1 = -1e30;
    for (int i = 0; i < MAX_LAYERS; ++i) {
        if (i >= n_layers) break;
        vec2 h = hit_layer(i, eye_local, dir);
        if (h.x <= h.y) { t0 = min(t0, h.x); t1 = max(t1, h.y); }
    }
    t0 = max(t0, 0.0);  // a camera inside a volume starts at the eye
    if (use_crop == 1) {  // crop box: one more slab test, in world space
        vec3 inv = safe_inverse(dir);
        vec3 a = (crop_min - eye_local) * inv, b = (crop_max - eye_local) * inv;
        vec3 lo = min(a, b), hi = max(a, b);
        t0 = max(t0, max(max(lo.x, lo.y), lo.z));
        t1 = min(t1, min(min(hi.x, hi.y), hi.z));
    }
    if (use_clip == 1) {  // free clip plane: the kept half-space cuts the ray at one t
        float dn = dot(clip.xyz, dir);
        float side = dot(clip.xyz, eye_local) + clip.w;
        if (abs(dn) < 1e-12) {
            if (side < 0.0) t1 = -1.0;  // parallel and outside: nothing kept
        } else {
            float tc = -side / dn;
            if (dn > 0.0) t0 = max(t0, tc); else t1 = min(t1, tc);
        }
    }
    int contact_id;
    float t_contact = hit_contacts(eye_local, dir, contact_id);
    if (contact_id >= 0) t1 = min(t1, t_contact);  // the volume in front of the contact only: depth-correct
    vec4 acc = vec4(0.0);
    float peak[MAX_LAYERS];
    bool seen[MAX_LAYERS];
    for (int i = 0; i < MAX_LAYERS; ++i) { peak[i] = 0.0; seen[i] = false; }
    if (mode == 2) {
        int layer_hit = -1;  // stays -1 when the ray misses every volume (first_surface is not called)
        float t_iso = t0 < t1 ? first_surface(eye_local, dir, t0, t1, layer_hit) : -1.0;
        if (layer_hit >= 0) {
            vec3 p = eye_local + t_iso * dir;
            bool ok;
            float v = world_value(layer_hit, p, ok);
            float g = clamp((v - window_lo_width[layer_hit].x) / window_lo_width[layer_hit].y, 0.0, 1.0);
            float light = 0.25 + 0.75 * abs(dot(surface_normal(layer_hit, p), dir));  // two-sided head light
            // A surface sits low in its window by construction: colour it from the upper part of the colormap.
            frag = vec4(transfer(layer_hit, max(g, SURFACE_G)).rgb * light, 1.0);
        } else if (contact_id >= 0) {
            frag = vec4(shade_contact(contact_id, eye_local + t_contact * dir, dir), 1.0);
        } else {
            frag = vec4(0.0, 0.0, 0.0, 1.0);
        }
        return;
    }
    if (t0 < t1) {
        float t = t0 + jitter * hash(gl_FragCoord.xy) * step_mm;
        float exponent = step_mm / reference_mm;
        for (int n = 0; n < 100000 && t <= t1; ++n, t += step_mm) {
            vec3 p = eye_local + t * dir;
            for (int i = 0; i < MAX_LAYERS; ++i) {
                if (i >= n_layers) break;
                bool valid;
                float g = sample_g(i, p, valid);
                if (!valid) continue;
                if (mode == 1) {
                    peak[i] = max(peak[i], g);
                    seen[i] = true;
                } else {
                    vec4 s = transfer(i, g);
                    float alpha = 1.0 - pow(1.0 - clamp(s.a * opacity[i], 0.0, 0.999999), exponent);  // opacity correction
                    acc.rgb += (1.0 - acc.a) * alpha * s.rgb;
                    acc.a += (1.0 - acc.a) * alpha;
                }
            }
            if (mode == 0 && acc.a >= termination) break;
        }
    }
    if (mode == 0 && contact_id >= 0 && acc.a < 1.0) {
        acc.rgb += (1.0 - acc.a) * shade_contact(contact_id, eye_local + t_contact * dir, dir);
        acc.a = 1.0;
    }
    if (mode == 1) {
        for (int i = 0; i < MAX_LAYERS; ++i) {
            if (i >= n_layers) break;
            if (!seen[i]) continue;
            vec4 c = transfer(i, peak[i]);
            acc.rgb = mix(acc.rgb, c.rgb, opacity[i]);  // MIP: the brightest sample, fully shown
            acc.a = 1.0;
        }
        if (contact_id >= 0) acc.rgb = shade_contact(contact_id, eye_local + t_contact * dir, dir);  // contacts over a MIP
    }
    frag = vec4(acc.rgb, 1.0);  // over black
}
