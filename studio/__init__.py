"""Repositioning Studio: teleoperation, recording and learning for a simulated caregiving humanoid."""

import os

# MuJoCo picks its GL backend when it is first imported; headless CPU rendering needs EGL.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
