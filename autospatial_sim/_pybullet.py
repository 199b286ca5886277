"""Import pybullet once, without its build-time banner on stdout."""
from .quiet import quiet_native_output

with quiet_native_output():
    import pybullet  # noqa: F401
