#version 450
// RGB → YUV 4:2:0 (I420) on the GPU, so the CPU reads back 1.5 bytes per pixel and hands the planes to the encoder
// without a colour conversion of its own. The output is one 8-bit image ``size.x`` wide and 1.5 ``size.y`` high whose
// rows, read back bottom row first, are the I420 buffer in memory order: the Y plane (row r = image row r from the
// top), then U and V (each size/2, two chroma rows per output row). BT.601 limited range, as FFmpeg's swscale
// converts rgb24 to yuv420p by default; chroma is the mean of each 2 × 2 block.
uniform sampler2D rgb;     // the frame: texel row 0 = the image's top row, or its bottom row with ``flip``
uniform int flip;          // 1: the frame as rendered (GL rows bottom-up)
uniform ivec2 size;        // the frame's width and height (width even, height a multiple of 4)
out vec4 frag;

vec3 at(ivec2 p) {
    return texelFetch(rgb, flip == 1 ? ivec2(p.x, size.y - 1 - p.y) : p, 0).rgb;
}

float luma(vec3 c) {
    return (16.0 + 65.481 * c.r + 128.553 * c.g + 24.966 * c.b) / 255.0;
}

void main() {
    ivec2 o = ivec2(gl_FragCoord.xy);  // output column, and the memory row
    int w = size.x, h = size.y;
    if (o.y < h) {
        frag = vec4(luma(at(o)), 0.0, 0.0, 1.0);
        return;
    }
    int plane_rows = h / 4;                 // output rows per chroma plane (w/2 × h/2 bytes, w bytes per row)
    int r = o.y - h;
    bool is_v = r >= plane_rows;
    int k = (is_v ? r - plane_rows : r) * w + o.x;  // byte index within the plane
    ivec2 c = ivec2(k % (w / 2), k / (w / 2)) * 2;  // the block's top-left pixel
    vec3 m = 0.25 * (at(c) + at(c + ivec2(1, 0)) + at(c + ivec2(0, 1)) + at(c + ivec2(1, 1)));
    float u = (128.0 - 37.797 * m.r - 74.203 * m.g + 112.0 * m.b) / 255.0;
    float v = (128.0 + 112.0 * m.r - 93.786 * m.g - 18.214 * m.b) / 255.0;
    frag = vec4(is_v ? v : u, 0.0, 0.0, 1.0);
}
