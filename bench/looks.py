"""The 3D looks compared on the demo case at seizure onset (LH1–LH4 at z 5, the rest at 0.5), seen from the patient's
left: rows with the skin peel at 0 (the old look), 12 mm (the default) and 20 mm; columns: CT by its window (the old
look), CT as translucent bone and opaque metal (the default), and that with the iEEG activity layer. Written to bench/results/looks-demo-onset.png (480 × 480 per image, llvmpipe or a GPU).

    .venv/bin/python bench/looks.py"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from activity import onset, peeled  # noqa: E402

from render_service.gpu.context import create_context  # noqa: E402
from render_service.gpu.raycast import RayCaster  # noqa: E402
from render_service.model import activity  # noqa: E402
from render_service.model.camera import OrbitCamera  # noqa: E402

PEELS = (0.0, 12.0, 20.0)
SIZE = 480


def main() -> None:
    sc, values, coloured, grid = onset()
    old = onset("window")[0].layers
    field = activity.layer(grid, values, "onset")
    ctx, _ = create_context()
    rc = RayCaster(ctx)
    camera = OrbitCamera.framing(sc.target, sc.radius_mm, 90.0, 10.0, 0.8)
    rows = []
    for peel in PEELS:
        images = []
        for layers in (old, sc.layers, [*sc.layers, field]):
            peeled(layers, peel)
            images.append(rc.frame(layers, camera, SIZE, SIZE, contacts=coloured, shafts=sc.shafts).pixels)
        rows.append(np.hstack(images))
    out = ROOT / "bench" / "results" / "looks-demo-onset.png"
    Image.fromarray(np.vstack(rows)).save(out)
    print(f"written {out}")


if __name__ == "__main__":
    main()
