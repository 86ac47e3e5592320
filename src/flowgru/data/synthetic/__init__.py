"""Procedural synthetic street drives rendered on the CPU, written in the KITTI raw layout.

``scene`` builds a drive's primitives and poses from a seed, ``raycast`` intersects rays with
them, ``render`` makes camera frames, depth, flow and occlusion, ``lidar`` the Velodyne sweeps,
and ``writer`` the files (``flowgru synth``).
"""
