// One eye of the Cardboard display: each screen pixel is turned into the direction the eye sees it in through the
// lens (Cardboard v2 radial distortion), then into the frame rendered for an older head pose (rotational timewarp),
// and sampled from that eye's half of the video with the shaft names drawn for that frame. The head-locked HUD, the
// gaze reticle and the ring menu are drawn over it.
precision highp float;

uniform sampler2D u_video;
uniform vec2 u_videoSize;      // video pixels
uniform vec4 u_eyeRect;        // this eye's place in the video: x, y (from the top), width, height in pixels
uniform vec4 u_frustum;        // the rendered eye's tangents: left, right, bottom, top
uniform mat3 u_reproject;      // texture coordinates now -> those of the rendered frame (reproject.js)
uniform vec2 u_lensCentre;     // window pixels
uniform float u_tanPerPx;      // screen tangent per window pixel (the screen's distance from the lens)
uniform vec2 u_k;              // lens distortion k1, k2
uniform float u_distort;       // 1: through the lens; 0: plain (desktop check)
uniform float u_hasVideo;
uniform float u_menuOn;
uniform mat3 u_headToMenu;     // directions of the head frame now -> the frame the menu was opened in
uniform sampler2D u_menu;      // the ring menu's picture, spanning tangents -MENU_HALF..MENU_HALF
uniform float u_menuHalf;
uniform sampler2D u_labels;    // the shaft names, in the video's pixel layout (transparent elsewhere)
uniform sampler2D u_hud;       // head-locked: the reticle's contact and the colour bar, spanning ±u_hudHalf in tangent
uniform float u_hudHalf;

void main() {
  vec2 screen = (gl_FragCoord.xy - u_lensCentre) * u_tanPerPx;
  float r2 = dot(screen, screen);
  vec2 eye = u_distort > 0.5 ? screen * (1.0 + u_k.x * r2 + u_k.y * r2 * r2) : screen;
  vec3 color = vec3(0.0);
  vec2 tc = (eye - u_frustum.xz) / (u_frustum.yw - u_frustum.xz);
  vec3 h = u_reproject * vec3(tc, 1.0);
  if (u_hasVideo > 0.5 && h.z > 1e-6) {
    vec2 src = h.xy / h.z;
    if (all(greaterThanEqual(src, vec2(0.0))) && all(lessThanEqual(src, vec2(1.0)))) {
      vec2 px = vec2(u_eyeRect.x + src.x * u_eyeRect.z, u_eyeRect.y + (1.0 - src.y) * u_eyeRect.w);
      color = texture2D(u_video, px / u_videoSize).rgb;
      vec4 label = texture2D(u_labels, px / u_videoSize);
      color = mix(color, label.rgb, label.a);
    }
  }
  vec2 hm = eye / (2.0 * u_hudHalf) + 0.5;
  if (all(greaterThanEqual(hm, vec2(0.0))) && all(lessThanEqual(hm, vec2(1.0)))) {
    vec4 hud = texture2D(u_hud, vec2(hm.x, 1.0 - hm.y));
    color = mix(color, hud.rgb, hud.a);
  }
  if (u_menuOn > 0.5) {
    vec3 d = u_headToMenu * normalize(vec3(eye, -1.0));
    if (d.z < -1e-3) {
      vec2 p = d.xy / -d.z;
      vec2 m = p / (2.0 * u_menuHalf) + 0.5;
      if (all(greaterThanEqual(m, vec2(0.0))) && all(lessThanEqual(m, vec2(1.0)))) {
        vec4 item = texture2D(u_menu, vec2(m.x, 1.0 - m.y));
        color = mix(color, item.rgb, item.a);
      }
    }
  }
  float ring = length(eye);
  if (ring > 0.009 && ring < 0.015) color = mix(color, vec3(1.0), 0.85);
  // Outside the lens's useful field the view fades to black, as in the viewer itself.
  gl_FragColor = vec4(color * (1.0 - smoothstep(1.6, 1.75, length(eye))), 1.0);
}
