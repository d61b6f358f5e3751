// The headset display (WebGL into the XR framebuffer): every XR frame, at the display's own rate, both eyes of the
// latest video frame, each reprojected from the head pose it was rendered for to the head pose of now, so the head
// never waits for the network; an eye that moved is reprojected through the plane at the volume's depth (README).
import { reprojectionMatrix } from "../shared/reproject.js";
import { program, quad, source, texture, useQuad } from "../shared/gl.js";
import { frustumTangents } from "../shared/xr.js";

const IDENTITY = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
const columnMajor = (m) => [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1], m[0][2], m[1][2], m[2][2]];

export class XrDisplay {
  static async create(gl, video) {
    const [vert, frag] = await Promise.all([source("cardboard/display.vert"), source("headset/display.frag")]);
    return new XrDisplay(gl, video, vert, frag);
  }

  constructor(gl, video, vert, frag) {
    Object.assign(this, { gl, video }, program(gl, vert, frag, "headset display"));
    this.quad = quad(gl);
    this.videoTex = texture(gl);
  }

  /** One XR frame: `layer` the XRWebGLLayer, `viewerPose` now, `meta` the frame message of the video on screen,
   * `moves` each eye's move since (shared/xr.js eyeMoves; null: rotation only). Returns each eye's reprojection
   * matrix (for the tests and for support). */
  draw(layer, viewerPose, meta, moves = null) {
    const gl = this.gl;
    const video = this.video;
    const hasVideo = video.readyState >= 2 && video.videoWidth > 0 && meta?.views?.length === 2;
    gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
    useQuad(gl, this, this.quad, this.videoTex, "u_video");
    if (hasVideo) gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, video);
    gl.uniform1f(this.u.u_hasVideo, hasVideo ? 1 : 0);
    gl.uniform2f(this.u.u_videoSize, video.videoWidth || 1, video.videoHeight || 1);
    const o = viewerPose.transform.orientation;
    const now = [o.w, o.x, o.y, o.z];
    const views = [...viewerPose.views].sort((a, b) => (a.eye === "right") - (b.eye === "right"));
    gl.enable(gl.SCISSOR_TEST);
    const used = [];
    this.viewports = [];
    views.slice(0, 2).forEach((view, eye) => {
      const vp = layer.getViewport(view);
      this.viewports.push({ x: vp.x, y: vp.y, width: vp.width, height: vp.height });
      gl.viewport(vp.x, vp.y, vp.width, vp.height);
      gl.scissor(vp.x, vp.y, vp.width, vp.height);
      const rendered = hasVideo ? meta.views[eye] : null;
      const m = rendered
        ? reprojectionMatrix(meta.orientation, now, rendered.tan_left_right_bottom_top, frustumTangents(view.projectionMatrix), moves?.[eye])
        : IDENTITY;
      used.push(m);
      gl.uniformMatrix3fv(this.u.u_reproject, false, columnMajor(m));
      gl.uniform4f(this.u.u_viewport, vp.x, vp.y, vp.width, vp.height);
      const r = rendered ?? { x: 0, y: 0, width: 1, height: 1 };
      gl.uniform4f(this.u.u_eyeRect, r.x, r.y, r.width, r.height);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    });
    gl.disable(gl.SCISSOR_TEST);
    return used;
  }
}
