"""HTTP routers of the render service, one per resource."""
