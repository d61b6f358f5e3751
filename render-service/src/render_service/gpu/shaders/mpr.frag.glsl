#version 450
// A planar (MPR) image: each pixel is a world point on the plane; all layers are sampled trilinearly there.
// Electrode contacts near the plane and the cursor's crosshair are drawn over the image (no depth test).
#include "layers.glsl"

uniform vec3 origin_local;  // centre of the bottom-left pixel, in the local frame
uniform vec3 step_right;    // world step one pixel right
uniform vec3 step_up;       // world step one pixel up

uniform int n_contacts;                    // only the contacts within the slab, nearest last (drawn on top)
uniform vec4 contact_px[MAX_CONTACTS];     // window-space centre (x, y) and radius in pixels; w unused
uniform vec3 contact_colour[MAX_CONTACTS];

uniform int crosshair;         // 1: draw the cursor's lines
uniform ivec2 cursor_pixel;    // the pixel (x, y from the bottom) the cursor falls in
uniform float crosshair_gap;   // the lines stop this many pixels from the cursor's pixel
uniform vec4 crosshair_colour; // rgb and coverage
out vec4 frag;

uniform float outline_px;      // the contacts' dark outline, in pixels (OUTLINE_PX at the view's density)

vec3 draw_contacts(vec3 colour) {
    for (int i = 0; i < MAX_CONTACTS; ++i) {
        if (i >= n_contacts) break;
        float d = distance(gl_FragCoord.xy, contact_px[i].xy);
        float r = contact_px[i].z;
        if (d <= r) colour = d > r - outline_px ? contact_colour[i] * OUTLINE_SHADE : contact_colour[i];
    }
    return colour;
}

vec3 draw_crosshair(vec3 colour) {
    ivec2 pixel = ivec2(gl_FragCoord.xy);  // fragment centres are at +0.5: this is the pixel index
    ivec2 off = abs(pixel - cursor_pixel);
    bool on_line = (off.x == 0 && float(off.y) > crosshair_gap) || (off.y == 0 && float(off.x) > crosshair_gap);
    return on_line ? mix(colour, crosshair_colour.rgb, crosshair_colour.a) : colour;
}

void main() {
    vec2 px = gl_FragCoord.xy - 0.5;
    vec3 colour = layers_at(origin_local + px.x * step_right + px.y * step_up);
    colour = draw_contacts(colour);
    if (crosshair != 0) colour = draw_crosshair(colour);
    frag = vec4(colour, 1.0);
}
