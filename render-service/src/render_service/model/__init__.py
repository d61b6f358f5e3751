"""The scene model without OpenGL: layers, cameras, colormaps, bricks, ray-casting parameters."""
