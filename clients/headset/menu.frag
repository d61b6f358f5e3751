// The wrist menu's picture (a canvas, its first row at the top).
precision mediump float;
uniform sampler2D u_menu;
varying vec2 v_uv;
void main() {
  gl_FragColor = texture2D(u_menu, vec2(v_uv.x, 1.0 - v_uv.y));
}
