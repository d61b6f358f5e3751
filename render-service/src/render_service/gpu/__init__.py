"""Everything that touches OpenGL. The only package of the service that imports moderngl."""
