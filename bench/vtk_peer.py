"""Two VTK peers of the ray caster, for benchmarks that compare speed at equal error (bench/render.py).

``render_vtk`` renders one ``Layer`` as our composite mode does (tf3d_table, opacity per millimetre with the
same correction, front-to-back over black, no shading, no gamma) with ``vtkGPUVolumeRayCastMapper`` ("gpu",
OpenGL) or ``vtkFixedPointVolumeRayCastMapper`` ("cpu", multi-threaded), offscreen.

Headless: importing this module sets VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow and drops DISPLAY, unless the
variable is already set (an empty value breaks window creation, so it counts as unset). It shares the process
with moderngl's EGL context: that context is current again after each call. Self-check against the reference:

    .venv/bin/python bench/vtk_peer.py
"""

from __future__ import annotations

import os

if not os.environ.get("VTK_DEFAULT_OPENGL_WINDOW"):
    os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
    os.environ.pop("DISPLAY", None)

import contextlib
import ctypes
import dataclasses
import itertools
import math
import re
import time
from collections.abc import Iterator, Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt
import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401 - registers the GPU mapper behind the generic class
from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkUnsignedCharArray, vtkVersion
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
from vtkmodules.vtkCommonMath import vtkMatrix4x4
from vtkmodules.vtkRenderingCore import (
    vtkColorTransferFunction,
    vtkRenderer,
    vtkRenderWindow,
    vtkVolume,
    vtkVolumeProperty,
)
from vtkmodules.vtkRenderingOpenGL2 import vtkEGLRenderWindow
from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper, vtkGPUVolumeRayCastMapper

from render_service.model.camera import OrbitCamera
from render_service.model.raymodel import REFERENCE_MM, tf3d_table
from render_service.model.scene import Layer

Mapper = Literal["gpu", "cpu"]
VolumeMapper = vtkGPUVolumeRayCastMapper | vtkFixedPointVolumeRayCastMapper
CPU_IMAGE: Literal["raycast", "screen"] = "raycast"  # what render_vtk returns for "cpu" (see _raycast_image)
_HOLD: list[vtkRenderWindow] = []  # one EGL window for the whole process (see _window)


def vtk_version() -> str:
    return str(vtkVersion.GetVTKVersion())


def _image(layer: Layer) -> tuple[vtkImageData, vtkMatrix4x4]:
    """The voxels in their stored dtype (x fastest), padded by one edge voxel, and the rigid voxel → world matrix.

    The fixed-point mapper ignores vtkImageData's direction matrix and neither mapper draws a mirrored grid, so a
    left-handed grid is flipped along x (no world position changes) and rotation and origin go into the volume's
    user matrix. VTK's volume ends at the outer voxel centres, ours half a voxel beyond (edge values): hence the
    padding, cropped back to the grid's faces (_faces)."""
    data = np.asarray(layer.data)
    if data.dtype.kind == "f":  # NaN is no sample to the reference: map it below the window (zero opacity)
        data = np.where(np.isnan(data), (layer.window[0] - layer.window[1] - layer.inter) / layer.slope, data)
        data = data.astype(np.float32)
    elif data.dtype == np.bool_:
        data = data.astype(np.uint8)
    affine = np.asarray(layer.affine, dtype=np.float64)
    if np.linalg.det(affine[:3, :3]) < 0:
        data = data[::-1]
        flip = np.eye(4)
        flip[0, 0], flip[0, 3] = -1.0, data.shape[0] - 1
        affine = affine @ flip
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    padded = np.pad(data.T, 1, mode="edge")  # (z, y, x) in C order: x varies fastest
    image = vtkImageData()
    image.SetDimensions(*padded.shape[::-1])
    image.SetSpacing(*spacing)
    image.SetOrigin(*-spacing)
    scalars = numpy_to_vtk(padded.ravel(), deep=False)  # keeps a reference to the padded copy
    scalars.SetName("values")
    image.GetPointData().SetScalars(scalars)
    rigid = affine.copy()
    rigid[:3, :3] /= spacing
    matrix = vtkMatrix4x4()
    matrix.DeepCopy(rigid.ravel().tolist())
    return image, matrix


def _faces(mapper: VolumeMapper, image: vtkImageData) -> list[float]:
    """Cropping planes (data coordinates) on the faces of the unpadded grid, half a voxel inside the padding.

    The GPU mapper takes cropping planes to texture space without its half-texel (cell to point) shift: a plane p
    cuts at (p - o)·n/(n - 1) - s/2 from the origin o (n points, spacing s), so its planes are pre-distorted."""
    n, spacing = np.asarray(image.GetDimensions(), dtype=np.float64), np.asarray(image.GetSpacing())
    lo, hi = np.full(3, 0.5), n - 1.5  # in padded voxel indices
    if isinstance(mapper, vtkGPUVolumeRayCastMapper):
        lo, hi = (lo + 0.5) * (n - 1) / n, (hi + 0.5) * (n - 1) / n
    return [float(v) for pair in zip((lo - 1) * spacing, (hi - 1) * spacing, strict=True) for v in pair]


def _property(layer: Layer) -> vtkVolumeProperty:
    """Colour and opacity at the 256 window values of tf3d_table (in stored units), clamped, opacity per 1 mm."""
    centre, width = layer.window
    raw = (centre - width / 2 + width * np.linspace(0.0, 1.0, 256) - layer.inter) / layer.slope
    colour, opacity = vtkColorTransferFunction(), vtkPiecewiseFunction()
    colour.ClampingOn()
    opacity.ClampingOn()
    for x, (r, g, b, a) in zip(raw, tf3d_table(layer), strict=True):
        colour.AddRGBPoint(float(x), float(r), float(g), float(b))
        opacity.AddPoint(float(x), float(np.clip(a * layer.opacity, 0.0, 0.999999)))
    prop = vtkVolumeProperty()
    prop.SetColor(colour)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(REFERENCE_MM)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOff()
    return prop


def _mapper(kind: Mapper, sample_mm: float) -> VolumeMapper:
    """A composite mapper sampling every ``sample_mm`` along the ray, one ray per pixel, nothing adaptive."""
    mapper: VolumeMapper
    if kind == "gpu":
        mapper = vtkGPUVolumeRayCastMapper()
        mapper.UseJitteringOn()  # as our shader: a per-pixel start offset
    elif kind == "cpu":
        mapper = vtkFixedPointVolumeRayCastMapper()
        mapper.SetInteractiveSampleDistance(sample_mm)
    else:
        raise ValueError(f"unknown mapper {kind!r} (gpu, cpu)")
    mapper.SetBlendModeToComposite()
    mapper.LockSampleDistanceToInputSpacingOff()
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(sample_mm)
    mapper.SetImageSampleDistance(1.0)
    mapper.SetMinimumImageSampleDistance(1.0)
    mapper.SetMaximumImageSampleDistance(1.0)
    return mapper


def _aim(renderer: vtkRenderer, camera: OrbitCamera, height: int, border: int, layer: Layer) -> None:
    """The VTK camera at our eye, target, up and vertical field of view, widened by ``border`` pixels all round
    (same rays inside); near and far just outside the grid's corners (an eye inside: near at 1e-4 of far, as the
    fixed-point mapper's float32 ray set-up drops samples at larger ratios)."""
    eye, _, up, forward = camera.basis()
    cam = renderer.GetActiveCamera()
    cam.SetPosition(*eye)
    cam.SetFocalPoint(*camera.target)
    cam.SetViewUp(*up)
    tan_half = math.tan(math.radians(camera.fov_y_deg) / 2) * (height + 2 * border) / height
    cam.SetViewAngle(math.degrees(2 * math.atan(tan_half)))
    depth = (layer.corners() - eye) @ forward
    far = float(depth.max()) + 1.0
    cam.SetClippingRange(max(float(depth.min()) - 1.0, 1e-4 * far), far)


def _read(window: vtkRenderWindow, buffer: vtkUnsignedCharArray) -> npt.NDArray[np.uint8]:
    """The back buffer as RGB uint8 (height, width, 3), row 0 at the top."""
    width, height = window.GetSize()
    window.GetPixelData(0, 0, width - 1, height - 1, 0, buffer, 0)
    pixels: npt.NDArray[np.uint8] = vtk_to_numpy(buffer).reshape(height, width, 3)[::-1].copy()
    return pixels


def _raycast_image(mapper: vtkFixedPointVolumeRayCastMapper, window: vtkRenderWindow) -> npt.NDArray[np.uint8] | None:
    """The fixed-point mapper's own image (15-bit premultiplied RGBA over black) as RGB uint8, row 0 at the top.

    On screen it is a linearly filtered texture with its texel centres stretched to the pixel edges: scaled by
    N/(N - 1) about its centre and blurred (5-12 dB lower PSNR on the self-check)."""
    width, height = window.GetSize()
    image = mapper.GetRayCastImage()
    found = re.fullmatch(r"_([0-9a-fA-F]+)_p_void", str(image.GetImage()))
    if found is None or tuple(image.GetImageViewportSize()) != (width, height):
        return None
    (mem_x, mem_y), (use_x, use_y) = image.GetImageMemorySize(), image.GetImageInUseSize()
    org_x, org_y = image.GetImageOrigin()
    raw = (ctypes.c_uint16 * (4 * mem_x * mem_y)).from_address(int(found[1], 16))
    rgb = np.ctypeslib.as_array(raw).reshape(mem_y, mem_x, 4)[:use_y, :use_x, :3]
    out = np.zeros((height, width, 3), np.uint8)
    out[org_y : org_y + use_y, org_x : org_x + use_x] = np.rint(np.minimum(rgb, 32767) * (255.0 / 32767.0))
    flipped: npt.NDArray[np.uint8] = out[::-1].copy()
    return flipped


def _window() -> vtkRenderWindow:
    """A new render window. VTK terminates the EGL display (moderngl's too: the same handle) when its last EGL
    window goes, and vtkRenderWindow() probes with a window of its own first: so one is held for the process."""
    if os.environ.get("VTK_DEFAULT_OPENGL_WINDOW") != "vtkEGLRenderWindow":
        return vtkRenderWindow()
    if not _HOLD:
        _HOLD.append(vtkEGLRenderWindow())
        _HOLD[0].SetOffScreenRendering(1)
        _HOLD[0].SetSize(1, 1)
        _HOLD[0].Initialize()
    return vtkEGLRenderWindow()


@contextlib.contextmanager
def _keep_current_context() -> Iterator[None]:
    """Makes the EGL context that was current (e.g. moderngl's) current again: VTK leaves its own, or none."""
    if os.environ.get("VTK_DEFAULT_OPENGL_WINDOW") != "vtkEGLRenderWindow":
        yield
        return
    egl = ctypes.CDLL("libEGL.so.1")
    for name in ("eglGetCurrentDisplay", "eglGetCurrentContext", "eglGetCurrentSurface"):
        getattr(egl, name).restype = ctypes.c_void_p
    egl.eglGetCurrentSurface.argtypes = [ctypes.c_int]
    egl.eglMakeCurrent.argtypes = [ctypes.c_void_p] * 4
    current = (egl.eglGetCurrentDisplay(), egl.eglGetCurrentSurface(0x3059), egl.eglGetCurrentSurface(0x305A),
               egl.eglGetCurrentContext())  # display, draw and read surfaces, context  # fmt: skip
    try:
        yield
    finally:
        if current[3]:
            egl.eglMakeCurrent(*current)


def render_vtk(layer: Layer, camera: OrbitCamera, width: int, height: int, sample_mm: float,
               mapper: Mapper, azimuths: Sequence[float] = (), warmup: int = 2
               ) -> tuple[npt.NDArray[np.uint8], list[float]]:  # fmt: skip
    """Returns (RGB uint8 image (height, width, 3), row 0 at the top, rendered with `camera` as given) and a list
    of per-frame milliseconds for frames rendered at camera.azimuth_deg + each value of `azimuths` (turning frames,
    so nothing is cached; each timed frame is Render() + pixel read-back, after `warmup` untimed frames).

    The warm-up frames (at least one) use ``camera`` and give the image: for "cpu" the mapper's own ray-cast
    image unless CPU_IMAGE is "screen" (see _raycast_image). Timed frames always read the screen."""
    with _keep_current_context():  # after _render returns: the VTK objects' destructors change contexts too
        return _render(layer, camera, width, height, sample_mm, mapper, azimuths, warmup)


def _render(layer: Layer, camera: OrbitCamera, width: int, height: int, sample_mm: float, mapper: Mapper,
            azimuths: Sequence[float], warmup: int) -> tuple[npt.NDArray[np.uint8], list[float]]:  # fmt: skip
    """render_vtk, with every VTK object local."""
    volume, volume_mapper = vtkVolume(), _mapper(mapper, sample_mm)
    image, matrix = _image(layer)
    volume_mapper.SetInputData(image)
    volume_mapper.SetCropping(True)
    volume_mapper.SetCroppingRegionPlanes(*_faces(volume_mapper, image))
    volume_mapper.SetCroppingRegionFlagsToSubVolume()
    volume.SetMapper(volume_mapper)
    volume.SetUserMatrix(matrix)
    volume.SetProperty(_property(layer))
    renderer = vtkRenderer()
    renderer.SetBackground(0.0, 0.0, 0.0)
    renderer.AddVolume(volume)
    window = _window()
    window.SetOffScreenRendering(1)
    window.SetMultiSamples(0)
    border = 1 if mapper == "cpu" else 0  # it drops the last column (row) of a volume cut by the frame's edge
    window.SetSize(width + 2 * border, height + 2 * border)
    window.AddRenderer(renderer)
    buffer = vtkUnsignedCharArray()
    try:
        _aim(renderer, camera, height, border, layer)
        for _ in range(max(warmup, 1)):
            window.Render()
            picture = _read(window, buffer)
        if isinstance(volume_mapper, vtkFixedPointVolumeRayCastMapper) and CPU_IMAGE == "raycast":
            own = _raycast_image(volume_mapper, window)
            picture = picture if own is None else own
        times: list[float] = []
        for azimuth in azimuths:
            _aim(renderer, dataclasses.replace(camera, azimuth_deg=camera.azimuth_deg + azimuth), height, border, layer)
            start = time.perf_counter()
            window.Render()
            _read(window, buffer)
            times.append((time.perf_counter() - start) * 1e3)
    finally:
        window.Finalize()
    return picture[border : border + height, border : border + width].copy(), times


def _phantom(spacing: Sequence[float], shape: tuple[int, int, int], rotation: npt.NDArray[np.float64] | None = None,
             two: bool = True, radius: float = 24.0) -> Layer:  # fmt: skip
    """On a grid centred on the origin: two soft spheres of different size and brightness off the centre (a
    flipped axis shows), or the soft sphere of render-service/tests/test_raycast.py."""
    affine = np.eye(4)
    affine[:3, :3] = (np.eye(3) if rotation is None else rotation) @ np.diag(spacing)
    affine[:3, 3] = -affine[:3, :3] @ ((np.asarray(shape) - 1) / 2)
    world = (affine[:3, :3] @ np.indices(shape).reshape(3, -1)).T + affine[:3, 3]
    if two:
        big = np.clip((16 - np.linalg.norm(world - (-8, -6, -4), axis=1)) * 100, 0, 1000)
        data = np.maximum(big, np.clip((7 - np.linalg.norm(world - (15, 12, 10), axis=1)) * 150, 0, 700))
    else:
        data = np.clip((radius - np.linalg.norm(world, axis=1)) * 100, 0, 1000)
    return Layer(np.asfortranarray(data.reshape(shape).astype("int16")), affine, window=(500, 1000), tf_opacity=0.3)


def _self_check() -> None:
    """PSNR of both mappers against the reference renderer, then frame times on a 256³ volume."""
    global CPU_IMAGE  # the self-check shows both CPU images
    from render_service.testing import reference

    rot = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    rot[:, 0] *= np.sign(np.linalg.det(rot))
    cam, cube, aniso = OrbitCamera((0.0, 0.0, 0.0), 30, 20, 150), (64, 64, 64), (92, 72, 40)
    fog = _phantom((0.7, 0.9, 1.6), aniso, rot)
    fog.data = np.asfortranarray(np.maximum(fog.data, 150))  # visible up to the grid's faces
    blob = _phantom((1, 1, 1), (40, 40, 40), two=False, radius=30.0)
    blob.tf_opacity = 0.05
    cases = {
        "sphere front": (_phantom((1, 1, 1), cube, two=False), OrbitCamera((0.0, 0.0, 0.0), distance_mm=150)),
        "sphere az30 el20": (_phantom((1, 1, 1), cube, two=False), cam),
        "two anisotropic": (_phantom((0.7, 0.9, 1.6), aniso), cam),
        "two oblique": (_phantom((0.7, 0.9, 1.6), aniso, rot), cam),
        "two left-handed": (_phantom((1, 1, 1), cube, np.diag([-1.0, 1.0, 1.0])), cam),
        "two off-centre": (_phantom((1, 1, 1), cube), OrbitCamera((3.0, 2.0, 1.0), -70, -25, 140)),
        "fog to the faces": (fog, cam),
        "eye inside": (blob, OrbitCamera((0.0, 0.0, 0.0), 10, 5, distance_mm=5, fov_y_deg=60)),
        "cut by frame edge": (blob, OrbitCamera((25.0, 0.0, 10.0), -20, 10, distance_mm=80)),
    }  # fmt: skip
    print(f"VTK {vtk_version()}, 128×128, sample 0.5 mm: PSNR dB / max error (of 255) against the reference")
    print(f"  {'':18s} {'gpu':>14s} {'cpu ray-cast':>14s} {'cpu screen':>14s}")
    for name, (layer, view) in cases.items():
        ref, line = reference.render([layer], view, 128, 128), f"  {name:18s}"
        for kind, CPU_IMAGE in (("gpu", "raycast"), ("cpu", "raycast"), ("cpu", "screen")):  # noqa: B007
            value, max_err = reference.psnr(render_vtk(layer, view, 128, 128, 0.5, kind)[0], ref)  # type: ignore[arg-type]
            line += f" {value:6.1f} / {max_err:5.1f}"
        print(line, flush=True)
    CPU_IMAGE = "raycast"
    big = _phantom((1, 1, 1), (256, 256, 256), two=False, radius=100.0)
    noise = np.random.default_rng(0).normal(0, 60, big.data.shape)
    big.data = np.asfortranarray(np.where(big.data > 0, np.clip(big.data + noise, 1, 1000), 0).astype("int16"))
    print("256³ noisy sphere (empty outside), sample 1 mm: median ms of 8 turning frames (Render + read-back)")
    for (width, height), kind in itertools.product(((640, 360), (1280, 720)), ("gpu", "cpu")):
        view = OrbitCamera((0.0, 0.0, 0.0), 30, 20, 600)
        ms = render_vtk(big, view, width, height, 1.0, kind, azimuths=range(5, 45, 5))[1]  # type: ignore[arg-type]
        print(f"  {width}×{height} {kind}: {np.median(ms):7.1f} ms ({', '.join(f'{t:.0f}' for t in ms)})", flush=True)


if __name__ == "__main__":
    _self_check()
