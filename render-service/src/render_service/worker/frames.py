"""The render worker's side of streaming: one frame of a session, written into the session's shared memory."""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import replace
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from render_service.model import framing
from render_service.model.camera import HeadPoseCamera, OrbitCamera, head_offset, placement_in_world, relative_to
from render_service.model.highlight import highlighted
from render_service.model.limits import MAX_CONTACTS
from render_service.model.raymodel import Planes, Quality, styled_3d
from render_service.model.scene import preset_window, shafts
from render_service.model.yuv import i420_bytes, packable
from render_service.worker.casedata import CaseData
from render_service.worker.protocol import ForgetAnswer, FrameAnswer, FrameRequest
from stereotax_proto.models.cases import Case
from stereotax_proto.models.messages import FrameView, Pose
from stereotax_proto.models.sessions import Controls

HEADSET_NEAREST_MM = 450.0  # a headset's volume starts at least at arm's length (its world is to scale)
CASE_MAX_AGE_S = 5.0  # a session's case record is re-read at most this often (new recordings show up)
CARDBOARD_FOV = (50.0, 40.0, 45.0, 45.0)
IPD_MM = 63.0
BOXES_KEPT = 32  # framing boxes kept, by the layers' looks
MAX_MAPPED_BYTES = 512 * 1024**2  # frame buffers kept mapped, two per session (live sessions re-map when evicted)


class SessionFrames:
    """Renders session frames for the main process: pixels into shared memory, metadata back over the pipe."""

    def __init__(self, cases: CaseData, caster: Any, mpr: Any = None, packer: Any = None) -> None:
        self.cases, self.caster, self.mpr, self.packer = cases, caster, mpr, packer
        self._rgb: np.ndarray | None = None  # the composed frame before the GPU converts it (yuv420p requests)
        self._case: dict[str, tuple[float, Case]] = {}
        self._shm: OrderedDict[str, shared_memory.SharedMemory] = OrderedDict()
        self._boxes: OrderedDict[tuple[Any, ...], Any] = OrderedDict()

    def _case_record(self, case_id: str) -> Case:
        cached = self._case.get(case_id)
        if cached is None or time.monotonic() - cached[0] > CASE_MAX_AGE_S:
            cached = (time.monotonic(), self.cases.case(case_id))
            self._case[case_id] = cached
        return cached[1]

    def _buffer(self, name: str, size: int) -> memoryview:
        if name not in self._shm:
            # The main process owns (and unlinks) the segment; spawned workers share its resource tracker, so
            # nothing is unregistered here.
            self._shm[name] = shared_memory.SharedMemory(name=name)
            while len(self._shm) > 1 and sum(m.size for m in self._shm.values()) > MAX_MAPPED_BYTES:
                self._shm.popitem(last=False)[1].close()  # least recently used mapping of a closed session
        self._shm.move_to_end(name)
        buf = self._shm[name].buf
        if buf is None or len(buf) < size:
            raise ValueError(
                f"shared memory {name} holds {0 if buf is None else len(buf)} bytes, the frame needs {size}"
            )
        return buf

    def forget(self, name: str) -> ForgetAnswer:
        """Unmap a closed session's frame buffer."""
        shm = self._shm.pop(name, None)
        if shm is not None:
            shm.close()
        return ForgetAnswer(shm is not None)

    def _styled_layers(self, case: Case, controls: Controls, mm_per_pixel: float, field: Any) -> list[Any]:
        """The case's layers (and the activity ``field``, last, when there is one) with the session's layer controls
        applied, as the slices draw them."""
        layers = self.cases.layers(case, mm_per_pixel)
        records = self.cases.ordered(case)
        for index, layer in enumerate([*layers, *([field] if field is not None else [])]):
            style = controls.layer(index)
            if style.preset is not None and index < len(records):
                layer.window = preset_window(style.preset, records[index].stats.percentiles)
            if style.window is not None:
                layer.window = (float(style.window[0]), float(style.window[1]))
            layer.visible = True if style.visible is None else style.visible
            layer.opacity = layer.opacity if style.opacity is None else style.opacity
        if not any(layer.visible for layer in layers):
            layers[0].visible, layers[0].opacity = True, 0.0  # everything hidden: draw the electrodes alone
        return layers + ([field] if field is not None and field.visible else [])

    def render(self, request: FrameRequest) -> FrameAnswer:
        """One frame: the session's controls and latest pose in; the frame into shared memory (RGB, or I420 converted
        on the GPU when asked and the size allows), metadata out."""
        begun = time.monotonic()
        answer = self._deliver(request)
        return replace(answer, started_s=begun)

    def _deliver(self, request: FrameRequest) -> FrameAnswer:
        if request.shm not in self._shm:  # a session's first frame: its case as it is now (a registration just done)
            self._case.pop(request.case_id, None)
        width, height = request.width, request.height
        if request.pixel_format != "yuv420p" or self.packer is None or not packable(width, height):
            out = np.ndarray((height, width, 3), np.uint8, buffer=self._buffer(request.shm, width * height * 3))
            return self._compose(request, out)
        if self._rgb is None or self._rgb.shape != (height, width, 3):
            self._rgb = np.empty((height, width, 3), np.uint8)
        i420 = np.ndarray(
            (height * 3 // 2, width), np.uint8, buffer=self._buffer(request.shm, i420_bytes(width, height))
        )
        answer = self._compose(request, self._rgb, i420)
        if answer.pixel_format == "yuv420p":
            return answer
        started = time.perf_counter()  # composed on the CPU (slices): uploaded, converted, read back
        self.packer.pack(self._rgb, out=i420)
        return replace(answer, pixel_format="yuv420p", convert_ms=(time.perf_counter() - started) * 1000.0)

    def _reader(self, i420: np.ndarray, took: list[float]) -> Any:
        """Reads a frame rendered on the GPU as I420 into ``i420`` (shared memory), noting the ms it took."""

        def read(texture: Any) -> np.ndarray:
            started = time.perf_counter()
            out: np.ndarray = self.packer.pack_texture(texture, out=i420)
            took.append((time.perf_counter() - started) * 1000.0)
            return out

        return read

    def _compose(self, request: FrameRequest, out: np.ndarray, i420: np.ndarray | None = None) -> FrameAnswer:
        """The frame's views drawn into ``out`` (height × width × 3); a 3D view alone straight into ``i420`` (then
        the answer says yuv420p) when given."""
        case = self._case_record(request.case_id)
        controls = request.controls
        width, height = request.width, request.height
        lo, hi = self.cases.extent(case)
        centre = (lo + hi) / 2
        # A feature this case's recordings lack leaves the contacts uncoloured rather than failing every frame.
        room = MAX_CONTACTS - (1 if request.highlight else 0)  # a follower's view adds the presenter's cursor
        contacts, field = self.cases.electrodes(case, room, controls.time_s, controls.feature, strict=False)
        layers = self._styled_layers(case, controls, max(float((hi - lo).max()), 1e-3) / max(width, height), field)
        layers_3d = [styled_3d(layer, controls.ct_look, controls.peel_mm) for layer in layers]
        cursor = controls.cursor_mm or list(centre)
        crop = controls.crop_mm
        workstation = request.client == "workstation"
        layout = controls.layout if workstation else None
        w3, h3 = (width // 2, height // 2) if workstation and layout is None else (width, height)
        camera = self._camera(request, self._visible_box(layers_3d) or (lo, hi), w3, h3)
        if layout in ("axial", "coronal", "sagittal"):  # one slice view fills the frame: no ray casting at all
            ms, planar = self._planar(
                out, controls.convention, layers, cursor, contacts, [(layout, 0, 0, width, height)]
            )
            return FrameAnswer(ms, planar, False)
        # The workstation frame is 2×2: 3D top left, axial top right, coronal bottom left, sagittal bottom right,
        # or the 3D view alone (w3 × h3). A 3D view alone, asked as I420, is converted where it was rendered.
        alone = not workstation or layout == "3d"
        converted: list[float] = []
        reader = self._reader(i420, converted) if alone and i420 is not None else None
        frame = self.caster.frame(
            layers_3d, camera, w3, h3, controls.mode,
            quality=Quality(resolution_scale=request.scale),
            contacts=highlighted(contacts, controls.selected, controls.cursor_mm) if request.highlight else contacts,
            shafts=shafts(contacts), crop=(crop[:3], crop[3:]) if crop else None,
            planes=Planes(tuple(cursor)) if controls.planes else None,  # type: ignore[arg-type]
            reader=reader,
        )  # fmt: skip
        names = ["left-eye", "right-eye"] if len(frame.eyes) == 2 else ["3d"]
        views = [FrameView(view=n, x=e.viewport[0], y=0, width=e.viewport[1], height=h3,
                           tan_left_right_bottom_top=[e.tan_left, e.tan_right, e.tan_bottom, e.tan_top],
                           eye_mm=e.position.tolist(), eye_axes=[e.right.tolist(), e.up.tolist(), e.forward.tolist()])
                 for n, e in zip(names, frame.eyes, strict=True)]  # fmt: skip
        ess = bool(frame.extra.get("ess", False))
        if reader is not None:  # the I420 planes are in shared memory already
            return FrameAnswer(frame.render_ms - converted[0], views, ess, "yuv420p", converted[0])
        if alone:
            out[:] = frame.pixels
            return FrameAnswer(frame.render_ms, views, ess)
        out[:] = 0
        out[:h3, :w3] = frame.pixels
        places = [(v, x, y, width - x if x else w3, height - y if y else h3)
                  for v, (x, y) in (("axial", (w3, 0)), ("coronal", (0, h3)), ("sagittal", (w3, h3)))]  # fmt: skip
        ms, planar = self._planar(out, controls.convention, layers, cursor, contacts, places)
        return FrameAnswer(frame.render_ms + ms, views + planar, ess)

    def _visible_box(self, layers: list[Any]) -> Any:
        """framing.visible_box, kept per look of the layers: a few ms of brick tests, otherwise on every frame."""
        key = tuple(framing.look(layer) for layer in layers if layer.kind == "volume")  # the box reads no other
        if key not in self._boxes:
            while len(self._boxes) >= BOXES_KEPT:
                self._boxes.popitem(last=False)
            self._boxes[key] = framing.visible_box(layers)
        self._boxes.move_to_end(key)
        return self._boxes[key]

    @staticmethod
    def _camera(request: FrameRequest, box: tuple[Any, Any], w3: int, h3: int) -> Any:
        """The 3D camera framing ``box`` (what the volumes can show: model.framing), centred on it plus the pan."""
        controls = request.controls
        lo, hi = np.asarray(box[0], dtype=np.float64), np.asarray(box[1], dtype=np.float64)
        pan = np.asarray([*controls.pan_mm, 0.0])[:3]
        target = tuple(float(v) for v in (lo + hi) / 2 + pan)
        if request.client in ("cardboard", "headset"):
            pose = request.pose or Pose(type="pose", seq=0, t_ms=0.0, orientation=[1.0, 0.0, 0.0, 0.0])
            q = relative_to(pose.orientation, controls.recenter)
            distance = controls.distance_scale * framing.cardboard_distance(lo, hi, CARDBOARD_FOV, IPD_MM)
            if request.client == "headset":  # true to scale: never nearer than where eyes converge at ease
                distance = max(distance, HEADSET_NEAREST_MM)
            # A headset's eyes are its own, at their true offsets: with positional tracking the world is to scale.
            views = None if pose.eyes is None else tuple(
                ((e.offset_mm[0], e.offset_mm[1], e.offset_mm[2]), (t[0], t[1], t[2], t[3]))
                for e in pose.eyes for t in [e.tan_left_right_bottom_top]
            )  # fmt: skip
            moved = head_offset(pose.position_mm, controls.recenter) if pose.position_mm else (0.0, 0.0, 0.0)
            p = controls.placement
            placed = None if p is None else placement_in_world(p.rotation, p.offset_mm, controls.recenter)
            return HeadPoseCamera((target[0], target[1], target[2]), q, moved, distance,
                                  ipd_mm=framing.stereo_base(distance, lo, hi, IPD_MM), fov_deg=CARDBOARD_FOV,
                                  seq=pose.seq if request.pose else -1, views=views, placement=placed)  # fmt: skip
        look = OrbitCamera(target, controls.azimuth_deg, controls.elevation_deg)  # type: ignore[arg-type]
        _, right, up, _ = look.basis()
        tan_y = math.tan(math.radians(look.fov_y_deg) / 2)
        distance = framing.fit_distance(lo, hi, right, up, tan_y * w3 / max(h3, 1), tan_y)
        return replace(look, distance_mm=controls.distance_scale * distance)

    def _planar(self, out: np.ndarray, convention: str, layers: list[Any], cursor: list[float], contacts: list[Any],
                places: list[tuple[str, int, int, int, int]]) -> tuple[float, list[FrameView]]:  # fmt: skip
        """Slice views drawn into their places (view, x, y, width, height) of the frame: ms taken, and the views."""
        started = time.perf_counter()
        views = []
        for view, x, y, pw, ph in places:
            img, plane = self.mpr.render(layers, view, cursor, pw, ph, convention, contacts=contacts, crosshair=True)
            out[y : y + ph, x : x + pw] = img
            # Where each pixel lies, so a click sets the cursor and hovering finds a contact in the client.
            views.append(FrameView(view=view, x=x, y=y, width=pw, height=ph, edge_labels=plane.labels,
                                   mm_per_pixel=plane.mm_per_pixel, top_left_mm=plane.origin.tolist(),
                                   right_mm=plane.dx.tolist(), up_mm=plane.dy.tolist()))  # fmt: skip
        return (time.perf_counter() - started) * 1000.0, views
