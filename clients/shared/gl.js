// WebGL helpers the stereo displays share: a shader from the page's files, a program with its uniform locations by
// name, a linear, edge-clamped texture, and the quad most of them draw.

/** A shader's source, fetched from /clients/ on this origin. */
export async function source(path) {
  const r = await fetch(`/clients/${path}`);
  if (!r.ok) throw new Error(`shader ${path}: HTTP ${r.status}`);
  return r.text();
}

function compile(gl, type, text, name) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, text);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
    const numbered = text.split("\n").map((line, i) => `${String(i + 1).padStart(3)} ${line}`).join("\n");
    throw new Error(`${name} did not compile: ${gl.getShaderInfoLog(shader)}\n${numbered}`);
  }
  return shader;
}

/** The linked program (attribute 0: a_position) and its uniforms' locations by name. */
export function program(gl, vert, frag, name) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, vert, `${name} (vertex)`));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, frag, `${name} (fragment)`));
  gl.bindAttribLocation(p, 0, "a_position");
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(`${name}: ${gl.getProgramInfoLog(p)}`);
  const u = {};
  for (let i = 0; i < gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS); i++) {
    const uniform = gl.getActiveUniform(p, i).name;
    u[uniform] = gl.getUniformLocation(p, uniform);
  }
  return { program: p, u };
}

/** A 1×1 texture of `rgba`, linear and clamped to its edges (video and canvases are uploaded into it). */
export function texture(gl, rgba = [0, 0, 0, 255]) {
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
    [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, 1, 1, 0, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(rgba));
  return tex;
}

/** The quad −1…1 as a triangle strip (attribute 0), in a buffer of its own. */
export function quad(gl) {
  const buffer = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  return buffer;
}

/** Draw with `drawer`'s program ({ program, u }) over the quad `buffer`, `tex` on texture unit 0 as `sampler`. */
export function useQuad(gl, drawer, buffer, tex, sampler) {
  gl.useProgram(drawer.program);
  gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
  gl.enableVertexAttribArray(0);
  gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
  gl.activeTexture(gl.TEXTURE0);
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.uniform1i(drawer.u[sampler], 0);
}
