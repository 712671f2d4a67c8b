"""Frames and the camera model: the one place every frame conversion lives."""
