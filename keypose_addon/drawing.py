"""GPU drawing helpers of the viewport overlays (the map picker, the ghosts).

GUI only: the GPU modules are imported at the first draw, and a draw
callback that fails prints once instead of on every redraw.
"""
from . import compat


def gpu_modules():
    """(gpu, blf, batch_for_shader), imported at the first draw: the GPU
    modules are unusable in background mode, where nothing here draws."""
    import blf
    import gpu
    from gpu_extras.batch import batch_for_shader
    return gpu, blf, batch_for_shader


def shader(kind):
    """A built-in shader by its version-independent name (compat.shader_name)."""
    gpu, _, _ = gpu_modules()
    return gpu.shader.from_builtin(compat.shader_name(kind, dim=2 if kind == "IMAGE" else 3))


_HANDLES = {}


def safe(fn):
    """``fn`` as a draw callback that reports its first failure and never raises."""
    def wrapper():
        try:
            fn()
        except Exception as exc:  # a broken frame must not spam every redraw
            if not _HANDLES.get("warned"):
                _HANDLES["warned"] = True
                print(f"KeyPose overlay: {type(exc).__name__}: {exc}")
    return wrapper
