#version 450
// Adaptive resolution: one eye's low-resolution image stretched over its full-size viewport, filtered
// linearly and clamped to that eye's own texels (the other eye never bleeds in).
uniform sampler2D src;
uniform vec4 src_rect;  // this eye in the low-resolution image: x, y, width, height (texels)
uniform vec4 dst_rect;  // this eye in the output: x, y, width, height (pixels)
out vec4 frag;

void main() {
    vec2 f = (gl_FragCoord.xy - dst_rect.xy) / dst_rect.zw;
    vec2 texel = src_rect.xy + clamp(f * src_rect.zw, vec2(0.5), src_rect.zw - 0.5);
    frag = vec4(texture(src, texel / vec2(textureSize(src, 0))).rgb, 1.0);
}
