"""The two aiortc internals ``stream.aiortc_compat`` relies on: these fail when an aiortc upgrade changes them."""

from __future__ import annotations

import asyncio
import inspect

from aiortc import RTCConfiguration, RTCPeerConnection, RTCRtpSender, VideoStreamTrack

from render_service.stream import aiortc_compat


def test_keyframe_requests_still_reach_the_sender_through_send_keyframe() -> None:
    """aiortc answers a PLI/FIR by calling ``RTCRtpSender._send_keyframe``: wrapping it forwards the request."""
    source = inspect.getsource(RTCRtpSender)
    assert "def _send_keyframe" in source and "self._send_keyframe()" in source, "aiortc's keyframe path changed"

    async def scenario() -> list[str]:
        pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        sender = pc.addTrack(VideoStreamTrack())
        calls: list[str] = []
        aiortc_compat.forward_keyframe_requests(sender, lambda: calls.append("ours"))
        sender._send_keyframe()
        await pc.close()
        return calls

    assert asyncio.run(scenario()) == ["ours"]


def test_the_answer_puts_the_preferred_codec_first() -> None:
    """Sorting the transceiver's negotiated ``_codecs`` orders the answer (the sender uses the first)."""

    async def scenario(mime: str) -> tuple[list[str], str]:
        client = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        client.addTransceiver("video", direction="recvonly")
        await client.setLocalDescription(await client.createOffer())
        server = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        await server.setRemoteDescription(client.localDescription)
        server.addTrack(VideoStreamTrack())
        aiortc_compat.prefer_codec(server, mime)
        await server.setLocalDescription(await server.createAnswer())
        chosen, sdp = aiortc_compat.negotiated_video_codecs(server), server.localDescription.sdp
        await client.close()
        await server.close()
        return chosen, sdp

    for mime, name in (("video/vp8", "VP8"), ("video/h264", "H264")):
        chosen, sdp = asyncio.run(scenario(mime))
        assert chosen[0] == mime, chosen
        rtpmaps = [line.split()[1].split("/")[0] for line in sdp.splitlines() if line.startswith("a=rtpmap:")]
        assert next(r for r in rtpmaps if r != "rtx") == name, rtpmaps
