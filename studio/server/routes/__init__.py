"""The HTTP and WebSocket routes, one module per concern; :func:`studio.server.app.create_app` puts them together.

Handlers never touch the simulation: they read the control thread's published snapshot, or
submit an operation to it through :class:`~studio.server.service.StudioService`.
"""
