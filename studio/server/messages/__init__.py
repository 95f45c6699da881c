"""Every message that crosses the studio's HTTP and WebSocket boundary, one module per protocol:
:mod:`~studio.server.messages.http` (the REST API and ``/ws/state``) and
:mod:`~studio.server.messages.pose` (the pose stream on ``/ws/pose``)."""
