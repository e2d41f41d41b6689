"""Offline replay of recorded bags: the node's dynamics over whole recordings, batched."""
