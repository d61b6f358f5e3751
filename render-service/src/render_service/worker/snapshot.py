"""One snapshot, rendered inside a worker process: the case's layers at the level the output needs, then MPR or
ray casting, encoded as PNG."""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from render_service.worker.protocol import OrbitSnapshot, PlanarSnapshot, SnapshotAnswer, SnapshotRequest


def png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img, "RGB").save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


def serve(request: SnapshotRequest, cases: Any, mpr: Any, caster: Any) -> SnapshotAnswer:
    """One snapshot: the case's layers at the level the output needs, then MPR or ray casting."""
    from render_service.model.camera import OrbitCamera
    from render_service.model.limits import MAX_CONTACTS
    from render_service.model.raymodel import Planes, styled_3d
    from render_service.model.scene import shafts

    case = cases.case(request.case_id)
    lo, hi = cases.extent(case)  # from the records: no voxel data needed to frame the view
    centre = (lo + hi) / 2
    width, height = request.width, request.height
    mm_per_pixel = max(float((hi - lo).max()), 1e-3) / max(width, height)
    layers = cases.layers(case, mm_per_pixel, request.ct_preset, request.mr_preset)
    feature = request.feature or "hg_power"
    contacts, field = cases.electrodes(case, MAX_CONTACTS, request.time_s, feature, activity=request.activity)
    layers += [field] if field is not None else []
    cursor = request.cursor if request.cursor is not None else centre
    if request.view != "3d":
        img, plane = mpr.render(layers, request.view, cursor, width, height, request.convention,
                                normal=request.normal, contacts=contacts, slab_mm=request.slab_mm,
                                crosshair=request.crosshair)  # fmt: skip
        return SnapshotAnswer(png(img), PlanarSnapshot(plane, [float(c) for c in cursor]))
    layers = [styled_3d(layer, request.ct_look, request.peel_mm) for layer in layers]
    radius = float(np.linalg.norm(hi - lo)) / 2
    target = (float(centre[0]), float(centre[1]), float(centre[2]))
    camera = OrbitCamera.framing(target, radius, request.azimuth, request.elevation)
    planes = Planes(tuple(float(c) for c in cursor)) if request.planes else None  # type: ignore[arg-type]
    frame = caster.frame(layers, camera, width, height, request.mode, contacts=contacts, shafts=shafts(contacts),
                         crop=request.crop, planes=planes)  # fmt: skip
    return SnapshotAnswer(png(frame.pixels), OrbitSnapshot(list(target), list(frame.eyes), frame.render_ms))
