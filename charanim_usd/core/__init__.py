"""Numpy primitives every step shares, each in one place.

- :mod:`~charanim_usd.core.geometry`: normals, signed areas, point transforms, triangulation;
- :mod:`~charanim_usd.core.hierarchy`: parent arrays, joint depths, forward kinematics;
- :mod:`~charanim_usd.core.rotations`: quaternions and Euler angles (one convention);
- :mod:`~charanim_usd.core.raster`: triangle rasterisation (one pixel convention).
"""
