"""The geometry pipeline: pure stage functions, numpy in and numpy out, one module per stage.

Stages: ``stereo`` (input preparation, matching) → ``completion`` (depth, cloud, surface) →
``printable`` → ``export``, with ``metrics`` and ``preview`` alongside and ``run`` chaining
them.  Decoding the uploaded files is the worker layer's (``services.worker.prepare``).
Open3D, pymeshlab and trimesh objects never cross a stage boundary.
"""
