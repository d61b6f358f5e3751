"""WebRTC streaming (main process): sessions, peer connections, encoders, pacing."""
