"""Errors of the ROS-free board-reading library (each message names what was wrong)."""

from __future__ import annotations


class VisionError(Exception):
    """Base class of every error raised by delta_vision's reading library."""


class BoardNotFoundError(VisionError, ValueError):
    """The board could not be located in the image (the message says why)."""


class ImageError(VisionError, ValueError):
    """An image is unusable: wrong shape or type, unreadable file, size mismatch."""


class PositionError(VisionError, ValueError):
    """The position given with a reading (a FEN) is invalid."""
