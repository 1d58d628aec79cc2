"""SUMO corridor (Plymouth Rd-like), V2I extraction and queue estimation."""
