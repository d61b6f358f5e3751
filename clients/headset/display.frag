// One eye of a headset: each pixel of the eye's view now is turned into the frame rendered for an older head pose
// (rotational timewarp, reproject.js) and sampled from that eye's half of the video.
precision highp float;

uniform sampler2D u_video;
uniform vec2 u_videoSize;      // video pixels
uniform vec4 u_eyeRect;        // this eye's place in the video: x, y (from the top), width, height in pixels
uniform mat3 u_reproject;      // texture coordinates of the view now -> those of the rendered frame's eye
uniform vec4 u_viewport;       // this view's viewport in the XR framebuffer: x, y, width, height
uniform float u_hasVideo;

void main() {
  vec2 st = (gl_FragCoord.xy - u_viewport.xy) / u_viewport.zw;
  vec3 h = u_reproject * vec3(st, 1.0);
  vec3 color = vec3(0.02);
  if (u_hasVideo > 0.5 && h.z > 1e-6) {
    vec2 src = h.xy / h.z;
    if (all(greaterThanEqual(src, vec2(0.0))) && all(lessThanEqual(src, vec2(1.0)))) {
      vec2 px = vec2(u_eyeRect.x + src.x * u_eyeRect.z, u_eyeRect.y + (1.0 - src.y) * u_eyeRect.w);
      color = texture2D(u_video, px / u_videoSize).rgb;
    }
  }
  gl_FragColor = vec4(color, 1.0);
}
