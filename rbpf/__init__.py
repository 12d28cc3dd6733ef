"""rbpf: PoseRBPF 6D object pose tracking. The streaming API is :class:`rbpf.Tracker` (see :mod:`rbpf.api`);
the library's parts live in the submodules (``rbpf.filter``, ``rbpf.codebook``, ``rbpf.tracking``, …)."""

__all__ = ["Tracker", "TrackResult"]


def __getattr__(name: str):  # lazy: `import rbpf.camera` does not load the whole filter
    if name in __all__:
        from rbpf import api

        return getattr(api, name)
    raise AttributeError(f"module 'rbpf' has no attribute {name!r}")
