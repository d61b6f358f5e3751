// The Cardboard display in WebGL 1: both eyes of the latest video frame, reprojected for the current head pose and
// pre-distorted for the lenses, with the gaze reticle, the ring menu, the shaft names (in the frame's picture space)
// and the head-locked HUD (overlay.js).
import { CARDBOARD_V2 } from "../shared/distortion.js";
import { program, quad, source, texture } from "../shared/gl.js";
import { relativeRotation, reprojectionMatrix } from "../shared/reproject.js";
import { CARDBOARD_V2_VIEWER, lensCentrePx } from "../shared/viewer.js";
import { HUD_HALF } from "./overlay.js";

export const MENU_HALF = 0.35; // the menu spans ±0.35 in tangent (about ±19°)
const IDENTITY = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];

const columnMajor = (m) => [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1], m[0][2], m[1][2], m[2][2]];

export class Display {
  static async create(canvas, video) {
    const gl = canvas.getContext("webgl", { antialias: false, preserveDrawingBuffer: true, alpha: false });
    if (!gl) throw new Error("WebGL is not available in this browser");
    const [vert, frag] = await Promise.all([source("cardboard/display.vert"), source("cardboard/display.frag")]);
    return new Display(gl, canvas, video, vert, frag);
  }

  constructor(gl, canvas, video, vert, frag) {
    Object.assign(this, { gl, canvas, video }, program(gl, vert, frag, "Cardboard display"));
    quad(gl); // bound once: this display draws nothing else
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    this.videoTex = this.texture();
    this.menuTex = this.texture();
    this.labelsTex = this.texture([0, 0, 0, 0]); // transparent until the first names and HUD are drawn
    this.hudTex = this.texture([0, 0, 0, 0]);
    this.menuCanvas = document.createElement("canvas");
    this.menuCanvas.width = this.menuCanvas.height = 256;
    this.distort = true;
    this.screenMm = null;
  }

  texture(rgba = [0, 0, 0, 255]) {
    return texture(this.gl, rgba);
  }

  /** Draw the ring menu's picture: items at their tangent positions, the one under the reticle highlighted. */
  drawMenu(items, highlighted) {
    const c = this.menuCanvas;
    const ctx = c.getContext("2d");
    ctx.clearRect(0, 0, c.width, c.height);
    const toPx = (t) => (t / (2 * MENU_HALF) + 0.5) * c.width;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    for (const item of items) {
      const x = toPx(item.at[0]);
      const y = c.height - toPx(item.at[1]);
      ctx.beginPath();
      ctx.arc(x, y, 36, 0, 2 * Math.PI);
      ctx.fillStyle = item.id === highlighted ? "rgba(79,179,255,0.95)" : "rgba(27,32,38,0.85)";
      ctx.fill();
      ctx.lineWidth = 3;
      ctx.strokeStyle = "#4fb3ff";
      ctx.stroke();
      ctx.fillStyle = "#fff";
      ctx.font = `bold ${item.label.length > 6 ? 14 : 18}px system-ui, sans-serif`;
      ctx.fillText(item.label, x, y);
    }
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, this.menuTex);
    gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, c);
  }

  /** Upload a canvas (the shaft names or the HUD, overlay.js) to its texture. */
  upload(which, canvas) {
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, which === "labels" ? this.labelsTex : this.hudTex);
    gl.pixelStorei(gl.UNPACK_PREMULTIPLY_ALPHA_WEBGL, false);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, canvas);
  }

  /** Size the canvas to the window's device pixels. */
  resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(this.canvas.clientWidth * dpr);
    const h = Math.round(this.canvas.clientHeight * dpr);
    if (this.canvas.width !== w || this.canvas.height !== h) Object.assign(this.canvas, { width: w, height: h });
    return [w, h];
  }

  /**
   * One display frame: `head` is the orientation now, `meta` the frame message of the video frame on screen (its
   * orientation and eye frusta), `menu` {rotation: head orientation when opened} or null.
   */
  draw(head, meta, menu) {
    const gl = this.gl;
    const [w, h] = this.resize();
    const video = this.video;
    const hasVideo = video.readyState >= 2 && video.videoWidth > 0 && meta?.views?.length === 2;
    gl.useProgram(this.program);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.videoTex);
    if (hasVideo) {
      gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, video);
    }
    gl.uniform1i(this.u.u_video, 0);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, this.menuTex);
    gl.uniform1i(this.u.u_menu, 1);
    gl.uniform1f(this.u.u_menuHalf, MENU_HALF);
    gl.activeTexture(gl.TEXTURE2);
    gl.bindTexture(gl.TEXTURE_2D, this.labelsTex);
    gl.uniform1i(this.u.u_labels, 2);
    gl.activeTexture(gl.TEXTURE3);
    gl.bindTexture(gl.TEXTURE_2D, this.hudTex);
    gl.uniform1i(this.u.u_hud, 3);
    gl.uniform1f(this.u.u_hudHalf, HUD_HALF);
    gl.uniform1f(this.u.u_hasVideo, hasVideo ? 1 : 0);
    gl.uniform2f(this.u.u_videoSize, video.videoWidth || 1, video.videoHeight || 1);
    gl.uniform2f(this.u.u_k, CARDBOARD_V2.k1, CARDBOARD_V2.k2);
    gl.uniform1f(this.u.u_distort, this.distort ? 1 : 0);
    const pxPerMm = w / this.screenWidthMm(w);
    gl.uniform1f(this.u.u_tanPerPx, 1 / (pxPerMm * CARDBOARD_V2_VIEWER.screenToLensMm));
    gl.uniform1f(this.u.u_menuOn, menu ? 1 : 0);
    const toMenu = menu ? relativeRotation(menu.rotation, head) : IDENTITY; // head now → the menu's frame
    gl.uniformMatrix3fv(this.u.u_headToMenu, false, columnMajor(toMenu));
    gl.enable(gl.SCISSOR_TEST);
    for (const eye of [0, 1]) {
      gl.viewport(eye * Math.floor(w / 2), 0, Math.floor(w / 2), h);
      gl.scissor(eye * Math.floor(w / 2), 0, Math.floor(w / 2), h);
      const view = hasVideo ? meta.views[eye] : { x: 0, y: 0, width: 1, height: 1, tan_left_right_bottom_top: [-1, 1, -1, 1] };
      const frustum = view.tan_left_right_bottom_top;
      const m = hasVideo ? reprojectionMatrix(meta.orientation, head, frustum) : IDENTITY;
      gl.uniformMatrix3fv(this.u.u_reproject, false, columnMajor(m));
      gl.uniform4f(this.u.u_frustum, ...frustum);
      gl.uniform4f(this.u.u_eyeRect, view.x, view.y, view.width, view.height);
      gl.uniform2f(this.u.u_lensCentre, ...lensCentrePx(eye, w, h, pxPerMm));
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    }
  }

  /** The screen's physical width (mm): given, or guessed from CSS pixels (about 160 per inch on phones). */
  screenWidthMm(widthPx) {
    if (this.screenMm) return this.screenMm;
    const cssPx = widthPx / (window.devicePixelRatio || 1);
    return (cssPx / 160) * 25.4;
  }
}
