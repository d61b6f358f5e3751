#version 450
// A planar (MPR) image: each pixel is a world point on the plane; all layers are sampled trilinearly there.
#include "layers.glsl"

uniform vec3 origin_local;  // centre of the bottom-left pixel, in the local frame
uniform vec3 step_right;    // world step one pixel right
uniform vec3 step_up;       // world step one pixel up
out vec4 frag;

void main() {
    vec2 px = gl_FragCoord.xy - 0.5;
    frag = vec4(layers_at(origin_local + px.x * step_right + px.y * step_up), 1.0);
}
