"""The live view: the node's topics to the Foxglove app over WebSocket (``lagrange-live``)."""
