"""The HTTP side (main process): the app, its dependencies and routers."""
