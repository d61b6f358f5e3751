"""The two places we reach into aiortc's private attributes, isolated here (``tests/test_aiortc_compat.py`` fails
when aiortc's internals change):

- our packets bypass aiortc's encoder, so a keyframe request (PLI/FIR) that sets that encoder's flag
  (``RTCRtpSender._send_keyframe``) is forwarded to us as well;
- aiortc applies ``setCodecPreferences`` to offers only, so the answer's codec order is set on the transceiver's
  negotiated list (``RTCRtpTransceiver._codecs``), whose first entry the sender uses."""

from __future__ import annotations

from collections.abc import Callable

from aiortc import RTCPeerConnection, RTCRtpSender


def forward_keyframe_requests(sender: RTCRtpSender, callback: Callable[[], None]) -> None:
    """Call ``callback`` (after aiortc's own handling) whenever the receiver asks the sender for a keyframe."""
    original = sender._send_keyframe

    def keyframe_requested() -> None:
        original()
        callback()

    sender._send_keyframe = keyframe_requested  # type: ignore[method-assign]


def prefer_codec(pc: RTCPeerConnection, mime: str) -> None:
    """Put ``mime`` (e.g. ``video/h264``) first among each video transceiver's negotiated codecs, when offered."""
    for t in pc.getTransceivers():
        if t.kind == "video":
            t._codecs.sort(key=lambda c: c.mimeType.lower() != mime.lower())


def negotiated_video_codecs(pc: RTCPeerConnection) -> list[str]:
    """The first video transceiver's negotiated codecs (lower-case mime types, no retransmission entries)."""
    video = [t for t in pc.getTransceivers() if t.kind == "video"]
    return [c.mimeType.lower() for c in (video[0]._codecs if video else []) if "rtx" not in c.mimeType.lower()]
