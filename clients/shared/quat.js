// Quaternions (w, x, y, z) and the head pose from DeviceOrientationEvent, in the renderer's head frame:
// x right, y up, z backwards (the camera looks along -z), as proto/…/schemas/pose.json defines it.

/** Hamilton product a·b: the rotation b followed by a. */
export function multiply(a, b) {
  const [aw, ax, ay, az] = a;
  const [bw, bx, by, bz] = b;
  return [
    aw * bw - ax * bx - ay * by - az * bz,
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
  ];
}

export function conjugate([w, x, y, z]) {
  return [w, -x, -y, -z];
}

export function normalize(q) {
  const n = Math.hypot(...q);
  if (!(n > 1e-12)) throw new RangeError(`not a rotation: ${q}`);
  return q.map((v) => v / n);
}

/** Rotation by `angle` radians about a unit axis. */
export function axisAngle([x, y, z], angle) {
  const s = Math.sin(angle / 2);
  return [Math.cos(angle / 2), x * s, y * s, z * s];
}

/** 3×3 rotation matrix (row-major arrays) of a unit quaternion. */
export function matrix([w, x, y, z]) {
  return [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ];
}

export function rotate(q, v) {
  const m = matrix(q);
  return m.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]);
}

const DEG = Math.PI / 180;
// Earth coordinates (x east, y north, z up) to a y-up world (x east, y up, z south): -90° about x.
const EARTH_TO_WORLD = axisAngle([1, 0, 0], -Math.PI / 2);

/**
 * The head orientation from DeviceOrientationEvent angles (degrees; W3C: intrinsic Z-X'-Y'' alpha, beta, gamma,
 * device frame → Earth frame) and the screen orientation angle (screen.orientation.angle, degrees).
 *
 * The head frame is the screen's: x right and y up as the content is drawn, z towards the viewer, so the viewer
 * looks out of the back of the phone along -z. The result rotates the head frame into a y-up world
 * (x east, y up, z south): holding the phone upright with the content the right way up and looking north gives the
 * identity in every screen orientation. Recentring (the server's recenter control) makes any heading "straight at
 * the patient".
 */
export function fromDeviceOrientation(alpha, beta, gamma, screenAngle = 0) {
  const device = multiply(
    multiply(axisAngle([0, 0, 1], alpha * DEG), axisAngle([1, 0, 0], beta * DEG)),
    axisAngle([0, 1, 0], gamma * DEG),
  );
  // The content is drawn rotated by -screenAngle about the screen normal relative to the device's own axes.
  const screen = axisAngle([0, 0, 1], -screenAngle * DEG);
  return normalize(multiply(multiply(EARTH_TO_WORLD, device), screen));
}

/** Forward (the view direction, -z of the head frame) in the world frame of a head orientation. */
export function forward(q) {
  return rotate(q, [0, 0, -1]);
}

/** Up (+y of the head frame) in the world frame. */
export function up(q) {
  return rotate(q, [0, 1, 0]);
}
