"""egagrasp: pixel-wise robotic grasp detection with EGA-Net.

Layers (low to high; a module imports only its own layer and those below, checked by
``tests/test_layers.py``; docs/architecture.md names every module): ``errors``, ``fileio`` →
``grasp`` (geometry, metric, targets, post-processing), ``preprocessing``, ``machine`` →
``camera``, ``models`` → ``topdown`` → ``data`` → ``viz`` → ``engine`` → ``plan`` (the one grasp
planner, for the simulator and the robot) and ``label`` → ``sim`` → ``hardware`` (the
camera/robot protocols and devices; ``hardware.simulated`` wraps ``sim``) → ``pipeline`` (loop,
cell file, factories, service) → ``bench`` → ``cli``.  Heavy optional pieces (pybullet,
pyrealsense2, ur-rtde, onnxruntime, fastapi) are imported lazily where they are used.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("egagrasp")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
