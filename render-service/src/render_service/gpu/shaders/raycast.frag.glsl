#version 450
// Front-to-back ray casting in world space through every layer's own grid.
#include "layers.glsl"

uniform vec3 eye_local;       // this eye's position in the local frame
uniform vec3 cam_right;       // screen right, up and forward (world, unit)
uniform vec3 cam_up;
uniform vec3 cam_forward;
uniform vec4 frustum;         // tangents of the half-angles: left (<0), right, bottom (<0), top
uniform vec4 view_rect;       // this eye's viewport in framebuffer pixels: x, y, width, height
uniform float step_mm;        // sample spacing along the ray
uniform float jitter;         // 0 or 1: offset each ray's first sample by a per-pixel fraction of a step
uniform float termination;    // stop when accumulated opacity reaches this (early ray termination)
// Compiled per variant (no per-sample branch on them): MODE 0 composite, 1 maximum intensity projection,
// 2 first-hit isosurface; ESS 1 skips bricks whose samples are all transparent; PEEL 1 draws the skin peel.
#ifndef MODE
#define MODE 0
#endif
#ifndef ESS
#define ESS 1
#endif
#ifndef PEEL
#define PEEL 0
#endif
// SHOWN_BOX 1: the last layer (the activity field) is sampled only on the ray's part inside shown_min…shown_max (the
// box of its voxels above its threshold), in a march of its own between two marches of the other layers: in
// llvmpipe only loop trip counts save work (a branch runs both sides), so a sub-box costs only its own samples.
#ifndef SHOWN_BOX
#define SHOWN_BOX 0
#endif
uniform vec3 shown_min;
uniform vec3 shown_max;
uniform float iso_level[MAX_LAYERS];  // isosurface: the world value of each layer's surface
uniform int iso_use[MAX_LAYERS];      // isosurface: 1 when the layer has a surface
uniform float gradient_mm;            // isosurface: central-difference distance for normals
uniform sampler2D tf3d;       // TABLE_SIZE × MAX_LAYERS RGBA: colour, and opacity per step (corrected from per reference_mm)
uniform int use_crop;         // 1: keep only the world box [crop_min, crop_max] (local frame)
uniform vec3 crop_min;
uniform vec3 crop_max;
uniform int use_clip;         // 1: keep only the half-space dot(clip.xyz, p) + clip.w >= 0 (local frame)
uniform vec4 clip;
uniform vec4 contact[MAX_CONTACTS];         // centre (local frame) and radius, mm
uniform vec4 contact_colour[MAX_CONTACTS];  // rgb, and the cosine below which the rim is the outline
uniform vec4 shaft_start[MAX_CONTACTS];     // cylinder axis start (local frame) and radius, mm
uniform vec3 shaft_end[MAX_CONTACTS];
uniform vec3 shaft_colour;
// Electrodes come in chunks of up to CHUNK (contacts of one shaft, then its cylinders): a ray tests a chunk's
// bounding sphere first, so it pays for the few electrodes near it, not for all of them.
uniform int n_chunks;
uniform vec4 chunk_bound[MAX_CHUNKS];       // centre (local frame) and radius, mm
uniform ivec4 chunk_range[MAX_CHUNKS];      // first contact, contact count, first cylinder, cylinder count
uniform sampler3D occupancy[MAX_LAYERS];    // per layer: 1 where a brick can contribute, 0 where it cannot
uniform vec3 texels[MAX_LAYERS];            // each layer's grid size (uniforms: textureSize() in a loop misread on llvmpipe)
uniform ivec3 bricks[MAX_LAYERS];           // each layer's brick-grid size
const float BRICK_VOXELS = float(BRICK);    // voxels per brick edge
uniform float peel[MAX_LAYERS];             // composite: per layer, mm skipped after the ray first meets the head
uniform float peel_spares[MAX_LAYERS];      // composite: per layer, windowed values never peeled from here (metal)
uniform int use_planes;                     // bit k: show the MPR plane through the cursor normal to axis k
uniform vec3 cursor_local;
out vec4 frag;

#include "electrodes.glsl"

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

// The windowed value g in [0, 1] of layer i at texture point t, or valid = false outside its grid or on NaN.
float sample_g_tex(int i, vec3 t, out bool valid) {
    valid = inside_unit(t);
    if (!valid) return 0.0;
    float raw = texture(volume[i], t).r;
    if (isnan(raw)) { valid = false; return 0.0; }
    return clamp((value_map[i].x * raw + value_map[i].y - window_lo_width[i].x) / window_lo_width[i].y, 0.0, 1.0);
}

float sample_g(int i, vec3 p, out bool valid) {
    return sample_g_tex(i, (world_to_tex[i] * vec4(p, 1.0)).xyz, valid);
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

// Empty-space skipping. Brick (i, j, k) of a layer covers texels [BRICK·i, BRICK·(i+1)) × …; its occupancy was computed over
// the voxels a trilinear sample there can touch (one voxel beyond each side), under the current transfer function.
vec2 layer_span[MAX_LAYERS];  // each layer's (t_enter, t_exit) along the current ray

bool occupied_brick(int i, vec3 t) {
    ivec3 b = ivec3(floor(t * texels[i] / BRICK_VOXELS));
    return texelFetch(occupancy[i], clamp(b, ivec3(0), bricks[i] - 1), 0).r > 0.5;
}

// The ray in each layer's texture space (set once per ray): samples and brick walks need no matrix products.
vec3 tex_o[MAX_LAYERS], tex_d[MAX_LAYERS];

void set_texture_rays(vec3 o, vec3 d) {
    for (int i = 0; i < N_LAYERS; ++i) {
        tex_o[i] = (world_to_tex[i] * vec4(o, 1.0)).xyz;
        tex_d[i] = (world_to_tex[i] * vec4(d, 0.0)).xyz;
    }
}

// The ray parameter where the ray leaves the brick of layer i that holds the point at t.
float brick_exit(int i, float t) {
    vec3 xo = tex_o[i] * texels[i], xd = tex_d[i] * texels[i];
    vec3 lo = floor((xo + t * xd) / BRICK_VOXELS) * BRICK_VOXELS;
    vec3 inv = safe_inverse(xd);
    vec3 e = max((lo - xo) * inv, (lo + BRICK_VOXELS - xo) * inv);
    return min(min(e.x, e.y), e.z);
}

// From t, the ray parameter up to which occupancy stays the same: the nearest exit of the current brick of any
// layer holding the point, or the entry of a layer not yet reached. ``occupied``: some layer can contribute at t
// (then nothing needs checking before the returned t; otherwise the march jumps there).
float brick_region(float t, out bool occupied) {
    float until = 1e30;
    occupied = false;
    for (int i = 0; i < N_LAYERS; ++i) {
        if (i >= n_layers) break;
        vec3 tex = tex_o[i] + t * tex_d[i];
        if (inside_unit(tex)) {
            occupied = occupied || occupied_brick(i, tex);
            until = min(until, brick_exit(i, t));
        } else if (t < layer_span[i].x) {
            until = min(until, layer_span[i].x);
        } else if (t <= layer_span[i].y) {
            occupied = true;  // on a face but just outside by rounding: sample here, look again next step
            until = t;
        }
    }
    return until;
}

// At sample n (at t) of the lattice start + n·step: when no layer can contribute here, move n to just before the
// first sample past the empty region (the loop's ++n lands on it) and say so; otherwise note how far the current
// bricks reach, so occupancy is looked up again only there.
bool skip_empty(inout int n, float start, float t, inout float check_at) {
    if (t < check_at) return false;
    bool occupied;
    float until = brick_region(t, occupied);
    if (occupied) {
        check_at = until;
        return false;
    }
    n = max(n + 1, int(ceil((until - start) / step_mm))) - 1;
    return true;
}

// First crossing of layer surfaces along [ta, tb]: refined by bisection; returns t or -1, and the layer.
float first_surface(vec3 o, vec3 d, float ta, float tb, out int layer_hit) {
    layer_hit = -1;
    bool below[MAX_LAYERS];
    for (int i = 0; i < MAX_LAYERS; ++i) below[i] = true;
    float t_prev = ta;
    float check_at = -1e30;  // occupancy is looked up again only from here (the end of the current bricks)
    for (int n = 0; n < MAX_SAMPLES; ++n) {
        float t = ta + float(n) * step_mm;
        if (t > tb) break;
        if (ESS == 1 && skip_empty(n, ta, t, check_at)) continue;  // no brick below a surface holds a crossing
        for (int i = 0; i < N_LAYERS; ++i) {
            if (i >= n_layers) break;
            if (iso_use[i] == 0) continue;
            bool valid;
            float v = world_value(i, o + t * d, valid);
            if (valid && v >= iso_level[i] && below[i]) {
                float lo = t_prev, hi = t;
                for (int k = 0; k < BISECTION_STEPS; ++k) {  // bisection to 1/2^BISECTION_STEPS of a step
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
    return texture(tf3d, table_coord(g, i));
}

// The nearest point of the cursor's planes (bits of use_planes: normal x, y, z) in [ta, tb] inside a layer,
// coloured as the MPR draws it there; -1 when none.
float hit_planes(vec3 o, vec3 d, float ta, float tb, out vec3 colour) {
    float best = -1.0;
    colour = vec3(0.0);
    for (int k = 0; k < 3; ++k) {
        if ((use_planes & (1 << k)) == 0 || abs(d[k]) < 1e-12) continue;
        float t = (cursor_local[k] - o[k]) / d[k];
        if (t < ta || t > tb || (best >= 0.0 && t >= best)) continue;
        vec3 p = o + t * d;
        bool inside = false;
        for (int i = 0; i < N_LAYERS; ++i) {
            if (i >= n_layers) break;
            inside = inside || inside_unit((world_to_tex[i] * vec4(p, 1.0)).xyz);
        }
        if (!inside) continue;
        best = t;
        colour = layers_at(p);
    }
    return best;
}

// The march's state along one ray: composite colour and opacity and where the skin peel counts from; MIP peaks.
vec4 acc = vec4(0.0);
float head = 1e30;  // where the ray first met a visible sample of a peeled layer: the skin peel counts from there
float peak[MAX_LAYERS];
bool seen[MAX_LAYERS];
float check_at = -1e30;  // occupancy is looked up again only from here (the end of the current bricks)

// Samples start + n·step from n = n_from while t <= to, through the first ``used`` layers; returns the n it stopped
// at (the next march's first), with ``done`` set when the ray is opaque.
int march(float start, int n_from, float to, int used, inout bool done) {
    int n = n_from;
    for (; n < MAX_SAMPLES; ++n) {  // a bound for the compiler; rays end at t1
        float t = start + float(n) * step_mm;  // on a lattice: skipping changes no sample position
        if (t > to) break;
        if (ESS == 1 && MODE == 0 && skip_empty(n, start, t, check_at)) continue;
        for (int i = 0; i < N_LAYERS; ++i) {
            if (i >= used || i >= n_layers) break;
            bool valid;
            float g = sample_g_tex(i, tex_o[i] + t * tex_d[i], valid);
            if (!valid) continue;
            if (MODE == 1) {
                peak[i] = max(peak[i], g);
                seen[i] = true;
            } else {
                vec4 s = transfer(i, g);
                float alpha = s.a;  // opacity-corrected for this step in the table (no pow per sample)
#if PEEL == 1
                // Branch-free (a branch here halves llvmpipe's speed): the first visible sample of a peeled layer
                // marks the head; the layer is not drawn until the peel depth past it, but for its metal.
                head = (peel[i] > 0.0 && alpha > 0.0 && head > 1e29) ? t : head;
                alpha = (peel[i] > 0.0 && t < head + peel[i] && g < peel_spares[i]) ? 0.0 : alpha;
#endif
                acc.rgb += (1.0 - acc.a) * alpha * s.rgb;
                acc.a += (1.0 - acc.a) * alpha;
            }
        }
        if (MODE == 0 && acc.a >= termination) { done = true; break; }
    }
    return n;
}

void main() {
    vec2 px = (gl_FragCoord.xy - view_rect.xy) / view_rect.zw;  // 0…1 across this eye's viewport
    vec3 dir = normalize(cam_forward + mix(frustum.x, frustum.y, px.x) * cam_right
                         + mix(frustum.z, frustum.w, px.y) * cam_up);
    float t0 = 1e30, t1 = -1e30;
    for (int i = 0; i < MAX_LAYERS; ++i) {
        layer_span[i] = vec2(1e30, -1e30);
        if (i >= n_layers) break;
        vec2 h = hit_layer(i, eye_local, dir);
        layer_span[i] = h;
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
    set_texture_rays(eye_local, dir);
    // Opaque surfaces in the same march: electrodes (never cropped) and the cursor's planes (cropped as the
    // volumes); the volume is composited only in front of the nearest one, so depth is right.
    vec3 surface_colour;
    float t_surface = hit_electrodes(eye_local, dir, surface_colour);
    if (use_planes != 0) {
        vec3 plane_colour;
        float t_plane = hit_planes(eye_local, dir, t0, t_surface >= 0.0 ? min(t1, t_surface) : t1, plane_colour);
        if (t_plane >= 0.0) { t_surface = t_plane; surface_colour = plane_colour; }
    }
    if (t_surface >= 0.0) t1 = min(t1, t_surface);
    for (int i = 0; i < MAX_LAYERS; ++i) { peak[i] = 0.0; seen[i] = false; }
    if (MODE == 2) {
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
        } else {
            frag = vec4(t_surface >= 0.0 ? surface_colour : vec3(0.0), 1.0);
        }
        return;
    }
    if (t0 < t1) {
        float start = t0 + jitter * hash(gl_FragCoord.xy) * step_mm;
        bool done = false;
#if SHOWN_BOX == 1
        vec3 inv = safe_inverse(dir);
        vec3 a = (shown_min - eye_local) * inv, b = (shown_max - eye_local) * inv;
        float ta = max(max(max(min(a.x, b.x), min(a.y, b.y)), min(a.z, b.z)), t0);
        float tb = min(min(min(max(a.x, b.x), max(a.y, b.y)), max(a.z, b.z)), t1);
        if (ta < tb) {
            int n = march(start, 0, ta, N_LAYERS - 1, done);
            if (!done) n = march(start, n, tb, N_LAYERS, done);
            if (!done) march(start, n, t1, N_LAYERS - 1, done);
        } else {
            march(start, 0, t1, N_LAYERS - 1, done);
        }
#else
        march(start, 0, t1, N_LAYERS, done);
#endif
    }
    if (MODE == 0 && t_surface >= 0.0 && acc.a < 1.0) {
        acc.rgb += (1.0 - acc.a) * surface_colour;
        acc.a = 1.0;
    }
    if (MODE == 1) {
        for (int i = 0; i < N_LAYERS; ++i) {
            if (i >= n_layers) break;
            if (!seen[i]) continue;
            vec4 c = transfer(i, peak[i]);
            acc.rgb = mix(acc.rgb, c.rgb, opacity[i]);  // MIP: the brightest sample, fully shown
            acc.a = 1.0;
        }
        if (t_surface >= 0.0) acc.rgb = surface_colour;  // electrodes and planes over a MIP
    }
    frag = vec4(acc.rgb, 1.0);  // over black
}
