"""The live view: the running graph over the Foxglove WebSocket protocol (view_node), with
pure helpers for what it draws (geometry), as Foxglove messages (foxglove_messages) and as
RViz markers (markers), and the ground-station page's HTTP server (web)."""
