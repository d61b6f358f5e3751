// A full-screen quad; the fragment shader works from gl_FragCoord.
attribute vec2 a_position;
void main() {
  gl_Position = vec4(a_position, 0.0, 1.0);
}
