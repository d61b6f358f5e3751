// The menu of the stereo viewers (Cardboard's ring menu, the headset's wrist menu): its entries and what choosing
// one sends. The server's state message is the truth for what is on; only the layer cycle's step is kept here.
import { centre } from "./geometry.js";

/** The entries: layer, play, crop, the activity switch when the session has the iEEG activity layer, recenter. */
export function menuEntries(layers) {
  return [
    { id: "layer", label: "layer" },
    { id: "play", label: "play" },
    { id: "crop", label: "crop" },
    ...(layers.some((l) => l.modality === "ACTIVITY") ? [{ id: "activity", label: "activity" }] : []),
    { id: "recenter", label: "centre" },
  ];
}

/** Send what choosing `id` means on `stream` (a StreamClient with the server's controls): `extent` the case's
 * [lo, hi] (mm), `shownTime` the time of the frame on screen, `layerMode` the cycle's step (0: all volumes, k: the
 * k-th alone). Returns the new layer cycle step. */
export function choose(id, stream, { extent, shownTime, layerMode }) {
  const L = stream.controls;
  if (!L) return layerMode; // no state from the service yet
  if (id === "recenter") {
    stream.control({ op: "recenter" });
  } else if (id === "play") {
    stream.control({ op: "time", t_s: shownTime ?? L.time_s ?? 0, playing: !L.playing });
  } else if (id === "crop") {
    const [lo, hi] = extent;
    const c = centre(extent);
    // The half of the head nearer the viewer is cut away (the front half when looking from the front).
    stream.control({ op: "crop", box_mm: L.crop_mm ? null : [lo[0], lo[1], lo[2], hi[0], c[1], hi[2]] });
  } else if (id === "layer") {
    const volumes = (stream.session?.layers ?? []).filter((l) => l.modality !== "ACTIVITY");
    const mode = (layerMode + 1) % (volumes.length + 1);
    volumes.forEach((l, k) => stream.control({ op: "layer", index: l.index, visible: mode === 0 || mode === k + 1 }));
    return mode;
  } else if (id === "activity") {
    const field = (stream.session?.layers ?? []).find((l) => l.modality === "ACTIVITY");
    if (field) stream.control({ op: "layer", index: field.index, visible: !(L.layers?.[String(field.index)]?.visible ?? true) });
  }
  return layerMode;
}
