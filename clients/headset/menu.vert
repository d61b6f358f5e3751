// The wrist menu: a unit quad placed in each eye's view by u_mvp (projection · view · the panel's place and size).
attribute vec2 a_position;
uniform mat4 u_mvp;
varying vec2 v_uv;
void main() {
  v_uv = a_position * 0.5 + 0.5;
  gl_Position = u_mvp * vec4(a_position * 0.5, 0.0, 1.0);
}
