"""The live view: a Foxglove WebSocket server that shows a running build with the same views as
a recording (recorder/foxglove.py)."""
