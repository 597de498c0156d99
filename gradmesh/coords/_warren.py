"""Placeholder: Warren coordinates land here (being written)."""


def warren_coordinates(normals, offsets, points):
    raise NotImplementedError


def smooth_convex_coordinates(*args, **kwargs):
    raise NotImplementedError


def smooth_convex_interpolate(*args, **kwargs):
    raise NotImplementedError
