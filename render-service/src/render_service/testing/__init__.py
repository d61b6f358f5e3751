"""Reference implementations for tests and benchmarks: the float64 renderer and a WebRTC client."""
