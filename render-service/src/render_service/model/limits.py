"""The one source of the renderer's limits and shader constants (GL-free: the scene model and the reference renderer
read them too). ``gpu/shaders.py`` writes SHADER_DEFINES as ``#define`` lines into every program it builds, so the
GLSL sources name these constants and never spell their numbers."""

from __future__ import annotations

from stereotax_proto.bricks import BRICK  # empty-space skipping: voxels per brick edge (shared with the case service)

MAX_LAYERS = 4  # volume layers drawn together (sampler and uniform arrays in layers.glsl)
MAX_CONTACTS = 256  # contacts drawn, in 3D and in each planar view; the ray caster takes as many shaft segments
MAX_CHUNKS = 64  # ray caster: electrode chunks, each with a bounding sphere
CHUNK = 16  # ray caster: contacts (and cylinders) per chunk
TABLE_SIZE = 256  # entries of every colormap and transfer-function table
SURFACE_G = 0.75  # isosurfaces take their colour from at least this windowed value of the colormap
BISECTION_STEPS = 12  # isosurface refinement: a crossing is found to 1 / 2**12 of a step
MAX_SAMPLES = 1_000_000  # ray caster: a bound on the samples of one ray (far above any grid's diagonal)
# Contacts on screen, in 3D and on slices: never smaller than MIN_CONTACT_PX in radius (their true size when
# larger), with a dark outline OUTLINE_PX wide, both at DENSITY_ROWS rows and scaled with the view's rows above.
MIN_CONTACT_PX = 4.0
OUTLINE_PX = 1.0
MIN_SHAFT_PX = 1.0  # shafts' radius on screen, at least
DENSITY_ROWS = 720
OUTLINE_SHADE = 0.08  # the outline's colour: the contact's colour times this

SHADER_DEFINES: dict[str, int | float] = {
    "MAX_LAYERS": MAX_LAYERS,
    "MAX_CONTACTS": MAX_CONTACTS,
    "MAX_CHUNKS": MAX_CHUNKS,
    "CHUNK": CHUNK,
    "BRICK": BRICK,
    "TABLE_SIZE": TABLE_SIZE,
    "SURFACE_G": SURFACE_G,
    "BISECTION_STEPS": BISECTION_STEPS,
    "MAX_SAMPLES": MAX_SAMPLES,
    "OUTLINE_PX": OUTLINE_PX,
    "OUTLINE_SHADE": OUTLINE_SHADE,
}


def glsl_literal(value: int | float) -> str:
    """A GLSL literal of the same type: ints as ints, floats always with a point or an exponent."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"a shader constant must be an int or a float, not {value!r}")
    if isinstance(value, int):
        return str(value)
    text = repr(float(value))
    return text if any(c in text for c in ".e") else f"{text}.0"
