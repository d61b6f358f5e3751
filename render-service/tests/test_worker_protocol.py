"""The typed worker protocol without GL: what crosses the pipe pickles intact, and every failure becomes one
WorkerFailure whose status the web layer answers with."""

from __future__ import annotations

import pickle
from typing import Any

import numpy as np
import pytest

from render_service.model.scene import PlaneFrame
from render_service.stream.playclock import PlayClock
from render_service.worker import process
from render_service.worker.protocol import (
    ForgetAnswer,
    ForgetRequest,
    FrameRequest,
    PlanarSnapshot,
    Ready,
    SnapshotAnswer,
    SnapshotRequest,
    WorkerError,
    WorkerFailure,
)
from stereotax_proto.errors import NotFound
from stereotax_proto.models.messages import Pose
from stereotax_proto.models.render import RendererInfo
from stereotax_proto.models.sessions import Controls, LayerStyle


class FakeFrames:
    def __init__(self, fail: Exception | None = None) -> None:
        self.fail = fail

    def forget(self, name: str) -> ForgetAnswer:
        if self.fail is not None:
            raise self.fail
        return ForgetAnswer(name == "known")

    def render(self, request: FrameRequest) -> Any:
        raise RuntimeError("no GL here")


def test_requests_cross_the_pipe_intact() -> None:
    controls = Controls(layers={"0": LayerStyle(preset="ct-bone")}, cursor_mm=[1.0, 2.0, 3.0])
    pose = Pose(type="pose", seq=4, t_ms=1.0, orientation=[1.0, 0.0, 0.0, 0.0])
    for request in (FrameRequest("c1", "cardboard", 64, 32, controls, pose, "shm"), ForgetRequest("shm"),
                    SnapshotRequest("c1", "3d", 64, 64, crop=([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]))):  # fmt: skip
        assert pickle.loads(pickle.dumps(request)) == request


def test_answers_cross_the_pipe_typed() -> None:
    ready = Ready(RendererInfo(device_index=0, renderer="llvmpipe", vendor="Mesa", gl_version="4.5", software=True))
    assert pickle.loads(pickle.dumps(ready)) == ready
    plane = PlaneFrame("axial", "radiological", 4, 4, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 1.0,
                       {"left": "R", "right": "L"})  # fmt: skip
    answer = pickle.loads(pickle.dumps(SnapshotAnswer(b"png", PlanarSnapshot(plane, [1.0, 2.0, 3.0]))))
    assert isinstance(answer.frame, PlanarSnapshot) and answer.frame.cursor_mm == [1.0, 2.0, 3.0]
    assert (answer.frame.plane.labels, answer.frame.plane.mm_per_pixel) == ({"left": "R", "right": "L"}, 1.0)


def test_every_failure_is_one_typed_answer() -> None:
    frames: Any = FakeFrames()
    assert process.answer(ForgetRequest("known"), frames, None, None, None) == ForgetAnswer(True)
    unknown = process.answer({"kind": "forget"}, frames, None, None, None)
    assert isinstance(unknown, WorkerFailure) and unknown.code == "bad_request"
    crashed = process.answer(FrameRequest("c1", "cardboard", 64, 32, Controls(), None, "s"), frames, None, None, None)
    assert isinstance(crashed, WorkerFailure) and (crashed.code, crashed.status) == ("render_failed", 500)
    assert crashed.message.startswith("rendering failed; the render worker logged it as ")
    assert "no GL here" not in crashed.message, "the exception's text stays in the worker's log"
    failing: Any = FakeFrames(NotFound("case_not_found", "no case"))
    refused = process.answer(ForgetRequest("x"), failing, None, None, None)
    assert refused == WorkerFailure("case_not_found", "no case", 404)
    with pytest.raises(WorkerError) as caught:
        raise WorkerError(refused)
    assert (caught.value.status, caught.value.body()) == (
        404,
        {"detail": {"code": "case_not_found", "message": "no case"}},
    )


def test_the_play_clock_advances_only_while_playing(monkeypatch: pytest.MonkeyPatch) -> None:
    now = [100.0]
    monkeypatch.setattr("render_service.stream.playclock.time.monotonic", lambda: now[0])
    clock = PlayClock()
    playing = Controls(time_s=10.0, playing=True, speed=2.0)
    assert clock.now(playing).time_s == 10.0
    now[0] += 1.5
    assert clock.now(playing).time_s == pytest.approx(13.0) and playing.time_s == 10.0
    assert clock.now(Controls(time_s=10.0)).time_s == 10.0
    clock.reset()
    assert clock.now(playing).time_s == 10.0
