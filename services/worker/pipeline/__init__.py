"""The geometry pipeline: pure stage functions, numpy in and numpy out, one module per stage.

Stages: ``inputs`` → ``stereo`` → ``completion`` (depth, cloud, surface) → ``printable`` → ``export``,
with ``metrics`` and ``preview`` alongside and ``run`` chaining them.  Open3D, pymeshlab and
trimesh objects never cross a stage boundary.
"""
