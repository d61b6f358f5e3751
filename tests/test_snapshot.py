"""The render service's snapshot endpoint against a real case service, Redis and render worker process."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import numpy as np
from PIL import Image
from stack import ADMIN, add_shaft, marker_case

from render_service.api.routers.ops import Health


def snapshot(render_url: str, case_id: str, token: str = ADMIN, **params: object) -> httpx.Response:
    return httpx.get(
        f"{render_url}/api/v1/cases/{case_id}/snapshot.png",
        params=params,
        headers={"Authorization": f"Bearer {token}"},
        timeout=120,
    )


def test_healthz_names_the_renderer(services: tuple[str, str]) -> None:
    body = httpx.get(f"{services[1]}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()
    health = Health.model_validate(body)  # closed models: a field nobody declared fails here
    assert health.status == "ok"
    assert health.renderer is not None and health.renderer.renderer
    assert health.renderer.gl_version.startswith("4.")
    assert health.workers and all(w.alive and w.sessions is not None for w in health.workers)
    assert all(w.sessions is None for w in health.snapshot_workers), "snapshot workers hold no sessions"
    assert body["renderer"] == health.renderer.model_dump(), "the wire names the renderer's fields"


def test_snapshot_planes_put_the_patient_where_conventions_say(services: tuple[str, str], tmp_path: Path) -> None:
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    for view, convention, expect, labels in [
        ("axial", "radiological", ("right", "top"), "right=L,left=R,top=A,bottom=P"),
        ("axial", "neurological", ("left", "top"), "right=R,left=L,top=A,bottom=P"),
        ("coronal", "radiological", ("right", "top"), "right=L,left=R,top=S,bottom=I"),
        ("sagittal", "radiological", ("left", "top"), "right=P,left=A,top=S,bottom=I"),
    ]:  # fmt: skip
        r = snapshot(render_url, case_id, view=view, convention=convention, x=-20, y=20, z=20, width=64, height=64)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "image/png"
        assert r.headers["x-stereotax-edge-labels"] == labels
        img = np.asarray(Image.open(io.BytesIO(r.content)))
        assert img.shape == (64, 64, 3)
        rows, cols = np.nonzero(img[..., 0] > 128)
        assert rows.size, f"{view}: marker not drawn"
        where = ("right" if cols.mean() > 32 else "left", "top" if rows.mean() < 32 else "bottom")
        assert where == expect, f"{view}/{convention}: marker at {where}"


def test_snapshot_3d_shows_the_patient_face_to_face(services: tuple[str, str], tmp_path: Path) -> None:
    """From the front (azimuth 0) the patient's left is on the screen's right; from their left side (90) anterior is
    on the screen's left, as in a sagittal view; from behind (180) their left is on the left."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    for azimuth, expect in ((0, "right"), (90, "left"), (180, "left")):
        r = snapshot(render_url, case_id, view="3d", azimuth=azimuth, width=64, height=64, mode="mip")
        assert r.status_code == 200, r.text
        img = np.asarray(Image.open(io.BytesIO(r.content)))
        rows, cols = np.nonzero(img[..., 0] > 128)
        assert rows.size, f"azimuth {azimuth}: marker not drawn"
        assert ("right" if cols.mean() > 32 else "left") == expect, f"azimuth {azimuth}"
        assert rows.mean() < 32, "the marker is superior: upper half"


def test_snapshot_access_and_errors(services: tuple[str, str], tmp_path: Path) -> None:
    case_url, render_url = services
    case_a, case_b = marker_case(case_url, tmp_path), marker_case(case_url, tmp_path)
    auth = {"Authorization": f"Bearer {ADMIN}"}
    viewer = httpx.post(
        f"{case_url}/api/v1/tokens", json={"name": "v", "role": "viewer", "cases": [case_a]}, headers=auth
    ).json()["token"]
    assert snapshot(render_url, case_a, viewer, width=32, height=32).status_code == 200
    r = snapshot(render_url, case_b, viewer, width=32, height=32)
    assert (r.status_code, r.json()["detail"]["code"]) == (404, "case_not_found")
    r = httpx.get(f"{render_url}/api/v1/cases/{case_a}/snapshot.png")
    assert r.status_code == 401
    assert snapshot(render_url, case_a, view="3d", elevation=100).status_code == 422
    assert snapshot(render_url, case_a, view="oblique").json()["detail"]["code"] == "bad_normal"
    assert snapshot(render_url, case_a, view="oblique", normal="0,0,0").json()["detail"]["code"] == "bad_normal"
    assert snapshot(render_url, case_a, view="axial", normal="0,1,0").json()["detail"]["code"] == "bad_normal"
    assert snapshot(render_url, case_a, ct_preset="ct-lung").status_code == 422
    assert snapshot(render_url, case_a, t=-1).status_code == 422
    assert snapshot(render_url, case_a, x=1).json()["detail"]["code"] == "bad_cursor"
    assert snapshot(render_url, case_a, view="3d", crop="1,2,3").json()["detail"]["code"] == "bad_crop"
    full = np.asarray(
        Image.open(io.BytesIO(snapshot(render_url, case_a, view="3d", mode="mip", width=64, height=64).content))
    )
    cut = np.asarray(
        Image.open(
            io.BytesIO(
                snapshot(
                    render_url, case_a, view="3d", mode="mip", width=64, height=64, crop="0,-50,-50,50,50,50"
                ).content
            )
        )
    )
    assert full[..., 0].max() > 128, "the marker (patient left, x < 0) shows uncropped"
    assert cut[..., 0].max() < 20, "cropping to x >= 0 removes it"
    assert snapshot(render_url, "nope", width=32, height=32).status_code == 422, "not an id"
    assert snapshot(render_url, "0123456789abcdef", width=32, height=32).status_code == 404


def image(r: httpx.Response) -> np.ndarray:
    assert r.status_code == 200, r.text
    return np.asarray(Image.open(io.BytesIO(r.content))).astype(int)


def test_snapshot_3d_draws_placed_contacts(services: tuple[str, str], tmp_path: Path) -> None:
    """The case's placed sEEG contacts appear as cyan spheres in the 3D view (in front of the dim volume), joined
    by a grey shaft (seen where the contacts are drawn at their true size)."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    add_shaft(case_url, case_id, tmp_path, size=4 * np.pi)  # 1 mm radius: 1.5 mm of shaft between contacts
    img = image(snapshot(render_url, case_id, view="3d", azimuth=0, width=256, height=256))
    cyan = (img[..., 1] > 120) & (img[..., 2] > 120) & (img[..., 0] < img[..., 2] - 60)
    assert cyan.sum() >= 8, "contacts not drawn"
    cols = np.nonzero(cyan)[1]
    assert cols.mean() > 128, "the contacts lie on the patient's left: the screen's right seen from the front"
    # Side on, the shaft runs across the view; at 256 px the contacts' minimum on-screen size (4 px, 2 mm here)
    # covers the 1.5 mm between them, at 768 px they are drawn at their true 1 mm and the shaft shows.
    side = image(snapshot(render_url, case_id, view="3d", azimuth=90, width=768, height=768))
    grey = (np.abs(side[..., 0] - side[..., 2]) < 25) & (side[..., 0] > 90)
    assert grey.sum() >= 6, "no shaft between the contacts"


def test_snapshot_contacts_follow_the_feature_at_the_time_cursor(services: tuple[str, str], tmp_path: Path) -> None:
    """At 7.8 s the four contacts with the high-gamma burst turn yellow (top of viridis); at 2 s none is. The
    axial plane through the shaft shows the contacts as circles in the same colours."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    add_shaft(case_url, case_id, tmp_path, burst=True)

    def yellow(img: np.ndarray) -> np.ndarray:
        return (img[..., 0] > 170) & (img[..., 1] > 170) & (img[..., 2] < 110)

    rest = image(snapshot(render_url, case_id, view="3d", azimuth=90, width=128, height=128, t=2.0))
    ictal = image(snapshot(render_url, case_id, view="3d", azimuth=90, width=128, height=128, t=7.8))
    assert yellow(rest).sum() == 0
    assert yellow(ictal).sum() >= 8, "burst contacts not coloured by their feature value"
    axial = image(snapshot(render_url, case_id, view="axial", x=-25, y=0, z=0, width=96, height=96, t=7.8))
    assert yellow(axial).sum() >= 8, "contacts within the slab not drawn on the plane"
    off = image(snapshot(render_url, case_id, view="axial", x=-25, y=0, z=10, width=96, height=96, t=7.8))
    assert yellow(off).sum() == 0, "contacts 10 mm from the plane drawn"
    r = snapshot(render_url, case_id, view="3d", width=32, height=32, t=1.0, feature="nope")
    assert r.status_code == 422


def test_snapshot_oblique_planes_presets_and_crosshair(services: tuple[str, str], tmp_path: Path) -> None:
    """An oblique plane equal to the coronal one gives the coronal image; the 3D view can show the cursor's
    planes; a crosshair adds yellow lines; presets change the window."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    cursor = {"x": -20, "y": 20, "z": 20, "width": 64, "height": 64}
    coronal = image(snapshot(render_url, case_id, view="coronal", **cursor))
    oblique = snapshot(render_url, case_id, view="oblique", normal="0,1,0", **cursor)
    assert np.array_equal(image(oblique), coronal)
    assert oblique.headers["x-stereotax-edge-labels"] == "right=L,left=R,top=S,bottom=I"
    tilted = snapshot(render_url, case_id, view="oblique", normal="0,1,0.5", **cursor)
    assert tilted.status_code == 200 and "top=S" in tilted.headers["x-stereotax-edge-labels"]
    cross = image(snapshot(render_url, case_id, view="coronal", crosshair=True, **cursor))
    changed = np.abs(cross - coronal).max(axis=2) > 10
    assert 40 <= changed.sum() <= 130, f"{changed.sum()} crosshair pixels"
    plain = image(snapshot(render_url, case_id, view="3d", mode="composite", width=64, height=64))
    with_planes = image(snapshot(render_url, case_id, view="3d", mode="composite", planes=True, x=-20, y=20, z=20,
                                 width=64, height=64))  # fmt: skip
    assert np.abs(with_planes - plain).max() > 60, "planes not drawn in 3D"
    auto = image(snapshot(render_url, case_id, view="coronal", mr_preset="mr-auto", **cursor))
    assert auto.shape == coronal.shape


def test_snapshot_size_limits(services: tuple[str, str], tmp_path: Path) -> None:
    """Planar snapshots up to 4096² pixels; 3D ones, costlier per pixel, up to 1024² (both settings)."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    r = snapshot(render_url, case_id, view="3d", width=2048, height=2048)
    assert r.status_code == 400 and r.json()["detail"]["code"] == "snapshot_too_large", r.text
    assert "STEREOTAX_MAX_3D_PIXELS" in r.json()["detail"]["message"]
    r = snapshot(render_url, case_id, view="axial", width=5000, height=4096)
    assert r.status_code == 422, r.text  # beyond the route's own bound (4096 a side)
